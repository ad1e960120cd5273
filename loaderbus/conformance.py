"""Conformance of whatever ECU is on the bus to the DBC contract: ``loaderbus conformance``.

The checker plays the peer of the role under test and judges it from the frames only, as
a test bench with a real ECU would:

- ``plant``: it sends the operator's controls (MACHINE_CONTROLS with its lever echo,
  BJM1, and SIM_TICK_ACK for each SIM_TICK, so a lock-step plant runs too) through a
  script: idle, full throttle, lift, controls withdrawn, controls back;
- ``operator``: it sends a canned machine-state stream (a machine standing at the start
  pose, engine at idle, SIM_TICK every tick), then withdraws it.

Checks (each a pass or fail with what was seen): every message the role's nodes send
present at its DBC cycle time (median period within ±20 %), CRCs and alive counters right,
values in their DBC range, an address claim from each node (asked for with a Request),
and plausible responses: for a plant, throttle raises engine speed, the lift lever raises
the bucket, withdrawn controls bring CONTROLS_LOST (its safe state) within the documented
watchdog time and it clears when they return; for an operator, a standing machine gets
throttle or a direction, and withdrawn machine state gets the brakes and
MACHINE_STATE_LOST. Time is the bus's: the SimTime of the last SIM_TICK when there is one
(a lock-step ECU), else the wall clock.
"""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import can
from cantools.database.can import Database

from bus.codec import Packer, Parser
from bus.j1939 import (
    GLOBAL,
    PGN_ADDRESS_CLAIMED,
    PGN_REQUEST,
    NetworkLayer,
    identifier,
    is_network_frame,
    pgn_of,
    source_of,
)
from dbc import contract
from dbc.diagnostics import Dtc, dm1_faults, dm1_message_of
from dbc.signals import (
    controls_to_messages,
    machine_nodes,
    operator_nodes,
    state_to_messages,
)
from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace, load_workplace

ROLES = ("plant", "operator")
#: A message's median period may differ from its DBC cycle time by this share.
CYCLE_TOLERANCE = 0.2
#: The plant's documented watchdog (machine.toml ``ecu.watchdog_timeout``) plus the
#: latency of a DM1 sent on the change, and slack for a bench on a busy machine (s).
SAFE_STATE_WITHIN_S = 0.5
#: A message needs this many periods seen to judge its cycle time.
MIN_PERIODS = 3


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class Report:
    role: str
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    def add(self, name: str, passed: bool, detail: str) -> None:
        self.checks.append(Check(name, bool(passed), detail))

    def to_dict(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "passed": self.passed,
            "checks": [asdict(c) for c in self.checks],
        }

    def text(self) -> str:
        lines = [f"{'PASS' if c.passed else 'FAIL'}  {c.name}: {c.detail}" for c in self.checks]
        verdict = "conforms" if self.passed else "does not conform"
        failed = sum(not c.passed for c in self.checks)
        lines.append(f"{self.role}: {verdict} ({len(self.checks) - failed}/{len(self.checks)})")
        return "\n".join(lines)


@dataclass
class _Step:
    """One part of the script: what the checker sends for ``duration_s`` of bus time."""

    name: str
    duration_s: float
    send: bool = True
    controls: Controls = field(default_factory=Controls)
    state: MachineState = field(default_factory=MachineState)


class _Bench:
    """The checker on the bus: sends the script, records everything it receives."""

    def __init__(self, bus: can.BusABC, db: Database, tested: list[str], peer: list[str]) -> None:
        self.bus = bus
        self.db = db
        self.packer = Packer(db)
        self.tested = tested
        self.expected = [
            m.name
            for m in contract.messages_sent_by(*tested, db=db)
            if m.cycle_time and m.name not in (contract.SIM_TICK, contract.SIM_TICK_ACK)
        ]
        self.parser = Parser(db, [*self.expected, contract.SIM_TICK])
        self.network = NetworkLayer((), db)
        self.peer_sa = contract.source_address(peer[0], db)
        self.arrivals: dict[str, list[float]] = {n: [] for n in self.expected}
        self.claims: dict[int, bytes] = {}
        self.samples: list[tuple[str, float, dict[str, Any]]] = []  # (step, t, values)
        self.dm1: list[tuple[str, float, set[int]]] = []
        self.sim_s: float | None = None
        self._wall0 = time.monotonic()

    def now_s(self) -> float:
        return self.sim_s if self.sim_s is not None else time.monotonic() - self._wall0

    def take(self, msg: can.Message, step: str) -> bool:
        """Record one frame; True for an accepted SIM_TICK."""
        if is_network_frame(msg):
            if pgn_of(msg.arbitration_id) == PGN_ADDRESS_CLAIMED and len(msg.data) == 8:
                self.claims[source_of(msg.arbitration_id)] = bytes(msg.data)
            for source, pgn, payload in self.network.on_frame(msg, self.now_s()).received:
                whole = self.network.delivered(source, pgn, payload, self.now_s())
                if whole is not None:
                    self._accepted(self.parser.update(round(self.now_s() * 1e9), whole), step)
            return False
        name = self.parser.update(round(self.now_s() * 1e9), msg)
        if name == contract.SIM_TICK:
            self.sim_s = float(self.parser.values(name)["SimTime"])
            return True
        self._accepted(name, step)
        return False

    def _accepted(self, name: str | None, step: str) -> None:
        if name is None:
            return
        t = self.now_s()
        self.arrivals[name].append(t)
        values = dict(self.parser.values(name))
        self.samples.append((step, t, {f"{name}.{k}": v for k, v in values.items()}))
        if name.startswith("DM1_"):
            faults = dm1_faults(values, self.parser.payload(name))
            self.dm1.append((step, t, {f.spn for f in faults}))

    def request_claims(self) -> None:
        self.bus.send(
            can.Message(
                arbitration_id=identifier(6, PGN_REQUEST, self.peer_sa, GLOBAL),
                data=PGN_ADDRESS_CLAIMED.to_bytes(3, "little"),
            )
        )

    def series(self, signal: str, step: str) -> list[float]:
        return [float(v[signal]) for s, _, v in self.samples if s == step and signal in v]


def run_plant_checks(bus: can.BusABC, *, db: Database | None = None, scale: float = 1.0) -> Report:
    """Check the plant (machine-side nodes) on ``bus``; ``scale`` stretches the script."""
    db = db or contract.load_database()
    bench = _Bench(bus, db, list(machine_nodes(db)), list(operator_nodes(db)))
    neutral = Controls(brake=1.0)
    script = [
        _Step("idle", 2.0 * scale, controls=neutral),
        _Step("throttle", 3.0 * scale, controls=Controls(throttle=1.0, brake=1.0)),
        _Step("lift", 3.0 * scale, controls=Controls(throttle=0.6, brake=1.0, lift=1.0)),
        _Step("withdrawn", 1.5 * scale, send=False),
        _Step("back", 1.5 * scale, controls=neutral),
    ]
    _drive(bench, script, send=_controls_sender(bench))
    report = Report("plant")
    _passive(report, bench)
    rpm = "EEC1.EngineSpeed"
    idle, full = bench.series(rpm, "idle"), bench.series(rpm, "throttle")
    rise = (max(full) - idle[-1]) if idle and full else float("nan")
    report.add("throttle raises engine speed", rise >= 300.0, f"+{rise:.0f} rpm (needs 300)")
    height = "IMPLEMENT_STATE.BucketHeight"
    lifted = bench.series(height, "lift")
    gain = (max(lifted) - lifted[0]) if lifted else float("nan")
    report.add("lift lever raises the bucket", gain >= 0.1, f"+{gain:.3f} m (needs 0.1)")
    lost = int(Dtc.CONTROLS_LOST)
    vehicle = dm1_message_of(Dtc.CONTROLS_LOST.node)
    start = _step_start(bench, "withdrawn")
    on = [t for s, t, spns in bench.dm1 if s == "withdrawn" and lost in spns]
    within = bool(on) and on[0] - start <= SAFE_STATE_WITHIN_S
    report.add(
        "controls withdrawn bring the safe state",
        within,
        f"CONTROLS_LOST in {vehicle} after {on[0] - start:.2f} s (limit {SAFE_STATE_WITHIN_S} s)"
        if on
        else f"no CONTROLS_LOST in {vehicle} within {script[3].duration_s} s",
    )
    back = [spns for s, _, spns in bench.dm1 if s == "back"]
    report.add(
        "the safe state ends when controls return",
        bool(back) and lost not in back[-1],
        "CONTROLS_LOST cleared" if back and lost not in back[-1] else "still reported",
    )
    return report


def run_operator_checks(
    bus: can.BusABC,
    *,
    db: Database | None = None,
    scale: float = 1.0,
    workplace: Workplace | None = None,
) -> Report:
    """Check the operator side on ``bus`` against a canned machine-state stream: a machine
    standing at ``workplace``'s start pose (default: the built-in site)."""
    db = db or contract.load_database()
    bench = _Bench(bus, db, list(operator_nodes(db)), list(machine_nodes(db)))
    site = workplace if workplace is not None else load_workplace()
    standing = MachineState(
        x_m=site.start_x, z_m=site.a, theta_deg=site.start_theta, engine_speed_rpm=800.0
    )
    script = [
        _Step("standing", 4.0 * scale, state=standing),
        _Step("withdrawn", 2.0 * scale, send=False),
    ]
    _drive(bench, script, send=_state_sender(bench))
    report = Report("operator")
    _passive(report, bench)
    throttle = bench.series("MACHINE_CONTROLS.ThrottleRequest", "standing")
    direction = [
        v
        for s, _, d in bench.samples
        if s == "standing"
        for k, v in d.items()
        if k == "MACHINE_CONTROLS.Direction"
    ]
    moves = bool(throttle) and (
        max(throttle) > 5.0 or any(d not in ("NEUTRAL", 0) for d in direction)
    )
    report.add(
        "a standing machine gets throttle or a direction",
        moves,
        f"throttle up to {max(throttle, default=0):.0f} %, "
        f"directions {sorted(set(map(str, direction)))}",
    )
    brake = bench.series("MACHINE_CONTROLS.ServiceBrake", "withdrawn")
    lost = int(Dtc.MACHINE_STATE_LOST)
    flagged = [t for s, t, spns in bench.dm1 if s == "withdrawn" and lost in spns]
    report.add(
        "withdrawn machine state gets the brakes",
        bool(brake) and brake[-1] >= 50.0,
        f"service brake {brake[-1]:.0f} % at the end" if brake else "no controls sent",
    )
    report.add(
        "withdrawn machine state is reported",
        bool(flagged),
        "MACHINE_STATE_LOST in DM1" if flagged else "no MACHINE_STATE_LOST in DM1",
    )
    return report


# ----------------------------------------------------------------------------- the loop


Sender = Callable[[_Step, float], None]


def _drive(bench: _Bench, script: list[_Step], send: Sender) -> None:
    """Run the script: every tick (a SIM_TICK, else 20 ms of wall time) send the step's
    frames, answer the SIM_TICK; the bus's time decides when a step ends."""
    period_s = contract.tick_period_s(bench.db)
    bench.request_claims()
    for step in script:
        bench.samples.append((step.name, bench.now_s(), {"step": step.name}))
        end = bench.now_s() + step.duration_s
        wall_end = time.monotonic() + step.duration_s * 4 + 5.0  # a stalled bus ends too
        next_wall = time.monotonic()
        while bench.now_s() < end and time.monotonic() < wall_end:
            msg = bench.bus.recv(timeout=max(0.0, next_wall - time.monotonic()))
            ticked = msg is not None and bench.take(msg, step.name)
            if ticked or (bench.sim_s is None and time.monotonic() >= next_wall):
                send(step, bench.now_s())
                next_wall = time.monotonic() + period_s
            elif bench.sim_s is not None and time.monotonic() >= next_wall:
                next_wall = time.monotonic() + period_s


def _controls_sender(bench: _Bench) -> Sender:
    def send(step: _Step, t_s: float) -> None:
        if step.send:
            for name, values in controls_to_messages(step.controls).items():
                bench.bus.send(bench.packer.pack(name, values, timestamp=t_s))
        if bench.sim_s is not None:
            number = int(bench.parser.values(contract.SIM_TICK)["TickNumber"])
            bench.bus.send(bench.packer.pack(contract.SIM_TICK_ACK, {"TickNumber": number}))

    return send


def _state_sender(bench: _Bench) -> Sender:
    period_ms = round(contract.tick_period_s(bench.db) * 1000)
    cycles = {m.name: int(m.cycle_time or 0) for m in bench.db.messages}
    count = [0]

    def send(step: _Step, t_s: float) -> None:
        k = count[0]
        count[0] += 1
        if step.send:
            for name, values in state_to_messages(step.state).items():
                if cycles[name] and (k * period_ms) % cycles[name] == 0:
                    bench.bus.send(bench.packer.pack(name, values, timestamp=k * period_ms / 1e3))
        tick = {"TickNumber": k, "SimTime": k * period_ms / 1e3}
        bench.bus.send(bench.packer.pack(contract.SIM_TICK, tick))

    return send


def _step_start(bench: _Bench, step: str) -> float:
    return next(t for s, t, v in bench.samples if s == step and v.get("step") == step)


def _passive(report: Report, bench: _Bench) -> None:
    db = bench.db
    for name in bench.expected:
        cycle_s = (db.get_message_by_name(name).cycle_time or 0) / 1000.0
        times = bench.arrivals[name]
        periods = [b - a for a, b in itertools.pairwise(times) if b > a]
        if len(periods) < MIN_PERIODS:
            report.add(f"{name} at its cycle time", False, f"{len(times)} frames seen")
            continue
        median = statistics.median(periods)
        ok = abs(median - cycle_s) <= CYCLE_TOLERANCE * cycle_s
        report.add(
            f"{name} at its cycle time",
            ok,
            f"median period {median * 1000:.0f} ms, DBC {cycle_s * 1000:.0f} ms",
        )
    stats: Mapping[str, Mapping[str, int]] = bench.parser.stats.messages
    for kind, what in (("bad_crc", "CRCs"), ("bad_counter", "alive counters")):
        bad = {n: c[kind] for n, c in stats.items() if c[kind] and n in bench.expected}
        report.add(what + " right", not bad, f"errors: {bad}" if bad else "no error")
    wrong = {n: c["bad_length"] for n, c in stats.items() if c["bad_length"]}
    report.add("frame lengths right", not wrong, f"errors: {wrong}" if wrong else "no error")
    out = {
        n: c["out_of_range"] for n, c in stats.items() if c["out_of_range"] and n in bench.expected
    }
    report.add(
        "values in their DBC range", not out, f"outside: {out}" if out else "every value in range"
    )
    for node in bench.tested:
        sa = contract.source_address(node, db)
        report.add(
            f"{node} claims its address",
            sa in bench.claims,
            f"Address Claimed from 0x{sa:02X}" if sa in bench.claims else f"none from 0x{sa:02X}",
        )
