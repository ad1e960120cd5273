"""E2E Profile 1 CRC-8 and alive counter: published and golden vectors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import e2e
from bus.codec import Packer
from dbc.contract import e2e_data_id, load_database


def crc8_bitwise(data: bytes) -> int:
    """Reference CRC-8 SAE J1850 (0x1D, start 0x00, no final XOR), bit by bit."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


@pytest.mark.parametrize(("counter", "expected"), [(0, 0xCC), (1, 0x91)])
def test_published_profile1_vector(counter: int, expected: int) -> None:
    # AUTOSAR E2E Profile 1, data id 0x123 (DATAID_BOTH), eight zero bytes.
    data = bytearray(8)
    data[1] = counter
    assert e2e.crc8_profile1(0x123, data) == expected


def test_protect_writes_counter_then_crc() -> None:
    data = bytearray(8)
    e2e.protect(0x123, data, 1)
    assert data[1] == 0x01
    assert data[0] == 0x91
    assert e2e.crc_ok(0x123, data)
    data[5] ^= 0x10
    assert not e2e.crc_ok(0x123, data)


def test_protect_keeps_high_nibble_of_byte1() -> None:
    data = bytearray(b"\x00\xa7" + bytes(6))
    e2e.protect(0xFF10, data, 3)
    assert data[1] == 0xA3


def test_protect_rejects_invalid_counter() -> None:
    with pytest.raises(ValueError):
        e2e.protect(0x123, bytearray(8), e2e.COUNTER_INVALID)


def test_counter_wraps_14_to_0() -> None:
    seq = [0]
    for _ in range(16):
        seq.append(e2e.next_counter(seq[-1]))
    assert seq == [*range(15), 0, 1]


@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_table_matches_bitwise_definition(data_id: int, data: bytes) -> None:
    stream = bytes([data_id & 0xFF, data_id >> 8]) + data[1:]
    assert e2e.crc8_profile1(data_id, data) == crc8_bitwise(stream)


@given(st.integers(0, 0xFFFF), st.binary(min_size=8, max_size=8), st.integers(0, 63))
def test_any_single_bit_error_is_detected(data_id: int, payload: bytes, bit: int) -> None:
    data = bytearray(payload)
    e2e.protect(data_id, data, 0)
    data[bit // 8] ^= 1 << (bit % 8)
    assert not e2e.crc_ok(data_id, data)


def test_data_id_is_part_of_the_crc() -> None:
    data = bytearray(8)
    e2e.protect(0xFF10, data, 0)
    assert not e2e.crc_ok(0xFF11, data)


# Our own golden frames, pinning the byte layout of two real messages. Checked by hand:
# MACHINE_CONTROLS byte 1 = 0x1c (Direction FORWARD = 1 in bits 12-13, KickDown 0, counter
# c), throttle 50 % / 0.4 = 0x7d, brake 0, steering -25 % / 0.01 = -2500 = 0xf63c (LE),
# gear AUTO in the low nibble of byte 6; the lift echo +100 % = raw 31 (6 bits from bit 52:
# 0xf in byte 6's high nibble, 0b01 in byte 7's low bits), the tilt echo -100 % = raw -31 =
# 0b100001 in byte 7's upper six bits: byte 7 = 0x01 | 0x21 << 2 = 0x85.
# SIM_TICK: byte 1 = 0xfc (unused high nibble), tick 1234 = 0x0004d2 and 24.68 s / 0.01 =
# 2468 = 0x0009a4, both 24-bit little-endian. Byte 0 = the CRC (checked bitwise above).
GOLDEN = [
    (
        "MACHINE_CONTROLS",
        {
            "Direction": "FORWARD",
            "KickDown": "OFF",
            "ThrottleRequest": 50.0,
            "ServiceBrake": 0.0,
            "SteeringLever": -25.0,
            "GearRequest": "AUTO",
            "LiftLeverEcho": 100.0,
            "TiltLeverEcho": -100.0,
        },
        [0, 1],
        ["09107d003cf6f085", "54117d003cf6f085"],
    ),
    (
        "SIM_TICK",
        {"TickNumber": 1234, "SimTime": 24.68},
        [0, 1],
        ["faf0d20400a40900", "a7f1d20400a40900"],
    ),
]


@pytest.mark.parametrize(("name", "values", "counters", "frames"), GOLDEN)
def test_golden_frames(
    name: str, values: dict[str, float | str], counters: list[int], frames: list[str]
) -> None:
    db = load_database()
    data_id = e2e_data_id(db.get_message_by_name(name))
    assert data_id is not None
    packer = Packer(db)
    for counter, frame in zip(counters, frames, strict=True):
        msg = packer.pack(name, values)
        data = bytes(msg.data)
        assert data[1] & 0x0F == counter
        assert crc8_bitwise(bytes([data_id & 0xFF, data_id >> 8]) + data[1:]) == data[0]
        assert data.hex() == frame
