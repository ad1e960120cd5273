"""End-to-end protection of the proprietary B groups: AUTOSAR E2E Profile 1 style.

Pinned by the DBC's global comment (and by the test vectors in ``tests/test_e2e.py``)::

    byte   0        1          2 .. 7
         +-------+----+----+----------------+
         |  CRC  | .. |ctr |  payload       |     ctr = alive counter, low nibble of byte 1
         +-------+----+----+----------------+

    CRC = CRC-8 SAE J1850 polynomial 0x1D, start value 0x00, no final XOR, computed over
          E2EDataId low byte, E2EDataId high byte (DATAID_BOTH), then bytes 1..7.
    ctr = 0..14, +1 per transmitted frame, wraps 14 -> 0; 15 is invalid.

Published vector (E2E Profile 1, data id 0x123, eight zero bytes): CRC 0xCC at counter 0,
0x91 at counter 1.
"""

from __future__ import annotations

POLYNOMIAL = 0x1D
START_VALUE = 0x00
#: Alive counter values run 0..COUNTER_MAX; COUNTER_INVALID is never sent.
COUNTER_MAX = 14
COUNTER_INVALID = 15
COUNTER_MODULO = COUNTER_MAX + 1


def _build_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: 256-entry lookup table of the polynomial, built once at import.
CRC8_TABLE: tuple[int, ...] = _build_table(POLYNOMIAL)


def crc8_profile1(data_id: int, data: bytes | bytearray) -> int:
    """The Profile 1 CRC of a frame: over data id low, high byte, then ``data[1:]``.

    ``data[0]`` (where the CRC itself goes) is not part of the computation.
    """
    table = CRC8_TABLE
    crc = table[START_VALUE ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for i in range(1, len(data)):
        crc = table[crc ^ data[i]]
    return crc


def next_counter(counter: int) -> int:
    """The alive counter after ``counter``: +1, wrapping 14 -> 0."""
    return (counter + 1) % COUNTER_MODULO


def protect(data_id: int, data: bytearray, counter: int) -> None:
    """Write ``counter`` into the low nibble of byte 1, then the CRC into byte 0 (in place).

    The one place where a transmitted frame gets its counter and, last, its CRC.
    """
    if not 0 <= counter <= COUNTER_MAX:
        raise ValueError(f"alive counter {counter} outside 0..{COUNTER_MAX}")
    data[1] = (data[1] & 0xF0) | counter
    data[0] = crc8_profile1(data_id, data)


def read_counter(data: bytes | bytearray) -> int:
    """The alive counter of a protected frame (low nibble of byte 1)."""
    return data[1] & 0x0F


def crc_ok(data_id: int, data: bytes | bytearray) -> bool:
    """Whether byte 0 holds the Profile 1 CRC of the rest of the frame."""
    return len(data) >= 2 and data[0] == crc8_profile1(data_id, data)
