"""The DBC contract: loads strictly, J1939 conventions, E2E on proprietary groups, cycle
times, comments and units, standard groups exactly as J1939-71 defines them, and ranges
that fit a 20-30 t wheel loader on a +-500 m site without clipping."""

from __future__ import annotations

import math

import cantools
import pytest
from cantools import j1939
from cantools.database.can import Message, Signal

import dbc
from bus.codec import CHECKSUM, COUNTER, Packer, Parser, message_codecs
from dbc import contract

DB = contract.load_database()
MESSAGES = DB.messages
PROPRIETARY_B = range(0xFF00, 0x10000)

# J1939-71 / -73 facts (../shared/reference/j1939.md): PGN of each standard group and, by
# SPN, (start bit, length, scale, offset) in DBC Intel notation. DM1's SPN 1214 is split
# into its low 16 bits and high 3 bits, hence two layouts.
STANDARD_PGNS = {"EEC1": 61444, "LFE1": 65266, "ETC2": 61445, "CCVS1": 65265, "BJM1": 64982}
DM1_PGN = 65226
J1939_LAYOUT: dict[int, list[tuple[int, int, float, float]]] = {
    512: [(8, 8, 1, -125)],  # EEC1 driver's demand engine percent torque
    513: [(16, 8, 1, -125)],  # EEC1 actual engine percent torque
    190: [(24, 16, 0.125, 0)],  # EEC1 engine speed
    183: [(0, 16, 0.05, 0)],  # LFE1 engine fuel rate
    524: [(0, 8, 1, -125)],  # ETC2 selected gear
    526: [(8, 16, 0.001, 0)],  # ETC2 actual gear ratio
    523: [(24, 8, 1, -125)],  # ETC2 current gear
    84: [(8, 16, 0.00390625, 0)],  # CCVS1 wheel-based vehicle speed
    597: [(28, 2, 1, 0)],  # CCVS1 brake switch
    2675: [(0, 2, 1, 0)],  # BJM1 X neutral
    2670: [(2, 2, 1, 0)],  # BJM1 X left (negative)
    2665: [(4, 2, 1, 0)],  # BJM1 X right (positive)
    2660: [(6, 10, 0.1, 0)],  # BJM1 X position
    2676: [(16, 2, 1, 0)],  # BJM1 Y neutral
    2671: [(18, 2, 1, 0)],  # BJM1 Y back (negative)
    2666: [(20, 2, 1, 0)],  # BJM1 Y forward (positive)
    2661: [(22, 10, 0.1, 0)],  # BJM1 Y position
    987: [(0, 2, 1, 0)],  # DM1 protect lamp
    624: [(2, 2, 1, 0)],  # DM1 amber warning lamp
    623: [(4, 2, 1, 0)],  # DM1 red stop lamp
    1213: [(6, 2, 1, 0)],  # DM1 malfunction indicator lamp
    1214: [(16, 16, 1, 0), (37, 3, 1, 0)],  # DM1 DTC SPN, low 16 and high 3 bits
    1215: [(32, 5, 1, 0)],  # DM1 FMI
    1216: [(40, 7, 1, 0)],  # DM1 occurrence count
    1706: [(47, 1, 1, 0)],  # DM1 SPN conversion method
}
# Parts of an identifier (the DTC's SPN), not quantities: no unit.
UNITLESS = {
    "DTC1_SPN_Low",
    "DTC1_SPN_High",
    "LinkCounter",
    "LinkPgn",
    "Mac",
}  # codes, not quantities


def ids(messages: list[Message]) -> list[str]:
    return [m.name for m in messages]


def station_address(node: str) -> int:
    return contract.source_address(node, DB)


def is_proprietary(m: Message) -> bool:
    return j1939.pgn_from_frame_id(m.frame_id) in PROPRIETARY_B


def test_loads_strict_from_the_package() -> None:
    db = cantools.database.load_file(dbc.dbc_path(), strict=True)
    assert [m.name for m in db.messages] == ids(MESSAGES)
    assert len(MESSAGES) >= 10


def test_dump_and_reload_gives_the_same_contract() -> None:
    again = cantools.database.load_string(DB.as_dbc_string(), database_format="dbc", strict=True)
    for a, b in zip(DB.messages, again.messages, strict=True):
        assert (a.name, a.frame_id, a.length, a.cycle_time, a.senders) == (
            b.name,
            b.frame_id,
            b.length,
            b.cycle_time,
            b.senders,
        )
        for sa, sb in zip(a.signals, b.signals, strict=True):
            assert (sa.name, sa.start, sa.length, sa.scale, sa.offset, sa.spn) == (
                sb.name,
                sb.start,
                sb.length,
                sb.scale,
                sb.offset,
                sb.spn,
            )


def test_bus_attributes() -> None:
    assert DB.dbc is not None
    assert DB.dbc.attributes["ProtocolType"].value == "J1939"
    assert contract.bitrate() in (250_000, 500_000)


@pytest.mark.parametrize("m", MESSAGES, ids=ids(MESSAGES))
def test_j1939_identifier(m: Message) -> None:
    assert m.is_extended_frame
    assert m.protocol == "j1939"  # VFrameFormat = J1939PG
    assert m.dbc is not None
    assert m.dbc.attributes["VFrameFormat"].value == 3  # index of "J1939PG"
    assert len(m.senders) == 1
    fid = j1939.frame_id_unpack(m.frame_id)
    assert fid.source_address == station_address(m.senders[0])
    assert 0 <= fid.priority <= 7
    assert fid.reserved == 0 and fid.data_page == 0
    pgn = j1939.pgn_from_frame_id(m.frame_id)
    if fid.pdu_format < 240:  # PDU1: destination specific, PS not part of the PGN
        assert pgn & 0xFF == 0
    assert m.length == 8


def test_station_addresses_are_unique() -> None:
    addresses = [station_address(n.name) for n in DB.nodes]
    assert len(set(addresses)) == len(addresses)


def test_each_node_states_its_source_address_and_name_in_its_comment() -> None:
    """The preferred-address table's entry is said where a firmware engineer reads it."""
    for n in DB.nodes:
        sa = station_address(n.name)
        assert f"Source address 0x{sa:02X}" in (n.comment or ""), n.name
        assert (
            f"identity number {contract.node_attribute(n.name, 'NmJ1939IdentityNumber', DB)}"
            in (n.comment or "")
        ), n.name


def test_pgn_per_sender_is_unique() -> None:
    keys = [(j1939.pgn_from_frame_id(m.frame_id), m.senders[0]) for m in MESSAGES]
    assert len(set(keys)) == len(keys)


@pytest.mark.parametrize("m", MESSAGES, ids=ids(MESSAGES))
def test_proprietary_b_groups_are_e2e_protected(m: Message) -> None:
    data_id = contract.e2e_data_id(m)
    names = [s.name for s in m.signals]
    if is_proprietary(m):
        assert data_id, f"{m.name}: proprietary B group without E2EDataId"
        crc, ctr = m.get_signal_by_name(CHECKSUM), m.get_signal_by_name(COUNTER)
        assert (crc.start, crc.length, crc.is_signed) == (0, 8, False)
        assert (ctr.start, ctr.length, ctr.is_signed) == (8, 4, False)
        assert (ctr.minimum, ctr.maximum) == (0, 14)
        assert message_codecs(DB)[m.name].protected
    else:
        assert not data_id, f"{m.name}: a standard group must not carry an E2E data id"
        assert CHECKSUM not in names and COUNTER not in names


def test_e2e_data_ids_are_distinct() -> None:
    data_ids = [contract.e2e_data_id(m) for m in MESSAGES if is_proprietary(m)]
    assert len(set(data_ids)) == len(data_ids)


def test_every_message_is_cyclic_on_the_tick_grid() -> None:
    tick_ms = round(contract.tick_period_s() * 1000)
    assert tick_ms > 0
    # the only messages sent on event: the SecOC authenticators, one per sending node
    on_event = [m for m in MESSAGES if not contract.is_cyclic(m)]
    assert on_event and all(m.name.startswith(contract.SECOC_PREFIX) for m in on_event)
    assert all(not m.cycle_time for m in on_event)
    for m in contract.cyclic_messages(DB):
        assert m.cycle_time, f"{m.name}: no GenMsgCycleTime"
        assert m.cycle_time % tick_ms == 0, f"{m.name}: {m.cycle_time} ms not a multiple"


def test_comments_units_and_value_tables() -> None:
    assert DB.dbc is not None
    for node in DB.nodes:
        assert node.comment, node.name
    for m in MESSAGES:
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name}: no comment"
            if s.choices or s.name in (CHECKSUM, COUNTER) or s.name in UNITLESS:
                continue
            assert s.unit, f"{m.name}.{s.name}: no unit"


@pytest.mark.parametrize("m", MESSAGES, ids=ids(MESSAGES))
def test_two_bit_status_fields_have_value_tables(m: Message) -> None:
    for s in m.signals:
        if s.length <= 2 and s.name not in (CHECKSUM, COUNTER):
            assert s.choices, f"{m.name}.{s.name}: an enumeration without a value table"


def standard_messages() -> list[Message]:
    return [m for m in MESSAGES if not is_proprietary(m)]


@pytest.mark.parametrize("m", standard_messages(), ids=ids(standard_messages()))
def test_standard_groups_exactly_as_j1939(m: Message) -> None:
    pgn = j1939.pgn_from_frame_id(m.frame_id)
    expected_pgn = DM1_PGN if m.name.startswith("DM1_") else STANDARD_PGNS[m.name]
    assert pgn == expected_pgn
    for s in m.signals:
        assert s.spn, f"{m.name}.{s.name}: a standard group's signal without SPN"
        layouts = J1939_LAYOUT[s.spn]
        got = (s.start, s.length, s.scale, s.offset)
        assert got in layouts, f"{m.name}.{s.name} SPN {s.spn}: {got}, J1939: {layouts}"
        assert s.byte_order == "little_endian" and not s.is_signed


def test_proprietary_signals_carry_no_standard_spn() -> None:
    for m in MESSAGES:
        if is_proprietary(m):
            assert all(not s.spn for s in m.signals), m.name


def test_required_standard_groups_present() -> None:
    names = set(ids(MESSAGES))
    assert set(STANDARD_PGNS) <= names
    for node in ("ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE", "OPERATOR"):
        assert f"DM1_{node}" in names


def data_signals(m: Message) -> list[Signal]:
    if contract.e2e_data_id(m):
        return [s for s in m.signals if s.name not in (CHECKSUM, COUNTER)]
    return list(m.signals)


@pytest.mark.parametrize("m", MESSAGES, ids=ids(MESSAGES))
def test_full_physical_range_encodes_without_clipping(m: Message) -> None:
    """min and max of every signal are representable and survive a round trip."""
    codecs = message_codecs(DB)[m.name]
    for s in data_signals(m):
        assert s.minimum is not None and s.maximum is not None, f"{m.name}.{s.name}"
        lo_bits = -(1 << (s.length - 1)) if s.is_signed else 0
        hi_bits = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        for limit in (s.minimum, s.maximum):
            raw = round((limit - s.offset) / s.scale)
            assert lo_bits <= raw <= hi_bits, f"{m.name}.{s.name}: {limit} needs raw {raw}"
    for pick in (0, 1):
        values: dict[str, float | int] = {}
        for s in data_signals(m):
            limit = (s.minimum, s.maximum)[pick]
            values[s.name] = int(limit) if s.choices else limit  # enums: the raw value
        packer, parser = Packer(DB), Parser(DB)
        assert parser.update(0, packer.pack(m.name, values)) == m.name
        assert packer.stats.total["out_of_range"] == 0
        got = parser.values(m.name)
        for sc in codecs.signals:
            v = got[sc.name]
            if isinstance(v, str):
                assert sc.raw_by_name is not None and sc.raw_by_name[v] == values[sc.name]
            else:
                assert abs(v - values[sc.name]) <= sc.resolution() / 2 + 1e-9, sc.name


# What a 20-30 t wheel loader on a +-500 m site needs from each signal: (signal, lowest
# and highest value that must be representable, coarsest acceptable resolution).
NEEDS = [
    ("VEHICLE_POSE", "PositionX", -500.0, 500.0, 0.05),  # m; site +-500 m
    ("VEHICLE_POSE", "PositionZ", -500.0, 500.0, 0.05),
    ("VEHICLE_POSE", "Orientation", -180.0, 180.0, 0.1),  # deg
    ("VEHICLE_MOTION", "Speed", -11.2, 11.2, 0.01),  # m/s; ~40 km/h top speed
    ("VEHICLE_MOTION", "ArticulationAngle", -40.0, 40.0, 0.1),  # deg; +-40 deg frame steer
    ("IMPLEMENT_STATE", "BucketHeight", -0.5, 6.0, 0.01),  # m; hinge pin ~4.5 m max
    ("IMPLEMENT_STATE", "BucketAngle", -90.0, 90.0, 0.1),  # deg
    ("IMPLEMENT_STATE", "LiftCylinderPressure", 0.0, 350.0, 5.0),  # bar; relief ~250-300
    ("IMPLEMENT_STATE", "TiltCylinderPressure", 0.0, 350.0, 5.0),
    ("PAYLOAD", "BucketPayload", 0.0, 15000.0, 10.0),  # kg; 4-5 m3 bucket, 1.6-2 t/m3
    ("PAYLOAD", "ReceiverPayload", 0.0, 100000.0, 10.0),  # kg; dump truck or train
    ("EEC1", "EngineSpeed", 0.0, 2500.0, 1.0),  # rpm
    ("LFE1", "EngineFuelRate", 0.0, 150.0, 0.1),  # L/h; ~220 kW engine
    ("CCVS1", "WheelBasedVehicleSpeed", 0.0, 40.0, 0.1),  # km/h
    ("MACHINE_CONTROLS", "SteeringLever", -100.0, 100.0, 0.5),  # %
    ("MACHINE_CONTROLS", "ThrottleRequest", 0.0, 100.0, 0.5),
    ("BJM1", "Y_AxisPosition", 0.0, 100.0, 0.5),
    ("SIM_TICK", "SimTime", 0.0, 3600.0, 0.02),  # s; an hour of simulation at 20 ms
]


@pytest.mark.parametrize(("message", "signal", "low", "high", "step"), NEEDS)
def test_range_and_resolution_fit_the_machine(
    message: str, signal: str, low: float, high: float, step: float
) -> None:
    s = DB.get_message_by_name(message).get_signal_by_name(signal)
    assert s.minimum is not None and s.maximum is not None
    assert s.minimum <= low and s.maximum >= high, (s.minimum, s.maximum)
    assert abs(s.scale) <= step
    assert not math.isclose(s.scale, 0.0)
