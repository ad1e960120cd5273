"""Worst-case bus load of the contract, with bit stuffing, at the DBC's bitrate.

Worst-case length of a classic CAN data frame with n data bytes, in bits (Davis, Burns,
Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis: Refuted,
revisited and revised", Real-Time Systems 35, 2007, eq. 2)::

    C(n) = g + 8n + 13 + floor((g + 8n - 1) / 4)

g = 34 bits for 11-bit identifiers, 54 for 29-bit ones: the stuffable bits before the
data (SOF, identifier, SRR, IDE, RTR, r1, r0, DLC) plus the 15-bit CRC. 13 = CRC
delimiter, ACK slot, ACK delimiter, 7-bit end of frame and 3-bit interframe space (not
stuffed). floor((g + 8n - 1) / 4) = the most stuff bits the stuffable g + 8n bits can
need (one after every 4 equal bits, counting the stuff bits themselves). An 8-byte frame
is 135 bits (11-bit id) or 160 bits (29-bit id) at worst.

Bus load = sum over messages of C(n) / cycle time, divided by the bitrate.
"""

from __future__ import annotations

from dbc import contract

LIMIT = 0.40


def worst_case_frame_bits(dlc: int, extended: bool) -> int:
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


def worst_case_bus_load() -> tuple[float, float]:
    """(load as a fraction of the bitrate, bits per second)."""
    db = contract.load_database()
    bits_per_s = 0.0
    # the cyclic messages: the SecOC authenticators (OnEvent) go only in the optional
    # authenticated mode, whose load bench/secoc_cost.py and the README state
    for m in contract.cyclic_messages(db):
        assert m.cycle_time, f"{m.name}: no cycle time, its load is unbounded"
        bits_per_s += worst_case_frame_bits(m.length, m.is_extended_frame) / (m.cycle_time / 1000)
    return bits_per_s / contract.bitrate(db), bits_per_s


def test_frame_length_formula_matches_the_literature() -> None:
    assert worst_case_frame_bits(8, extended=False) == 135
    assert worst_case_frame_bits(8, extended=True) == 160
    assert worst_case_frame_bits(0, extended=True) == 80
    # every extra byte costs 8 bits plus up to 2 stuff bits
    for n in range(8):
        d = worst_case_frame_bits(n + 1, True) - worst_case_frame_bits(n, True)
        assert d in (9, 10)


def test_worst_case_bus_load_below_limit() -> None:
    load, bits = worst_case_bus_load()
    figure = (
        f"worst-case bus load {load * 100:.1f} % ({bits / 1000:.2f} kbit/s of "
        f"{contract.bitrate() / 1000:.0f} kbit/s), limit {LIMIT * 100:.0f} %"
    )
    print(figure)
    assert 0 < load < LIMIT, figure
