"""The fault-injecting bus (``-i faulty``): each kind of damage, selected by message,
direction and window, seeded and reproducible; bad fault plans are one line."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from bus import e2e, transports
from bus.codec import Packer, Parser
from bus.transports.base import BusSpec
from bus.transports.faults import FaultSpecError, FaultyBus, load_plan
from dbc import contract
from dbc.errors import BadInput

_channels = itertools.count()
DB = contract.load_database()
EEC1 = DB.get_message_by_name("EEC1").frame_id


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """A sender and a receiver on one fresh virtual bus."""
    channel = f"faults-{next(_channels)}"
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _frames(n: int, ident: int = 0x18FF0000) -> list[can.Message]:
    return [
        can.Message(arbitration_id=ident, data=i.to_bytes(4, "little") + bytes(4)) for i in range(n)
    ]


def _index(msg: can.Message) -> int:
    return int.from_bytes(bytes(msg.data)[:4], "little")


def _receive_all(bus: can.BusABC, idle_s: float = 0.2) -> list[can.Message]:
    out = []
    while (msg := bus.recv(idle_s)) is not None:
        out.append(msg)
    return out


def _through(faults: object, frames: list[can.Message], seed: int = 1) -> list[can.Message]:
    channel = f"faults-{next(_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = FaultyBus.around(can.Bus(interface="virtual", channel=channel), faults, seed=seed)
    try:
        for f in frames:
            tx.send(f)
        return _receive_all(rx)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_drop_loses_about_its_share_and_the_same_seed_loses_the_same_frames() -> None:
    n, p = 2000, 0.3
    plan = [{"kind": "drop", "probability": p}]
    first = [_index(m) for m in _through(plan, _frames(n), seed=5)]
    again = [_index(m) for m in _through(plan, _frames(n), seed=5)]
    other = [_index(m) for m in _through(plan, _frames(n), seed=6)]
    lost = n - len(first)
    sigma = (n * p * (1 - p)) ** 0.5
    assert abs(lost - n * p) < 4 * sigma
    assert first == again  # reproducible
    assert first != other
    assert first == sorted(first)  # dropping never reorders


def test_a_fault_touches_only_the_messages_it_names() -> None:
    frames = _frames(50, EEC1) + _frames(50, 0x18FF0001)
    got = _through([{"kind": "drop", "messages": ["EEC1"]}], frames)
    assert {m.arbitration_id for m in got} == {0x18FF0001}
    assert len(got) == 50


def test_a_blackout_window_in_simulated_time(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, raw = pair
    rx = FaultyBus.around(raw, {"fault": [{"kind": "blackout", "start_s": 1.0, "end_s": 1.5}]})
    packer = Packer()
    sent = []
    for k in range(100):  # 2 s of ticks, one data frame after each
        t = k * contract.tick_period_s()
        tx.send(packer.pack(contract.SIM_TICK, {"TickNumber": k, "SimTime": t}))
        tx.send(can.Message(arbitration_id=0x18FF0000, data=k.to_bytes(8, "little")))
        sent.append(t)
    got = [m for m in _receive_all(rx) if m.arbitration_id == 0x18FF0000]
    kept = {int.from_bytes(bytes(m.data), "little") for m in got}
    lost = sorted(set(range(100)) - kept)
    # the frames after the ticks of [1.0, 1.5) s are lost, and only those
    assert [sent[k] for k in lost] == [t for t in sent if 1.0 <= t < 1.5 - 1e-9]
    assert rx.counts["rx blackout"] > len(lost)  # the ticks in the window too


def test_a_corrupted_frame_fails_its_crc_and_is_never_used() -> None:
    packer = Packer()
    name = "MACHINE_CONTROLS"
    values = {s.name: 0 for s in DB.get_message_by_name(name).signals}
    frames = [packer.pack(name, values) for _ in range(60)]
    got = _through([{"kind": "corrupt", "messages": [name], "probability": 0.5}], frames)
    assert len(got) == 60
    changed = sum(bytes(g.data) != bytes(f.data) for g, f in zip(got, frames, strict=True))
    assert 10 < changed < 50
    parser = Parser(DB, [name])
    taken = sum(parser.update(i * 20_000_000, m) is not None for i, m in enumerate(got))
    # a flipped bit is caught by the E2E CRC (or, in the counter's nibble, by the counter)
    assert taken <= 60 - changed


def test_a_stuck_counter_keeps_the_crc_right_and_the_counter_still() -> None:
    db = contract.load_database()
    packer = Packer(db)
    frames = [
        packer.pack("VEHICLE_POSE", {"PositionX": i * 0.1, "PositionZ": 0.0, "Orientation": 0.0})
        for i in range(20)
    ]
    got = _through([{"kind": "stuck_counter", "messages": ["VEHICLE_POSE"]}], frames)
    data_id = contract.e2e_data_id(db.get_message_by_name("VEHICLE_POSE"))
    assert data_id is not None
    assert {e2e.read_counter(m.data) for m in got} == {e2e.read_counter(frames[0].data)}
    assert all(e2e.crc_ok(data_id, m.data) for m in got)
    assert [bytes(m.data)[2:] for m in got] == [bytes(f.data)[2:] for f in frames]
    # the receiver's counter check catches it; the CRC check alone would not
    parser = Parser(db, ["VEHICLE_POSE"])
    taken = [parser.update(i * 20_000_000, m) for i, m in enumerate(got)]
    assert parser.stats.messages["VEHICLE_POSE"]["bad_crc"] == 0
    assert parser.stats.messages["VEHICLE_POSE"]["bad_counter"] == 19
    assert taken[-1] is None and not parser.valid("VEHICLE_POSE", 19 * 20_000_000)


def test_cut_duplicate_and_reorder() -> None:
    cut = _through([{"kind": "cut", "keep_bytes": 3}], _frames(5))
    assert [len(m.data) for m in cut] == [3] * 5 and [m.dlc for m in cut] == [3] * 5
    dup = _through([{"kind": "duplicate"}], _frames(5))
    assert [_index(m) for m in dup] == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
    swapped = _through([{"kind": "reorder"}], _frames(6))
    assert [_index(m) for m in swapped] == [1, 0, 3, 2, 5, 4]


def test_delay_with_jitter_never_delivers_early(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, raw = pair
    delay_ms, jitter_ms = 30.0, 20.0
    rx = FaultyBus.around(raw, [{"kind": "delay", "delay_ms": delay_ms, "jitter_ms": jitter_ms}])
    sent_at = {}
    for i, f in enumerate(_frames(40)):
        sent_at[i] = time.monotonic()
        tx.send(f)
        time.sleep(0.001)  # spacing the frames so that the jitter can reorder them
    got = []
    while (msg := rx.recv(1.0)) is not None:
        got.append((_index(msg), time.monotonic()))
    assert sorted(i for i, _ in got) == list(range(40))  # all arrive
    earliest = min(t - sent_at[i] for i, t in got)
    assert earliest >= (delay_ms - jitter_ms) / 1000.0
    assert [i for i, _ in got] != list(range(40))  # 40 ms of jitter over 1 ms spacing


def test_delay_that_keeps_order_never_reorders_an_id(pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, raw = pair
    rule = {"kind": "delay", "delay_ms": 30.0, "jitter_ms": 20.0, "keep_order": True}
    rx = FaultyBus.around(raw, [rule], seed=11)
    for f in _frames(40):
        tx.send(f)
        time.sleep(0.001)  # the same spacing that lets plain jitter reorder them
    got = []
    while (msg := rx.recv(1.0)) is not None:
        got.append(_index(msg))
    assert got == list(range(40))
    assert rx.counts["rx delay"] == 40


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ({"kind": "delay", "keep_order": 1}, "keep_order = 1: true or false"),
        ({"kind": "melt"}, "fault kind 'melt'"),
        ({"kind": "drop", "probability": 2}, "probability = 2.0: must be within [0, 1]"),
        ({"kind": "drop", "probability": float("nan")}, "probability = nan"),
        ({"kind": "drop", "messages": ["NOPE"]}, "'NOPE' is not a message of the DBC"),
        ({"kind": "delay", "direction": "tx"}, "received frames only"),
        ({"kind": "drop", "start_s": 2, "end_s": 1}, "end_s 1 must be after start_s 2"),
        ({"kind": "drop", "when": 1}, "unknown key(s) when"),
    ],
)
def test_a_bad_rule_is_one_line(rule: dict, message: str) -> None:
    with pytest.raises(FaultSpecError) as err:
        # the plan is checked before the inner bus is opened (the leak check would see it)
        FaultyBus(channel="bad", inner_interface="virtual", faults=[rule])
    assert message in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, BadInput)


def test_a_fault_file(tmp_path: Path) -> None:
    good = tmp_path / "faults.toml"
    good.write_text('seed = 3\nclock = "wall"\n[[fault]]\nkind = "drop"\nprobability = 0.1\n')
    plan = load_plan(good)
    assert plan.seed == 3 and plan.clock == "wall" and plan.faults[0].probability == 0.1
    bad = tmp_path / "bad.toml"
    bad.write_text("[[fault]]\nkind = 'drop'\nprobability = 'often'\n")
    with pytest.raises(FaultSpecError, match=r"bad\.toml: fault probability: a number"):
        load_plan(bad)
    with pytest.raises(FaultSpecError, match="not a fault file"):
        load_plan(tmp_path)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(FaultSpecError, match=r"bin\.toml"):
        load_plan(binary)


def test_by_name_through_python_can_and_as_physical_as_its_inner_bus() -> None:
    bus = can.Bus(
        interface="faulty",
        channel="by-name",
        inner_interface="virtual",
        faults={"fault": [{"kind": "drop", "messages": ["EEC1"]}]},
    )
    try:
        assert isinstance(bus, FaultyBus)
    finally:
        bus.shutdown()
    safe = BusSpec("faulty", "x", kwargs={"inner_interface": "virtual"})
    transports.check_interlock(safe, None, "machine controls")
    real = BusSpec("faulty", "can0", kwargs={"inner_interface": "socketcan"})
    with pytest.raises(transports.PhysicalBusRefused):
        transports.check_interlock(real, None, "machine controls")
    transports.check_interlock(real, "can0", "machine controls")
