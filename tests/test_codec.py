"""Packer/Parser: round trips over the full range, E2E checks, hysteresis, staleness,
and robustness against bad frames (counted, never raised)."""

from __future__ import annotations

import logging
from typing import Any

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import e2e
from bus.codec import CHECKSUM, COUNTER, Packer, Parser, SignalCodec, message_codecs
from dbc.contract import load_database

DB = load_database()
CODECS = message_codecs(DB)
NAMES = [m.name for m in DB.messages]
PROTECTED = [n for n, c in CODECS.items() if c.protected]
STANDARD = [n for n, c in CODECS.items() if not c.protected]
MS = 1_000_000


def signal_value(sc: SignalCodec) -> st.SearchStrategy[Any]:
    if sc.choices is not None:
        names = st.sampled_from(sorted(sc.choices.values()))
        raws = st.integers(sc.raw_lo, sc.raw_hi)
        return names | raws
    assert sc.minimum is not None and sc.maximum is not None
    return st.floats(sc.minimum, sc.maximum, allow_nan=False)


def message_values(name: str) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({sc.name: signal_value(sc) for sc in CODECS[name].signals})


def example_values(name: str) -> dict[str, Any]:
    """Mid-range values (enums: the first VAL name) for ``name``."""
    out: dict[str, Any] = {}
    for sc in CODECS[name].signals:
        if sc.choices is not None:
            out[sc.name] = sorted(sc.choices.items())[0][1]
        else:
            assert sc.minimum is not None and sc.maximum is not None
            out[sc.name] = (sc.minimum + sc.maximum) / 2
    return out


def assert_decoded(sc: SignalCodec, sent: Any, got: Any) -> None:
    if isinstance(sent, str):
        assert got == sent
    elif sc.choices is not None and isinstance(sent, int):
        assert got == sc.choices.get(sent, sent)
    else:
        assert abs(float(got) - sent) <= sc.resolution() / 2 + 1e-9, (sc.name, sent, got)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_round_trip_full_range(name: str, data: st.DataObject) -> None:
    values = data.draw(message_values(name))
    packer, parser = Packer(DB), Parser(DB)
    msg = packer.pack(name, values)
    assert packer.stats.total["out_of_range"] == 0
    assert parser.update(0, msg) == name
    got = parser.values(name)
    for sc in CODECS[name].signals:
        assert_decoded(sc, values[sc.name], got[sc.name])
    # cantools, an independent decoder of the same DBC, reads the same frame the same way
    ref = DB.get_message_by_name(name).decode(bytes(msg.data), decode_choices=True)
    for sc in CODECS[name].signals:
        r = ref[sc.name]
        expected = (
            str(r) if isinstance(r, cantools.database.namedsignalvalue.NamedSignalValue) else r
        )
        if isinstance(expected, str):
            assert got[sc.name] == expected
        else:
            assert got[sc.name] == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_encoding_matches_cantools_with_padding(name: str) -> None:
    values = example_values(name)
    msg = Packer(DB).pack(name, values)
    m = DB.get_message_by_name(name)
    full = dict(values)
    if name in PROTECTED:
        full[CHECKSUM] = msg.data[0]
        full[COUNTER] = msg.data[1] & 0x0F
    ref = m.encode(full, padding=True)
    assert bytes(msg.data) == ref
    assert msg.arbitration_id == m.frame_id and msg.is_extended_id and msg.dlc == m.length


def test_unused_bits_are_ones() -> None:
    msg = Packer(DB).pack("LFE1", {"EngineFuelRate": 0.0})
    assert bytes(msg.data) == b"\x00\x00" + b"\xff" * 6
    bjm = Packer(DB).pack(
        "BJM1",
        {
            "X_AxisNeutralStatus": 0,
            "X_AxisLeftStatus": 0,
            "X_AxisRightStatus": 0,
            "X_AxisPosition": 0.0,
            "Y_AxisNeutralStatus": 0,
            "Y_AxisBackStatus": 0,
            "Y_AxisForwardStatus": 0,
            "Y_AxisPosition": 0.0,
        },
    )
    assert bytes(bjm.data)[4:] == b"\xff" * 4  # buttons: not available


def test_enum_by_name_or_raw_int_is_the_same_frame() -> None:
    a = example_values("MACHINE_CONTROLS")
    b = dict(a, Direction=2, KickDown=1, GearRequest=3)
    a.update(Direction="REVERSE", KickDown="ON", GearRequest="GEAR_3")
    assert (
        Packer(DB).pack("MACHINE_CONTROLS", a).data == Packer(DB).pack("MACHINE_CONTROLS", b).data
    )
    parser = Parser(DB)
    parser.update(0, Packer(DB).pack("MACHINE_CONTROLS", b))
    got = parser.values("MACHINE_CONTROLS")
    assert (got["Direction"], got["KickDown"], got["GearRequest"]) == ("REVERSE", "ON", "GEAR_3")


def test_missing_signal_is_named() -> None:
    values = example_values("VEHICLE_POSE")
    del values["PositionZ"]
    with pytest.raises(ValueError, match="PositionZ"):
        Packer(DB).pack("VEHICLE_POSE", values)


def test_unknown_signal_or_value_name_raises() -> None:
    with pytest.raises(ValueError, match="Nonsense"):
        Packer(DB).pack("LFE1", {"EngineFuelRate": 1.0, "Nonsense": 2})
    values = dict(example_values("VEHICLE_MOTION"), Collision="BANK")
    with pytest.raises(ValueError, match="BANK"):
        Packer(DB).pack("VEHICLE_MOTION", values)


def test_out_of_range_is_clipped_counted_logged_once(caplog: pytest.LogCaptureFixture) -> None:
    packer, parser = Packer(DB), Parser(DB)
    values = example_values("VEHICLE_MOTION")
    with caplog.at_level(logging.WARNING, logger="bus.codec"):
        for speed in (40.0, -99.0, float("inf"), 15.0004):
            parser.update(0, packer.pack("VEHICLE_MOTION", dict(values, Speed=speed)))
            got = parser.values("VEHICLE_MOTION")["Speed"]
            assert got == pytest.approx(max(-15.0, min(15.0, speed)), abs=1e-9)
    # 15.0004 is within half a step of the maximum: rounding, not out of range
    assert packer.stats.messages["VEHICLE_MOTION"]["out_of_range"] == 3
    assert len([r for r in caplog.records if "Speed" in r.getMessage()]) == 1


def test_nan_is_counted_and_packs_in_range() -> None:
    packer, parser = Packer(DB), Parser(DB)
    values = dict(example_values("IMPLEMENT_STATE"), BucketHeight=float("nan"))
    assert parser.update(0, packer.pack("IMPLEMENT_STATE", values)) == "IMPLEMENT_STATE"
    assert parser.values("IMPLEMENT_STATE")["BucketHeight"] == 0.0
    assert packer.stats.total["out_of_range"] == 1


def frames(name: str, n: int, **override: Any) -> list[can.Message]:
    packer = Packer(DB)
    return [packer.pack(name, dict(example_values(name), **override)) for _ in range(n)]


def test_counter_runs_0_to_14_and_wraps() -> None:
    counters = [m.data[1] & 0x0F for m in frames("VEHICLE_POSE", 32)]
    assert counters == [i % 15 for i in range(32)]
    parser = Parser(DB)
    for i, m in enumerate(frames("VEHICLE_POSE", 32)):
        assert parser.update(i * 20 * MS, m) == "VEHICLE_POSE"
    assert parser.stats.messages["VEHICLE_POSE"]["bad_counter"] == 0
    assert parser.valid("VEHICLE_POSE", 31 * 20 * MS)


def test_counter_fault_hysteresis() -> None:
    parser = Parser(DB, max_counter_faults=5)
    stream = frames("IMPLEMENT_STATE", 40)
    t = 0
    parser.update(t, stream[0])
    # every other frame lost: each arrival is a counter jump (+1 fault)
    faults = []
    for m in stream[2:12:2]:
        t += 40 * MS
        parser.update(t, m)
        faults.append(parser.counter_faults("IMPLEMENT_STATE"))
    assert faults == [1, 2, 3, 4, 5]
    assert not parser.valid("IMPLEMENT_STATE", t)
    assert parser.stats.messages["IMPLEMENT_STATE"]["bad_counter"] == 5
    # consecutive frames again: each good counter pays one fault back
    assert parser.update(t + 20 * MS, stream[11]) == "IMPLEMENT_STATE"
    assert parser.counter_faults("IMPLEMENT_STATE") == 4
    assert parser.valid("IMPLEMENT_STATE", t + 20 * MS)


def test_isolated_counter_faults_are_tolerated() -> None:
    parser = Parser(DB)
    stream = frames("PAYLOAD", 60)
    kept = [m for i, m in enumerate(stream) if i % 10 != 5]  # lose one frame in ten
    for i, m in enumerate(kept):
        assert parser.update(i * 100 * MS, m) == "PAYLOAD"
        assert parser.valid("PAYLOAD", i * 100 * MS)
    assert parser.stats.messages["PAYLOAD"]["bad_counter"] == 6


def test_repeated_frame_is_a_counter_fault() -> None:
    parser = Parser(DB, max_counter_faults=2)
    m = frames("VEHICLE_MOTION", 1)[0]
    parser.update(0, m)
    parser.update(20 * MS, m)
    assert parser.valid("VEHICLE_MOTION", 20 * MS)
    assert parser.update(40 * MS, m) is None  # second fault reaches the limit
    assert not parser.valid("VEHICLE_MOTION", 40 * MS)


def test_counter_15_is_rejected() -> None:
    parser = Parser(DB)
    m = frames("SIM_TICK", 1, TickNumber=7)[0]
    data = bytearray(m.data)
    data[1] |= 0x0F
    data[0] = e2e.crc8_profile1(0xFF40, data)
    bad = can.Message(arbitration_id=m.arbitration_id, is_extended_id=True, data=data)
    assert parser.update(0, bad) is None
    assert parser.stats.messages["SIM_TICK"]["bad_counter"] == 1
    assert not parser.valid("SIM_TICK", 0)


def test_bad_crc_keeps_last_good_values() -> None:
    packer, parser = Packer(DB), Parser(DB)
    good = packer.pack("VEHICLE_POSE", dict(example_values("VEHICLE_POSE"), PositionX=12.34))
    assert parser.update(0, good) == "VEHICLE_POSE"
    newer = packer.pack("VEHICLE_POSE", dict(example_values("VEHICLE_POSE"), PositionX=-50.0))
    corrupt = bytearray(newer.data)
    corrupt[3] ^= 0x40
    bad = can.Message(arbitration_id=newer.arbitration_id, is_extended_id=True, data=corrupt)
    assert parser.update(20 * MS, bad) is None
    assert parser.values("VEHICLE_POSE")["PositionX"] == pytest.approx(12.34)
    assert parser.stats.messages["VEHICLE_POSE"]["bad_crc"] == 1
    assert parser.last_seen_ns("VEHICLE_POSE") == 0
    # one bad frame is tolerated; the next good frame is taken
    assert parser.valid("VEHICLE_POSE", 20 * MS)
    assert parser.update(40 * MS, packer.pack("VEHICLE_POSE", example_values("VEHICLE_POSE")))


def test_staleness_after_factor_times_cycle() -> None:
    parser = Parser(DB, stale_factor=10.0)
    m = frames("EEC1", 1)[0]  # 20 ms cycle: stale after 200 ms
    parser.update(1000 * MS, m)
    assert parser.valid("EEC1", 1200 * MS)
    assert not parser.valid("EEC1", 1200 * MS + 1)
    assert not parser.valid("EEC1", 1500 * MS)
    assert parser.stats.messages["EEC1"]["stale"] == 1  # one episode, counted once
    parser.update(1500 * MS, m)
    assert parser.valid("EEC1", 1500 * MS)
    dm1 = frames("DM1_ENGINE", 1)[0]  # 1000 ms cycle: stale after 10 s
    parser.update(0, dm1)
    assert parser.valid("DM1_ENGINE", 10_000 * MS)
    assert not parser.valid("DM1_ENGINE", 10_001 * MS)


def test_never_seen_is_invalid_and_reads_neutral_defaults() -> None:
    parser = Parser(DB)
    assert not parser.valid("BJM1", 0)
    assert not parser.all_valid(0, ["BJM1", "MACHINE_CONTROLS"])
    v = parser.values("EEC1")
    assert v["EngineSpeed"] == 0 and v["ActualEnginePercentTorque"] == 0


def test_standard_group_accepted_without_e2e() -> None:
    parser = Parser(DB)
    m = frames("CCVS1", 1, WheelBasedVehicleSpeed=17.5)[0]
    # the same frame again (no alive counter in a standard group): no fault
    for i in range(3):
        assert parser.update(i * 100 * MS, m) == "CCVS1"
    assert parser.values("CCVS1")["WheelBasedVehicleSpeed"] == pytest.approx(17.5)
    assert parser.counter_faults("CCVS1") == 0
    assert parser.valid("CCVS1", 200 * MS)


def test_unknown_id_and_wrong_length_are_counted_not_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    parser = Parser(DB)
    with caplog.at_level(logging.WARNING, logger="bus.codec"):
        for _ in range(3):
            assert parser.update(0, can.Message(arbitration_id=0x123, data=b"\x01")) is None
            short = can.Message(
                arbitration_id=DB.get_message_by_name("EEC1").frame_id,
                is_extended_id=True,
                data=b"\x01\x02\x03",
            )
            assert parser.update(0, short) is None
    assert parser.stats.total["unknown_id"] == 3
    assert parser.stats.messages["EEC1"]["bad_length"] == 3
    assert parser.unknown_ids == {0x123: 3}
    assert not parser.valid("EEC1", 0)
    lines = [r.getMessage() for r in caplog.records]
    assert len([x for x in lines if "0x123" in x]) == 1
    assert len([x for x in lines if "EEC1" in x]) == 1


def test_standard_id_with_same_number_is_unknown() -> None:
    parser = Parser(DB)
    fid = DB.get_message_by_name("EEC1").frame_id & 0x7FF
    assert (
        parser.update(0, can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(8)))
        is None
    )
    assert parser.stats.total["unknown_id"] == 1


def test_a_value_out_of_range_is_unavailable_not_the_frame() -> None:
    """J1939: a parameter at "not available" (or "error", or beyond the DBC's range) makes
    that value unavailable; the frame's other values are taken."""
    parser = Parser(DB)
    good = frames("BJM1", 1, Y_AxisPosition=40.0, X_AxisPosition=10.0)[0]
    assert parser.update(0, good) == "BJM1"
    data = bytearray(frames("BJM1", 1, Y_AxisPosition=40.0, X_AxisPosition=20.0)[0].data)
    data[3] = 0xFF  # Y position raw 1023: "not available", beyond 100 %
    data[2] |= 0xC0
    msg = can.Message(arbitration_id=good.arbitration_id, data=data)
    assert parser.update(20 * MS, msg) == "BJM1"
    assert parser.stats.messages["BJM1"]["out_of_range"] == 1
    assert parser.values("BJM1")["Y_AxisPosition"] == pytest.approx(40.0)  # last good kept
    assert parser.values("BJM1")["X_AxisPosition"] == pytest.approx(20.0)  # taken
    assert not parser.available("BJM1", "Y_AxisPosition")
    assert parser.available("BJM1", "X_AxisPosition")
    assert parser.valid("BJM1", 20 * MS)  # the message stays valid
    assert parser.update(40 * MS, good) == "BJM1"
    assert parser.available("BJM1", "Y_AxisPosition")  # a value again


def test_an_eec1_with_na_torque_still_gives_its_engine_speed() -> None:
    parser = Parser(DB)
    eec1 = frames("EEC1", 1, EngineSpeed=1500.0, ActualEnginePercentTorque=30.0)[0]
    data = bytearray(eec1.data)
    data[2] = 0xFF  # actual torque: not available
    data[1] = 0xFE  # driver's demand torque: error
    assert parser.update(0, can.Message(arbitration_id=eec1.arbitration_id, data=data)) == "EEC1"
    assert parser.values("EEC1")["EngineSpeed"] == pytest.approx(1500.0)
    assert not parser.available("EEC1", "ActualEnginePercentTorque")
    assert not parser.available("EEC1", "DriversDemandEnginePercentTorque")
    codec = Packer(DB).codec("EEC1")
    speed = codec.signals[codec.index["EngineSpeed"]]
    assert speed.unavailable_kind(0xFF12) == "not available"
    assert speed.unavailable_kind(0xFE00) == "error"
    torque = codec.signals[codec.index["ActualEnginePercentTorque"]]
    assert torque.unavailable_kind(0xFF) == "not available"
    assert torque.unavailable_kind(0xFE) == "error"
    assert torque.unavailable_kind(0xFB) == "out of range"


def test_a_park_gear_in_etc2_keeps_the_gear_ratio() -> None:
    parser = Parser(DB)
    etc2 = frames("ETC2", 1, TransmissionActualGearRatio=4.5)[0]
    data = bytearray(etc2.data)
    data[0] = 0xFB  # selected gear 251: "park" in J1939, beyond the DBC's -125..125
    assert parser.update(0, can.Message(arbitration_id=etc2.arbitration_id, data=data)) == "ETC2"
    assert parser.values("ETC2")["TransmissionActualGearRatio"] == pytest.approx(4.5)
    assert not parser.available("ETC2", "TransmissionSelectedGear")


def test_nan_packs_as_not_available() -> None:
    packer = Packer(DB)
    msg = packer.pack("EEC1", dict(example_values("EEC1"), EngineSpeed=float("nan")))
    assert bytes(msg.data)[3:5] == b"\xff\xff"  # EngineSpeed 24|16: all ones
    parser = Parser(DB)
    assert parser.update(0, msg) == "EEC1"
    assert not parser.available("EEC1", "EngineSpeed")
    assert packer.stats.total["out_of_range"] == 0  # NA is a value, not a clip


def test_untracked_message_is_ignored() -> None:
    parser = Parser(DB, messages=["SIM_TICK"])
    assert parser.update(0, frames("EEC1", 1)[0]) is None
    assert parser.stats.total["ignored"] == 1 and parser.stats.total["unknown_id"] == 0
    with pytest.raises(KeyError):
        parser.values("EEC1")
    with pytest.raises(ValueError):
        Parser(DB, messages=["NO_SUCH_MESSAGE"])


def test_deterministic() -> None:
    def run() -> list[bytes]:
        packer, parser = Packer(DB), Parser(DB)
        out = []
        for k in range(50):
            m = packer.pack("SIM_TICK", {"TickNumber": k, "SimTime": k * 0.02})
            parser.update(k * 20 * MS, m)
            out.append(bytes(m.data) + repr(parser.values("SIM_TICK")).encode())
        return out

    assert run() == run()


BIG_ENDIAN_DBC = """VERSION ""
BS_:
BU_: A B
BO_ 2365526067 MIXED: 8 A
 SG_ Big : 7|12@0- (0.5,-10) [-1000|1000] "m" B
 SG_ Little : 8|4@1+ (1,0) [0|15] "" B
 SG_ Tail : 39|16@0+ (1,0) [0|65535] "" B
"""


@settings(max_examples=60, deadline=None)
@given(
    big=st.floats(-1000, 1000, allow_nan=False),
    little=st.integers(0, 15),
    tail=st.integers(0, 65535),
)
def test_big_endian_signals_match_cantools(big: float, little: int, tail: int) -> None:
    db = cantools.database.load_string(BIG_ENDIAN_DBC, database_format="dbc", strict=True)
    values = {"Big": big, "Little": little, "Tail": tail}
    msg = Packer(db).pack("MIXED", values)
    assert bytes(msg.data) == db.get_message_by_name("MIXED").encode(values, padding=True)
    parser = Parser(db)
    parser.update(0, msg)
    got = parser.values("MIXED")
    assert abs(got["Big"] - big) <= 0.25 + 1e-9
    assert (got["Little"], got["Tail"]) == (little, tail)


def test_counters_are_per_message() -> None:
    packer = Packer(DB)
    seen: dict[str, list[int]] = {"VEHICLE_POSE": [], "SIM_TICK": []}
    for k in range(20):
        for name in ("VEHICLE_POSE", "SIM_TICK") if k % 3 else ("SIM_TICK",):
            seen[name].append(packer.pack(name, example_values(name)).data[1] & 0x0F)
    for counters in seen.values():
        assert counters == [i % 15 for i in range(len(counters))]


def test_stale_factor_is_configurable() -> None:
    parser = Parser(DB, stale_factor=3.0)
    parser.update(0, frames("ETC2", 1)[0])  # 100 ms cycle
    assert parser.valid("ETC2", 300 * MS)
    assert not parser.valid("ETC2", 301 * MS)


def _controls(throttle: float, counter: int) -> can.Message:
    """MACHINE_CONTROLS with ``throttle`` and the alive counter ``counter`` (CRC right)."""
    db = load_database()
    values = {"Direction": "FORWARD", "KickDown": "OFF", "ThrottleRequest": throttle,
              "ServiceBrake": 0.0, "SteeringLever": 0.0, "GearRequest": "GEAR_2",
              "LiftLeverEcho": 0.0, "TiltLeverEcho": 0.0}  # fmt: skip
    m = db.get_message_by_name("MACHINE_CONTROLS")
    data = bytearray(Packer(db).pack("MACHINE_CONTROLS", values).data)
    data_id = m.dbc.attributes["E2EDataId"].value if m.dbc is not None else None
    assert data_id is not None
    e2e.protect(data_id, data, counter)
    return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=True)


def test_a_double_counter_is_two_senders_only_when_the_counter_goes_on() -> None:
    """One alive counter with two payloads is either a second sender following the
    counter (the counter goes on after it) or a stuck counter (the same value again):
    both are doubles at once, only the first is a second sender."""
    db = load_database()
    follower, stuck = Parser(db, ["MACHINE_CONTROLS"]), Parser(db, ["MACHINE_CONTROLS"])
    name = "MACHINE_CONTROLS"
    # a genuine sender at 10, 20, 30 % and an impostor sending the next counter first
    for t, (throttle, counter) in enumerate([(10, 0), (90, 1), (20, 1), (90, 2), (30, 2)]):
        follower.update(t * 10_000_000, _controls(throttle, counter))
        if t == 2:
            assert follower.double_counter_ns(name) == 20_000_000
            assert follower.second_sender_ns(name) is None  # not told yet
        if t == 3:  # the counter went on: two senders, since the double
            assert follower.second_sender_ns(name) == 20_000_000
    assert follower.double_counter_ns(name) == 40_000_000  # the next double, still open
    # one sender whose counter stuck at 0 while its throttle moves
    for t, throttle in enumerate([10, 20, 30, 40, 50]):
        stuck.update(t * 10_000_000, _controls(throttle, 0))
    assert stuck.double_counter_ns(name) == 10_000_000
    assert stuck.second_sender_ns(name) is None  # a third time: stuck, not two senders
    assert stuck.stats.messages[name]["bad_counter"] == 4
    assert stuck.counter_faults(name) == 4  # one more and it is no longer taken
