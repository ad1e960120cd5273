"""Faults in the closed loop (issue 13), judged from the frames on the bus as a user with
a log of a real machine would: the operator's link runs through the fault-injecting bus
(:class:`bus.transports.faults.FaultyBus`), an observer on the undamaged bus records.

- 5 % of the frames lost each way, 2 % corrupted, 20 ± 20 ms of latency jitter on the bus
  clock: a full cycle completes, and the corrupted frames are rejected by CRC and counted;
- two 500 ms blackouts of the operator's link while the machine moves: the plant goes to
  its safe state (CONTROLS_LOST in DM1_VEHICLE at once), brakes at the rate its brakes
  give (to a stop within their distance when it can), holds the bucket, clears the code
  when controls return, and the cycle resumes and completes.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import can
import pytest
from helpers.dm1 import BusReader

from bus.codec import Parser
from bus.ecu import EcuRunner, Mode, Role
from bus.j1939 import DM1_CHANGE_INTERVAL_S
from bus.transports.faults import FaultyBus
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
_channels = itertools.count()
#: The blackouts (start, end in simulated s, whether the bucket is moving then): while the
#: default machine drives to the pile at about 1.6 m/s, and while it reverses from the pile
#: at about 2 m/s raising the bucket; at its brakes' 4-5 m/s2 it stops within each.
BLACKOUTS = ((2.0, 2.5, False), (9.0, 9.5, True))
#: Everything on the bus but the simulation's own lock-step handshake (no real machine
#: has SIM_TICK): a lock-step blackout of the machine's frames and the operator's.
MACHINE_BUS = [
    m.name for m in DB.messages if m.name not in (contract.SIM_TICK, contract.SIM_TICK_ACK)
]


def _machine_value(section: str, key: str) -> float:
    return float(load_machine()[section][key])


@dataclass
class Seen:
    """The observer's record: per message, (simulated time, values) of each frame taken."""

    rows: dict[str, list[tuple[float, dict[str, Any]]]] = field(default_factory=dict)
    dm1: list[tuple[float, set[int]]] = field(default_factory=list)  # DM1_VEHICLE SPNs
    sim_s: float = 0.0
    cycles: int = 0

    def series(self, name: str, signal: str, t0: float, t1: float) -> list[tuple[float, float]]:
        return [(t, float(v[signal])) for t, v in self.rows.get(name, []) if t0 <= t <= t1]


class Observer:
    """Reads the undamaged bus: every frame, stamped with the last SIM_TICK's time."""

    KEEP = ("VEHICLE_POSE", "VEHICLE_MOTION", "IMPLEMENT_STATE", "PAYLOAD", "OPERATOR_STATUS")

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.parser = Parser(DB)
        self.reader = BusReader(self.parser, DB)
        self.seen = Seen()

    def take(self, msg: can.Message) -> None:
        s = self.seen
        name = self.reader.update(round(s.sim_s * 1e9), msg)
        if name == contract.SIM_TICK:
            s.sim_s = float(self.parser.values(name)["SimTime"])
        elif name in self.KEEP:
            s.rows.setdefault(name, []).append((s.sim_s, dict(self.parser.values(name))))
            if name == "OPERATOR_STATUS":
                s.cycles = int(self.parser.values(name)["CycleCount"])
        elif name == "DM1_VEHICLE":
            s.dm1.append((s.sim_s, {f.spn for f in self.reader.faults(name)}))

    def drain(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.take(msg)


@pytest.fixture
def channel() -> Iterator[str]:
    yield f"fault-scenario-{next(_channels)}"


def _apps() -> tuple[PlantApplication, OperatorApplication]:
    site = Workplace.from_values(workplace.load_values())
    plant = PlantApplication(load_machine(), site, tick_period_s=PERIOD_S)
    return plant, OperatorApplication(load_operator(), site, cycles=1, db=DB)


def test_a_cycle_completes_through_loss_corruption_and_jitter(channel: str) -> None:
    """Both directions of the operator's link lose 5 % of the machine's and the operator's
    frames and corrupt 2 %; what the operator receives comes 0..40 ms late on the bus
    clock (0-2 ticks), each id in order (a CAN bus keeps one sender's frames of one id in
    order). Lock-step, each ECU on its own thread: the simulation's handshake is spared
    (no real machine has it), and no share of the CPU can make a frame late."""
    faults = [
        {"kind": "corrupt", "probability": 0.02, "direction": "both", "messages": MACHINE_BUS},
        {"kind": "drop", "probability": 0.05, "direction": "both", "messages": MACHINE_BUS},
        {
            "kind": "delay",
            "delay_ms": 20.0,
            "jitter_ms": 20.0,
            "keep_order": True,
            "messages": MACHINE_BUS,
        },
    ]
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, operator_inner, observer_bus = buses
    operator_bus = FaultyBus.around(operator_inner, faults, seed=5)
    plant_app, operator_app = _apps()
    plant = EcuRunner(
        plant_bus, plant_app, role=Role.MASTER, mode=Mode.LOCKSTEP, lockstep_timeout_s=30, db=DB
    )
    operator = EcuRunner(operator_bus, operator_app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, db=DB)
    stop = threading.Event()
    threads = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in (plant, operator)]
    obs = Observer(observer_bus)
    try:
        for t in threads:
            t.start()
        deadline = time.monotonic() + 300.0
        while obs.seen.cycles < 1:
            assert time.monotonic() < deadline, f"no cycle within 300 s (at {obs.seen.sim_s} s)"
            msg = observer_bus.recv(timeout=0.1)
            if msg is not None:
                obs.take(msg)
            elif not threads[1].is_alive():  # the operator finished: its last frames are in
                break
            assert threads[0].is_alive(), "the plant's thread ended"
            assert obs.seen.sim_s < 200.0, "the cycle did not complete in 200 simulated s"
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=10)
        operator_bus.shutdown()  # closes its inner bus
        plant_bus.shutdown()
        observer_bus.shutdown()
    assert obs.seen.cycles >= 1, "the operator finished without a completed cycle on the bus"
    assert plant.stats.ack_timeouts == 0  # lock-step held throughout
    counts = operator_bus.counts
    assert counts["rx drop"] > 0 and counts["tx drop"] > 0 and counts["rx delay"] > 1000
    assert counts["rx corrupt"] > 0 and counts["tx corrupt"] > 0
    # corrupted frames were rejected by their CRC on both sides, and counted
    assert operator.parser.stats.total["bad_crc"] > 0
    assert plant.parser.stats.total["bad_crc"] > 0
    # the load went into the truck
    payload = obs.seen.rows["PAYLOAD"][-1][1]
    assert float(payload["ReceiverPayload"]) > 3000.0


def _lockstep_session(
    channel: str,
    faults: list[dict[str, Any]],
    on_frame: Callable[[can.Message, Seen], None] | None = None,
) -> tuple[Seen, EcuRunner, FaultyBus]:
    """A lock-step session stepped in this thread, the operator's link through ``faults``,
    until the first cycle is complete (at most 80 simulated s): what the observer saw, the
    plant's runner and the fault bus."""
    buses = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)
    ]
    plant_bus, operator_inner, observer_bus = buses
    operator_bus = FaultyBus.around(operator_inner, faults)
    plant_app, operator_app = _apps()
    plant = EcuRunner(
        plant_bus, plant_app, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
    )
    operator = EcuRunner(
        operator_bus, operator_app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
    )
    obs = Observer(observer_bus)
    try:
        for _ in range(round(80.0 / PERIOD_S)):
            assert plant.step()
            assert operator.step()
            while (msg := observer_bus.recv(timeout=0.0)) is not None:
                obs.take(msg)
                if on_frame is not None:
                    on_frame(msg, obs.seen)
            if obs.seen.cycles >= 1:
                break
    finally:
        operator_bus.shutdown()
        plant_bus.shutdown()
        observer_bus.shutdown()
    return obs.seen, plant, operator_bus


def test_a_blackout_brings_the_safe_state_and_the_cycle_resumes(channel: str) -> None:
    """Lock-step, bit for bit reproducible: the operator's link is cut (both ways, every
    frame but the simulation's handshake) for 500 ms of simulated time while the machine
    reverses from the pile."""
    faults = [
        {
            "kind": "blackout",
            "direction": "both",
            "start_s": start,
            "end_s": end,
            "messages": MACHINE_BUS,
        }
        for start, end, _ in BLACKOUTS
    ]
    seen, _, operator_bus = _lockstep_session(channel, faults)
    assert seen.cycles >= 1, f"the cycle did not resume and complete (at {seen.sim_s} s)"
    assert operator_bus.counts["rx blackout"] > 0 and operator_bus.counts["tx blackout"] > 0

    stops = [_judge_blackout(seen, *blackout) for blackout in BLACKOUTS]
    assert all(stops), "a machine at 1.6-2 m/s stops within 0.4 s of braking"
    # and the cycle resumes: the machine moves again after each blackout
    for _, end, _ in BLACKOUTS:
        after = seen.series("VEHICLE_MOTION", "Speed", end, end + 5.0)
        assert max(abs(v) for _, v in after) > 0.5


def _judge_blackout(seen: Seen, start: float, end: float, bucket_moving: bool) -> bool:
    """The plant's safe state during one blackout, from the frames; True when the machine
    came to a stop within it."""
    watchdog = _machine_value("ecu", "watchdog_timeout")
    lost = Dtc.CONTROLS_LOST
    # CONTROLS_LOST in DM1_VEHICLE: not before the blackout, at once when the watchdog
    # trips (DM1 goes on the change, not up to a second later), cleared when controls return
    on = [t for t, spns in seen.dm1 if lost in spns and t >= start - 1.0]
    assert on and on[0] >= start, f"CONTROLS_LOST not raised by the blackout at {start} s"
    t_lost = on[0]
    assert start + watchdog - PERIOD_S <= t_lost <= start + watchdog + 2 * PERIOD_S
    t_clear = min(t for t, spns in seen.dm1 if t > t_lost and lost not in spns)
    assert end < t_clear <= end + 1.5
    # the machine was moving at speed when the blackout began
    speed = seen.series("VEHICLE_MOTION", "Speed", start - 0.5, end + 1.0)
    v0 = next(abs(v) for t, v in speed if t >= t_lost)
    assert v0 > 1.0, f"the blackout found the machine at {v0} m/s: not a test of braking"
    # in the safe state it brakes at the rate its brakes give ...
    mass = _machine_value("chassis", "operating_mass") + max(
        float(v["BucketPayload"]) for t, v in seen.rows["PAYLOAD"] if t <= t_lost
    )
    decel = _machine_value("driveline", "brake_torque_max") / (
        _machine_value("driveline", "wheel_radius") * mass
    )
    braking = [(t, abs(v)) for t, v in speed if t_lost + PERIOD_S <= t <= end]
    assert all(b[1] <= a[1] + 1e-3 for a, b in itertools.pairwise(braking)), "it sped up"
    moving = [(t, v) for t, v in braking if v > 0.05]
    (ta, va), (tb, vb) = moving[0], moving[-1]
    assert (va - vb) / (tb - ta) >= 0.8 * decel, f"braking at {(va - vb) / (tb - ta):.2f} m/s2"
    # ... and where it comes to a stop within the blackout, within its braking distance
    stopped = next((t for t, v in braking if v < 0.05), None)
    if stopped is not None:
        poses = [
            (float(v["PositionX"]), float(v["PositionZ"]))
            for t, v in seen.rows["VEHICLE_POSE"]
            if t_lost <= t <= stopped
        ]
        travelled = sum(math.dist(a, b) for a, b in itertools.pairwise(poses))
        distance = v0 * 2 * PERIOD_S + 1.15 * v0**2 / (2 * decel) + 0.04  # + pose resolution
        assert travelled <= distance, f"{travelled:.2f} m to stop from {v0:.2f} m/s"
    # the hydraulics hold: the bucket, moving until the blackout, stays where it was
    height = seen.series("IMPLEMENT_STATE", "BucketHeight", start - 0.3, end)
    angle = seen.series("IMPLEMENT_STATE", "BucketAngle", start - 0.3, end)
    before = [(h, a) for (t, h), (_, a) in zip(height, angle, strict=True) if t < start]
    moved = max(h for h, _ in before) - min(h for h, _ in before) > 0.02 or (
        max(a for _, a in before) - min(a for _, a in before) > 1.0
    )
    assert moved == bucket_moving
    held = [(h, a) for (t, h), (_, a) in zip(height, angle, strict=True) if t >= t_lost + PERIOD_S]
    assert max(h for h, _ in held) - min(h for h, _ in held) <= 0.005
    assert max(a for _, a in held) - min(a for _, a in held) <= 0.1
    return stopped is not None


def test_a_stuck_alive_counter_is_caught_and_the_machine_held(channel: str) -> None:
    """The operator's MACHINE_CONTROLS keep their CRC right but their alive counter stuck
    for one simulated second (lock-step): the counter check rejects them, the plant goes
    to its safe state and reports CONTROLS_LOST (not SECOND_CONTROLLER: the counter does
    not go on after its double), and leaves it once the counter runs."""
    start, end = 5.0, 6.0
    faults = [
        {
            "kind": "stuck_counter",
            "direction": "tx",
            "start_s": start,
            "end_s": end,
            "messages": ["MACHINE_CONTROLS"],
        }
    ]
    mc = contract.message_key(DB.get_message_by_name("MACHINE_CONTROLS"))
    counters: list[tuple[float, int]] = []  # the operator's counters as the bus carried them

    def counter(msg: can.Message, seen: Seen) -> None:
        if contract.frame_key(msg.arbitration_id, msg.is_extended_id) == mc:
            counters.append((seen.sim_s, msg.data[1] & 0x0F))

    seen, plant, operator_bus = _lockstep_session(channel, faults, counter)
    stuck = {c for t, c in counters if start + PERIOD_S < t < end}
    assert len(stuck) == 1, "the counter did not stick"
    assert operator_bus.counts["tx stuck_counter"] >= round((end - start) / PERIOD_S) - 1
    assert plant.parser.stats.messages["MACHINE_CONTROLS"]["bad_counter"] >= 40
    # one counter value with two payloads is what a second sender following the counter
    # looks like too, but the same value a third time is a stuck counter: never reported
    # as SECOND_CONTROLLER; the counter check rejects the controls once its tolerance of
    # isolated faults is used up, and CONTROLS_LOST follows a watchdog timeout later
    watchdog = _machine_value("ecu", "watchdog_timeout")
    tolerance = plant.parser.max_counter_faults * PERIOD_S
    assert not any(Dtc.SECOND_CONTROLLER in spns for _, spns in seen.dm1)
    lost = Dtc.CONTROLS_LOST
    on = [t for t, spns in seen.dm1 if lost in spns]
    assert on and start < on[0] <= start + tolerance + watchdog + 3 * PERIOD_S + 1e-9
    first = on[0]
    t_clear = min(t for t, spns in seen.dm1 if t > on[0] and lost not in spns)
    assert end < t_clear <= end + DM1_CHANGE_INTERVAL_S + 0.5
    # held: braking while the counter is stuck, the bucket where it was
    speed = seen.series("VEHICLE_MOTION", "Speed", first + watchdog + 2 * PERIOD_S, end)
    assert len(speed) > 30
    assert all(abs(b) <= abs(a) + 1e-3 for (_, a), (_, b) in itertools.pairwise(speed))
    assert abs(speed[-1][1]) < 0.05
    assert seen.cycles >= 1, "the cycle did not resume and complete"
