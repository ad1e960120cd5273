"""The ECU runner with small fake applications: lock-step order, due messages, timing.

No wall clock: lock-step runs use a frozen or hand-advanced clock; real-time deadline
logic runs on a fake bus whose ``recv(timeout)`` advances an injected clock.
"""

from __future__ import annotations

import collections
import itertools
import logging
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import can
import pytest

from bus import j1939
from bus.ecu import EcuRunner, Mode, Role, TickInput
from bus.schedule import Schedule
from dbc import contract

DB = contract.load_database()
T_NS = Schedule(()).tick_period_ns
MASTER_NODES = ("VEHICLE",)
FOLLOWER_NODES = ("OPERATOR",)
_channels = itertools.count()


def values_for(name: str, x: float) -> dict[str, Any]:
    """In-range values for every signal of ``name`` (numbers follow ``x``, enums raw 0)."""
    out: dict[str, Any] = {}
    for s in DB.get_message_by_name(name).signals:
        if s.name in ("Checksum", "Counter"):
            continue
        if s.choices:
            out[s.name] = 0
            continue
        lo = s.minimum if s.minimum is not None else 0.0
        hi = s.maximum if s.maximum is not None else 0.0
        out[s.name] = min(max(x, lo), hi)
    return out


class FakeApp:
    """Sends every message of its nodes with values derived from the tick number."""

    def __init__(self, nodes: Sequence[str], receives: Sequence[str], done_at: int | None = None):
        self.nodes = tuple(nodes)
        self.receives = tuple(receives)
        self.inputs: list[TickInput] = []
        self.seen: list[dict[str, Any]] = []
        self.done_at = done_at
        self.on_tick: Any = None

    @property
    def done(self) -> bool:
        return (
            self.done_at is not None and bool(self.inputs) and self.inputs[-1].tick >= self.done_at
        )

    def tick(self, inp: TickInput) -> Mapping[str, Mapping[str, Any]]:
        self.inputs.append(inp)
        self.seen.append({n: dict(inp.rx.values(n)) for n in self.receives})
        if self.on_tick is not None:
            self.on_tick(inp)
        return {
            m.name: values_for(m.name, inp.tick) for m in contract.messages_sent_by(*self.nodes)
        }


@pytest.fixture
def buses() -> Iterator[list[can.BusABC]]:
    """Master, follower and observer bus on one fresh virtual channel."""
    channel = f"test-ecu-runner-{next(_channels)}"
    opened = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)
    ]
    try:
        yield opened
    finally:
        for b in opened:
            b.shutdown()


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0.0)) is not None:
        out.append(m)
    return out


def name_of(msg: can.Message) -> str:
    """The DBC message of a frame, or ``PGN n`` for J1939 network management."""
    m = contract.message_of_frame(DB, msg.arbitration_id, msg.is_extended_id)
    return str(m.name) if m is not None else f"PGN {j1939.pgn_of(msg.arbitration_id)}"


def tick_number(msg: can.Message) -> int:
    return int(DB.get_message_by_frame_id(msg.arbitration_id).decode(msg.data)["TickNumber"])


class ManualClock:
    def __init__(self, t_ns: int = 10**12) -> None:
        self.t_ns = t_ns

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, s: float) -> None:
        self.t_ns += round(s * 1e9)


def lockstep_pair(
    buses: list[can.BusABC], clock: Any = lambda: 0, **kw: Any
) -> tuple[EcuRunner, EcuRunner]:
    master = EcuRunner(
        buses[0],
        FakeApp(MASTER_NODES, ["MACHINE_CONTROLS"]),
        role=Role.MASTER,
        mode=Mode.LOCKSTEP,
        clock=clock,
        **kw,
    )
    follower = EcuRunner(
        buses[1],
        FakeApp(FOLLOWER_NODES, ["VEHICLE_POSE", "CCVS1"]),
        role=Role.FOLLOWER,
        mode=Mode.LOCKSTEP,
        clock=clock,
    )
    return master, follower


# ---------------------------------------------------------------------------- lock-step
def test_lockstep_order_per_tick(buses: list[can.BusABC]) -> None:
    master, follower = lockstep_pair(buses)
    n = 60
    for _ in range(n):
        assert master.step()
        assert follower.step()
    frames = drain(buses[2])
    m_sched, f_sched = Schedule(MASTER_NODES), Schedule(FOLLOWER_NODES)
    claim = f"PGN {j1939.PGN_ADDRESS_CLAIMED}"
    # each side claims its addresses first, the master's with the simulator's
    m_claims = [claim] * len(master.network.nodes)
    assert master.network.nodes == [*MASTER_NODES, "SIMULATOR"]
    assert follower.network.nodes == list(FOLLOWER_NODES)
    assert [j1939.source_of(f.arbitration_id) for f in frames[: len(m_claims)]] == [
        contract.source_address(node) for node in master.network.nodes
    ]
    expected: list[tuple[str, int]] = [(c, 0) for c in m_claims]
    for k in range(n):
        if k == 0:
            expected += [(name, 0) for name in m_sched.due(0)]
            expected.append((contract.SIM_TICK, 0))
            expected += [(claim, 0)] * len(FOLLOWER_NODES)
            expected += [(name, 0) for name in f_sched.due(0)]
            expected.append((contract.SIM_TICK_ACK, 0))
            continue
        expected += [(name, k) for name in m_sched.due(k)]
        expected.append((contract.SIM_TICK, k))
        expected += [(name, k) for name in f_sched.due(k)]
        expected.append((contract.SIM_TICK_ACK, k))
    got = []
    for msg in frames:
        name = name_of(msg)
        tick = tick_number(msg) if name in (contract.SIM_TICK, contract.SIM_TICK_ACK) else None
        got.append((name, tick if tick is not None else round(msg.timestamp / (T_NS / 1e9))))
    assert got == expected
    # DM1 (1 s) only at tick 0 and 50, CCVS1 (100 ms) every 5th tick
    assert [k for name, k in got if name == "DM1_VEHICLE"] == [0, 50]
    assert [k for name, k in got if name == "CCVS1"] == list(range(0, n, 5))


def test_master_waits_for_the_ack_before_the_next_tick(buses: list[can.BusABC]) -> None:
    master, follower = lockstep_pair(buses)
    assert master.step()
    assert not master.step()  # no ACK(0) yet: tick 1 must not run
    assert master.ticks_run == 1
    assert follower.step()
    assert not follower.step()  # no SIM_TICK(1) yet
    assert master.step()
    assert master.ticks_run == 2 and follower.ticks_run == 1


def test_lockstep_time_is_simulated_and_data_flows_one_tick_later(
    buses: list[can.BusABC],
) -> None:
    master, follower = lockstep_pair(buses)
    for _ in range(20):
        master.step()
        follower.step()
    m_app: FakeApp = master.app  # type: ignore[assignment]
    f_app: FakeApp = follower.app  # type: ignore[assignment]
    assert [i.now_ns for i in m_app.inputs] == [k * T_NS for k in range(20)]
    assert [i.now_ns for i in f_app.inputs] == [k * T_NS for k in range(20)]
    assert [i.t_s for i in f_app.inputs] == [k * 20 / 1000 for k in range(20)]
    # the operator sees the state of the same tick (frames precede SIM_TICK(k)) ...
    for k, seen in enumerate(f_app.seen):
        assert seen["VEHICLE_POSE"]["PositionX"] == pytest.approx(k, abs=0.01)
        assert seen["CCVS1"]["WheelBasedVehicleSpeed"] == pytest.approx(k - k % 5, abs=0.01)
    # ... the plant at tick k the controls the operator sent at tick k - 1
    for k, seen in enumerate(m_app.seen[1:], start=1):
        assert seen["MACHINE_CONTROLS"]["ThrottleRequest"] == pytest.approx(k - 1, abs=0.4)
    # and each side got exactly one new frame per message per tick
    assert all(i.received == {"MACHINE_CONTROLS": 1, "SIM_TICK_ACK": 1} for i in m_app.inputs[1:])
    assert all(i.rx.valid("MACHINE_CONTROLS", i.now_ns) for i in m_app.inputs[1:])


def test_lockstep_is_deterministic(buses: list[can.BusABC]) -> None:
    def run(bs: list[can.BusABC]) -> list[tuple[int, bytes, float]]:
        master, follower = lockstep_pair(bs)
        for _ in range(30):
            master.step()
            follower.step()
        return [(m.arbitration_id, bytes(m.data), m.timestamp) for m in drain(bs[2])]

    first = run(buses)
    channel = f"test-ecu-runner-{next(_channels)}"
    again = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)
    ]
    try:
        assert run(again) == first
    finally:
        for b in again:
            b.shutdown()


def test_follower_reacks_a_repeated_sim_tick_without_stepping(buses: list[can.BusABC]) -> None:
    master, follower = lockstep_pair(buses)
    master.step()
    follower.step()
    drain(buses[2])
    master.send_sim_tick(0)  # the start-up resend of SIM_TICK(0)
    assert not follower.step()
    assert follower.ticks_run == 1
    acks = [tick_number(m) for m in drain(buses[2]) if name_of(m) == contract.SIM_TICK_ACK]
    assert acks == [0]


def test_startup_resends_sim_tick_until_the_peer_answers(buses: list[can.BusABC]) -> None:
    clock = ManualClock()
    master = EcuRunner(
        buses[0],
        FakeApp(MASTER_NODES, ["MACHINE_CONTROLS"]),
        role=Role.MASTER,
        mode=Mode.LOCKSTEP,
        clock=clock,
        resend_s=0.25,
        startup_timeout_s=30.0,
    )
    assert master.step()
    for _ in range(4):
        clock.advance(0.25)
        assert not master.step()
    assert master.stats.sim_tick_resends == 4
    ticks = [tick_number(m) for m in drain(buses[2]) if name_of(m) == contract.SIM_TICK]
    assert ticks == [0] * 5
    # a follower that connects now answers the repeated SIM_TICK(0)
    follower = EcuRunner(
        buses[1],
        FakeApp(FOLLOWER_NODES, ["VEHICLE_POSE"]),
        role=Role.FOLLOWER,
        mode=Mode.LOCKSTEP,
        clock=clock,
    )
    clock.advance(0.25)
    assert not master.step()  # resends SIM_TICK(0)
    assert follower.step()
    assert master.step()
    assert master.last_tick == 1 and not master.degraded


def test_startup_timeout_then_ticks_at_real_time_pace(buses: list[can.BusABC]) -> None:
    clock = ManualClock()
    master = EcuRunner(
        buses[0],
        FakeApp(MASTER_NODES, ["MACHINE_CONTROLS"]),
        role=Role.MASTER,
        mode=Mode.LOCKSTEP,
        clock=clock,
        startup_timeout_s=5.0,
    )
    master.step()
    clock.advance(4.99)
    assert not master.step()
    clock.advance(0.01)
    assert master.step()
    assert master.degraded and master.stats.ack_timeouts == 1
    clock.advance(0.019)
    assert not master.step()  # degraded: one tick per period, not as fast as possible
    clock.advance(0.001)
    assert master.step()
    assert master.ticks_run == 3


def test_lost_acks_time_out_warn_and_resume(
    buses: list[can.BusABC], caplog: pytest.LogCaptureFixture
) -> None:
    clock = ManualClock()
    master, follower = lockstep_pair(buses, clock=clock, lockstep_timeout_s=2.0)
    for _ in range(10):
        master.step()
        follower.step()
    assert master.ticks_run == 10 and follower.ticks_run == 10
    master.step()  # tick 10; the follower is now silent
    clock.advance(1.999)
    assert not master.step()
    with caplog.at_level(logging.WARNING, logger="bus.ecu"):
        clock.advance(0.001)
        assert master.step()
    assert master.degraded and master.stats.ack_timeouts == 1
    assert any("SIM_TICK_ACK" in r.getMessage() for r in caplog.records)
    for _ in range(5):  # keeps ticking, one per period, so the watchdog can act
        clock.advance(0.02)
        assert master.step()
    assert master.ticks_run == 17
    # the follower comes back: it follows the master's ticks again, the master waits again
    drain(buses[1])
    follower.cadence.buffer.clear()  # type: ignore[attr-defined]
    clock.advance(0.02)
    master.step()  # tick 17
    follower.step()  # 17 after 9: refused until the next tick goes on from it
    assert follower.last_tick == 9 and follower.stats.ticks_refused == 1
    clock.advance(0.02)
    master.step()  # tick 18, still without ACKs
    assert follower.step()
    assert follower.last_tick == 18
    assert master.step()  # ACK(18) arrived: tick 19
    assert not master.degraded
    clock.advance(1.0)
    assert not master.step()  # waiting for ACK(19) again, no real-time ticking


def test_missing_values_for_a_due_message_is_an_error(buses: list[can.BusABC]) -> None:
    class Lazy(FakeApp):
        def tick(self, inp: TickInput) -> Mapping[str, Mapping[str, Any]]:
            return {}

    runner = EcuRunner(
        buses[0], Lazy(MASTER_NODES, []), role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0
    )
    with pytest.raises(RuntimeError, match="VEHICLE_POSE"):
        runner.step()


def test_run_stops_at_max_ticks_done_and_stop_event() -> None:
    runner, _, _ = realtime_runner(Role.MASTER, FakeApp(MASTER_NODES, []))
    assert runner.run(threading.Event(), max_ticks=7).ticks == 7
    runner, _, _ = realtime_runner(Role.MASTER, FakeApp(MASTER_NODES, [], done_at=3))
    assert runner.run(threading.Event()).ticks == 4  # ticks 0..3, stops after "done"
    runner, _, _ = realtime_runner(Role.MASTER, FakeApp(MASTER_NODES, []))
    stop = threading.Event()
    stop.set()
    assert runner.run(stop).ticks == 0


# ---------------------------------------------------------------------------- real time
class FakeTimeBus:
    """A bus whose ``recv(timeout)`` lets the injected clock pass ``timeout``."""

    def __init__(self, clock: ManualClock) -> None:
        self._clock = clock
        self.sent: list[tuple[int, can.Message]] = []
        self.inbox: collections.deque[tuple[int, can.Message]] = collections.deque()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self._clock(), msg))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.inbox and self.inbox[0][0] <= self._clock():
            return self.inbox.popleft()[1]
        wait = round((timeout or 0.0) * 1e9)
        if self.inbox and self.inbox[0][0] <= self._clock() + wait:
            self._clock.t_ns = self.inbox[0][0]
            return self.inbox.popleft()[1]
        self._clock.t_ns += wait
        return None

    def shutdown(self) -> None:
        pass


def realtime_runner(role: Role, app: FakeApp) -> tuple[EcuRunner, ManualClock, FakeTimeBus]:
    clock = ManualClock()
    bus = FakeTimeBus(clock)
    runner = EcuRunner(bus, app, role=role, mode=Mode.REALTIME, clock=clock)  # type: ignore[arg-type]
    return runner, clock, bus


def test_realtime_ticks_on_absolute_deadlines_without_drift() -> None:
    app = FakeApp(MASTER_NODES, [])
    runner, clock, _ = realtime_runner(Role.MASTER, app)
    t0 = clock()
    app.on_tick = lambda inp: clock.advance(0.007)  # every tick costs 7 ms of wall time
    for _ in range(100):
        while not runner.step(timeout_s=0.05):
            pass
    starts = [i.now_ns for i in app.inputs]
    assert starts == [t0 + k * T_NS for k in range(100)]
    assert runner.stats.overruns == 0
    assert [i.t_s for i in app.inputs] == [k * 20 / 1000 for k in range(100)]


def test_realtime_overrun_catches_up_and_is_counted() -> None:
    app = FakeApp(MASTER_NODES, [])
    runner, clock, _ = realtime_runner(Role.MASTER, app)
    t0 = clock()

    def slow(inp: TickInput) -> None:
        if inp.tick == 3:
            clock.advance(0.05)  # tick 3 takes 2.5 periods

    app.on_tick = slow
    for _ in range(10):
        while not runner.step(timeout_s=0.05):
            pass
    starts = [(i.now_ns - t0) // 1_000_000 for i in app.inputs]
    # ticks 4 and 5 start late, back to back, then the grid is met again
    assert starts == [0, 20, 40, 60, 110, 110, 120, 140, 160, 180]
    assert runner.stats.overruns == 1  # tick 4 started 30 ms (> one period) late
    assert runner.stats.max_lateness_ns == 30_000_000
    assert runner.stats.ticks == 10


def test_realtime_master_does_not_wait_for_acks() -> None:
    app = FakeApp(MASTER_NODES, [])
    runner, _, bus = realtime_runner(Role.MASTER, app)
    for _ in range(5):
        while not runner.step(timeout_s=0.05):
            pass
    names = [name_of(m) for _, m in bus.sent]
    assert names.count(contract.SIM_TICK) == 5
    claims = names.count(f"PGN {j1939.PGN_ADDRESS_CLAIMED}")
    assert claims == len(runner.network.nodes)
    assert names.index(contract.SIM_TICK) == claims + len(Schedule(MASTER_NODES).due(0))


def test_realtime_follower_acks_the_last_sim_tick_seen() -> None:
    from bus.codec import Packer

    app = FakeApp(FOLLOWER_NODES, ["VEHICLE_POSE"])
    runner, clock, bus = realtime_runner(Role.FOLLOWER, app)
    packer = Packer()
    t0 = clock()
    # the plant's SIM_TICK 41 arrives 5 ms into the follower's first period
    bus.inbox.append(
        (t0 + 5_000_000, packer.pack(contract.SIM_TICK, {"TickNumber": 41, "SimTime": 0.82}))
    )
    for _ in range(3):
        while not runner.step(timeout_s=0.05):
            pass
    acks = [(t, tick_number(m)) for t, m in bus.sent if name_of(m) == contract.SIM_TICK_ACK]
    assert acks == [(t0 + T_NS, 41)]  # once, at the follower's next tick
    # its own frames are on its own clock: ticks 0, 1, 2
    assert [i.tick for i in app.inputs] == [0, 1, 2]
    # parser time in real time is the (injected) monotonic clock
    assert app.inputs[1].received == {contract.SIM_TICK: 1}
    assert app.inputs[1].rx.last_seen_ns(contract.SIM_TICK) == t0 + 5_000_000
