"""Issue 13, processes: ECU processes killed (SIGKILL) mid-cycle and started again over the
broker, judged only from the frames an observer on the bus reads.

- a real-time plant killed and started again (back at its start pose): the operator
  reports MACHINE_RESTARTED in DM1_OPERATOR, holds neutral and the brakes meanwhile, then
  starts its cycle again (P0/P1, then on) and the machine stays on the site; before the
  fix it resumed its old phase and ran the machine away;
- a real-time operator killed and started again: the plant reports CONTROLS_LOST and the
  machine stops; the new operator's address claim is OPERATOR_RESTARTED and it drives;
- a lock-step plant killed and started again (its ticks from 0): MACHINE_RESTARTED once,
  the machine stays on the site, and lock-step goes on.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
from helpers.dm1 import BusReader
from helpers.processes import python_env, running, wait_until

from bus.codec import Parser
from bus.transports.broker import BrokerProcess
from dbc import contract
from dbc.diagnostics import Dtc
from operator_ecu.params import load_operator, operator_params

DB = contract.load_database()
TRACKED = (
    contract.SIM_TICK,
    "SIM_TICK_ACK",
    "OPERATOR_STATUS",
    "MACHINE_CONTROLS",
    "VEHICLE_POSE",
    "VEHICLE_MOTION",
    "DM1_OPERATOR",
    "DM1_VEHICLE",
)
_phases = DB.get_message_by_name("OPERATOR_STATUS").get_signal_by_name("Phase").choices or {}
PHASE = {str(name): int(number) for number, name in _phases.items()}
#: Phases of a cycle begun again: initialisation and filling.
CYCLE_START = {PHASE[p] for p in ("P0_INITIALISATION", "P1_BUCKET_FILLING", "P1A_TILT_BACK")}
NEUTRAL = 0  # MACHINE_CONTROLS Direction
SUPERVISION = operator_params(load_operator()).supervision
#: The site: the runaway passed x = 500 m; the whole loading cycle stays within ~15 m.
SITE_M = 40.0
#: What the operator gives up with, and the machine's contacts: none after a restart.
GAVE_UP = {Dtc.OPERATOR_PUSHING, Dtc.OPERATOR_NO_PROGRESS, Dtc.OPERATOR_COLLISION_STOP}
CONTACTS = {Dtc.MACHINE_IN_PILE, Dtc.RECEIVER_COLLISION}


def working(phase: float) -> bool:
    """A phase past filling: the machine is working away from the bank."""
    return PHASE["P2_LEAVING_BANK"] <= phase < PHASE["WAITING_FOR_MACHINE"]


@dataclass(frozen=True)
class Rec:
    """One accepted frame: when it was read (monotonic s), its message, its values (enums
    as numbers) and, for a DM1, its active DTCs with their occurrence counts."""

    t: float
    name: str
    v: dict[str, float]
    dtcs: dict[int, int]


class Watch:
    """An observer client on the broker: every tracked frame it reads, in bus order."""

    def __init__(self, sock: Path) -> None:
        self.bus = can.Bus(interface="loaderbus", channel=str(sock))
        self.reader = BusReader(Parser(DB, TRACKED), DB)
        self.recs: list[Rec] = []

    def read(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0 and (msg := self.bus.recv(left)) is not None:
            name = self.reader.update(time.monotonic_ns(), msg)
            if name is None:
                continue
            dtcs = {}
            if name.startswith("DM1_"):
                dtcs = {f.spn: f.occurrences for f in self.reader.faults(name)}
            self.recs.append(Rec(time.monotonic(), name, self.reader.parser.numbers(name), dtcs))

    def until(self, predicate: Callable[[], object], timeout: float, what: str) -> None:
        """Read frames until ``predicate`` holds; AssertionError after ``timeout`` s."""

        def check() -> object:
            self.read(0.05)
            return predicate()

        wait_until(check, timeout, what, poll=0)

    @property
    def mark(self) -> int:
        return len(self.recs)

    def of(self, name: str, start: int = 0, stop: int | None = None) -> list[tuple[int, Rec]]:
        return [(i, r) for i, r in enumerate(self.recs[start:stop], start) if r.name == name]

    def first(
        self, name: str, start: int, where: Callable[[Rec], bool] = lambda r: True
    ) -> int | None:
        return next((i for i, r in self.of(name, start) if where(r)), None)

    def last(self, name: str) -> Rec | None:
        return next((r for r in reversed(self.recs) if r.name == name), None)

    def sim_time(self, index: int) -> float:
        """The plant's simulated time at record ``index``: its last SIM_TICK before."""
        tick = next(r for r in reversed(self.recs[:index]) if r.name == contract.SIM_TICK)
        return tick.v["SimTime"]

    def close(self) -> None:
        self.bus.shutdown()


class Ecus:
    """ECU processes of one test: started with ``running``, all stopped at the end; their
    logs are added to a failure."""

    def __init__(self, sock: Path, tmp: Path, schedule: str, watch: Watch) -> None:
        self.common = ["-i", "loaderbus", "-c", str(sock), "--schedule", schedule]
        self.tmp, self.env, self.watch = tmp, python_env(), watch
        self.stack = contextlib.ExitStack()
        self.procs: list[tuple[str, subprocess.Popen[str]]] = []

    def start(self, label: str, module: str, *extra: str) -> subprocess.Popen[str]:
        """Start ``module`` on the bus; returns once its bus is open (its ready file)."""
        ready = self.tmp / f"{label}.ready"
        argv = [sys.executable, "-m", module, *self.common, *extra, "--ready-file", str(ready)]
        proc = self.stack.enter_context(running(argv, env=self.env))
        self.procs.append((label, proc))
        # the observer reads on meanwhile: the records keep the bus's order and times
        self.watch.until(lambda: ready.exists() or proc.poll() is not None, 60, f"{label} to start")
        assert proc.poll() is None, f"{label} exited with {proc.returncode}"
        return proc

    def plant(self, label: str, *extra: str) -> subprocess.Popen[str]:
        return self.start(label, "loaderbus.plant_cli", *extra)

    def operator(self, label: str, *extra: str) -> subprocess.Popen[str]:
        return self.start(label, "loaderbus.operator_cli", *extra)

    @staticmethod
    def kill(proc: subprocess.Popen[str]) -> None:
        """SIGKILL: no chance to say goodbye on the bus."""
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)

    def logs(self) -> str:
        out = []
        for label, proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            try:
                _, err = proc.communicate(timeout=10)
            except (subprocess.TimeoutExpired, ValueError, OSError) as exc:
                err = f"(no log: {exc})"
            out.append(f"--- {label} (exit {proc.returncode}) stderr:\n{(err or '')[-3000:]}")
        return "\n".join(out)

    def __enter__(self) -> Ecus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stack.close()


@contextlib.contextmanager
def session(tmp: Path, schedule: str) -> Iterator[tuple[Watch, Ecus]]:
    """A broker, an observer on it and a place for ECU processes; on a failure the ECUs'
    logs are added to it."""
    (tmp / "bus").mkdir(mode=0o700)
    sock = tmp / "bus" / "s.sock"
    with BrokerProcess(sock):
        watch = Watch(sock)
        try:
            with Ecus(sock, tmp, schedule, watch) as ecus:
                try:
                    yield watch, ecus
                except AssertionError as exc:
                    exc.add_note(ecus.logs())
                    raise
        finally:
            watch.close()


def has(dtc: Dtc) -> Callable[[Rec], bool]:
    return lambda r: int(dtc) in r.dtcs


def lacks(dtc: Dtc) -> Callable[[Rec], bool]:
    return lambda r: int(dtc) not in r.dtcs


def held(r: Rec) -> bool:
    """MACHINE_CONTROLS of the restart hold: neutral, no throttle, full brake."""
    v = r.v
    return v["Direction"] == NEUTRAL and v["ThrottleRequest"] == 0.0 and v["ServiceBrake"] > 99.9


def hold_window(watch: Watch, start: int) -> tuple[int, int]:
    """Where MACHINE_RESTARTED is reported after ``start``: the index of the first
    DM1_OPERATOR with it and of the first one after without it."""
    on = watch.first("DM1_OPERATOR", start, has(Dtc.MACHINE_RESTARTED))
    assert on is not None, "MACHINE_RESTARTED never reported in DM1_OPERATOR"
    off = watch.first("DM1_OPERATOR", on, lacks(Dtc.MACHINE_RESTARTED))
    assert off is not None, "MACHINE_RESTARTED never cleared"
    return on, off


def check_restart(watch: Watch, start: int) -> tuple[int, int]:
    """A machine restart after ``start``, handled: reported once, held, then a cycle begun
    again from P0/P1 and carried past filling. Returns the hold window."""
    on, off = hold_window(watch, start)
    assert watch.recs[on].dtcs[int(Dtc.MACHINE_RESTARTED)] == 1, "one restart, counted once"
    # while it is reported the operator holds (the last controls before the clearing DM1
    # are of the tick that ended the hold: that DM1 follows them in the same tick)
    during = [r for _, r in watch.of("MACHINE_CONTROLS", on, off)][:-1]
    assert len(during) >= 10, f"only {len(during)} MACHINE_CONTROLS during the hold"
    assert all(held(r) for r in during), [r.v for r in during if not held(r)][:3]
    held_s = watch.sim_time(off) - watch.sim_time(on)  # in the plant's time: lock-step too
    assert held_s >= 0.8 * SUPERVISION.restart_hold, f"held for {held_s:.2f} s"
    # then the cycle begins again: initialisation and filling before anything later
    phases = [r.v["Phase"] for _, r in watch.of("OPERATOR_STATUS", on)]
    later = next((k for k, p in enumerate(phases) if p not in CYCLE_START), len(phases))
    assert PHASE["P1_BUCKET_FILLING"] in phases[:later], sorted(set(phases[:later]))
    assert later < len(phases) and working(phases[later]), (
        f"after the restart the phases went {sorted(set(phases))}"
    )
    return on, off


def check_site(watch: Watch, start: int) -> None:
    """No runaway after ``start``: the machine on the site, no contact, no give-up, never
    standing at full throttle in gear with the brake released for long."""
    poses = [r.v for _, r in watch.of("VEHICLE_POSE", start)]
    assert poses
    far = max(max(abs(p["PositionX"]), abs(p["PositionZ"])) for p in poses)
    assert far < SITE_M, f"the machine left the site: {far:.1f} m from the origin"
    for name, bad in (("DM1_OPERATOR", GAVE_UP), ("DM1_VEHICLE", CONTACTS)):
        seen = {spn for _, r in watch.of(name, start) for spn in r.dtcs}
        assert not seen & {int(d) for d in bad}, f"{name} reported {sorted(seen)}"
    # standing against the pile at full throttle: timed in the plant's simulated time
    sim_t = pushing_since = None
    longest = 0.0
    controls: dict[str, float] | None = None
    for r in watch.recs[start:]:
        if r.name == contract.SIM_TICK:
            if sim_t is not None and r.v["SimTime"] < sim_t:
                pushing_since = None  # a new plant's clock
            sim_t = r.v["SimTime"]
        elif r.name == "MACHINE_CONTROLS":
            controls = r.v
        elif r.name == "VEHICLE_MOTION" and controls is not None and sim_t is not None:
            pushing = (
                controls["ThrottleRequest"] >= 100 * SUPERVISION.push_throttle
                and controls["ServiceBrake"] < 1.0
                and controls["Direction"] != NEUTRAL
                and abs(r.v["Speed"]) < 0.05
            )
            if not pushing:
                pushing_since = None
            elif pushing_since is None:
                pushing_since = sim_t
            else:
                longest = max(longest, sim_t - pushing_since)
    assert longest < 2 * SUPERVISION.push_time, f"full throttle at standstill for {longest} s"


def moved_from(watch: Watch, start: int, metres: float) -> bool:
    """The machine's pose moved more than ``metres`` since its first after ``start``."""
    poses = watch.of("VEHICLE_POSE", start)
    if not poses:
        return False
    x0, z0 = poses[0][1].v["PositionX"], poses[0][1].v["PositionZ"]
    last = poses[-1][1].v
    return math.hypot(last["PositionX"] - x0, last["PositionZ"] - z0) > metres


def on_site(watch: Watch) -> None:
    """Fail at once when the machine's last pose is off the site (a runaway)."""
    pose = watch.last("VEHICLE_POSE")
    if pose is not None:
        x, z = pose.v["PositionX"], pose.v["PositionZ"]
        assert max(abs(x), abs(z)) < SITE_M, f"runaway: the machine at x={x:.1f}, z={z:.1f} m"


def phase_now(watch: Watch) -> float | None:
    r = watch.last("OPERATOR_STATUS")
    return None if r is None else r.v["Phase"]


# --------------------------------------------------------------------------- real time


def test_a_real_time_plant_killed_and_restarted_is_not_run_away(tmp_path: Path) -> None:
    with session(tmp_path, "realtime") as (watch, ecus):
        ecus.operator("operator")  # first: it sees the machine's nodes claim at power-up
        plant = ecus.plant("plant")
        begun = watch.mark
        watch.until(
            lambda: working(phase_now(watch) or 0) and moved_from(watch, begun, 2.0),
            60,
            "the machine working away from the bank",
        )
        ecus.kill(plant)
        killed = watch.mark
        ecus.plant("plant-again")
        t_clear: list[float] = []

        def cycle_again() -> bool:
            on_site(watch)
            on = watch.first("DM1_OPERATOR", killed, has(Dtc.MACHINE_RESTARTED))
            if on is None:
                return False
            off = watch.first("DM1_OPERATOR", on, lacks(Dtc.MACHINE_RESTARTED))
            if off is None:
                return False
            t_clear[:] = [watch.recs[off].t]
            past_p1 = watch.first("OPERATOR_STATUS", off, lambda r: working(r.v["Phase"]))
            # and at least 10 s of it watched after the hold
            return past_p1 is not None and watch.recs[-1].t - t_clear[0] >= 10.0

        watch.until(cycle_again, 90, "the restart handled and the cycle past filling again")
        # while the plant was away the operator reported the state lost and waited
        on, _ = check_restart(watch, killed)
        lost = watch.first("DM1_OPERATOR", killed, has(Dtc.MACHINE_STATE_LOST))
        assert lost is not None and lost < on
        check_site(watch, killed)


def test_a_real_time_operator_killed_and_restarted_stops_the_machine_then_drives(
    tmp_path: Path,
) -> None:
    with session(tmp_path, "realtime") as (watch, ecus):
        ecus.plant("plant")  # first: it sees the operator's node claim at power-up
        operator = ecus.operator("operator")

        def moving_away() -> bool:
            motion = watch.last("VEHICLE_MOTION")
            return (
                working(phase_now(watch) or 0)
                and motion is not None
                and abs(motion.v["Speed"]) > 1.5
            )

        watch.until(moving_away, 60, "the machine moving at speed mid-cycle")
        sim_at_kill = watch.last(contract.SIM_TICK)
        assert sim_at_kill is not None
        ecus.kill(operator)
        killed = watch.mark
        stopped: list[int] = []

        def safe_and_standing() -> bool:
            lost = watch.first("DM1_VEHICLE", killed, has(Dtc.CONTROLS_LOST))
            stand = watch.first("VEHICLE_MOTION", killed, lambda r: abs(r.v["Speed"]) < 0.05)
            stopped[:] = [stand] if stand is not None else []
            return lost is not None and stand is not None

        watch.until(safe_and_standing, 30, "CONTROLS_LOST and the machine standing")
        # it stopped within a few simulated seconds of the kill
        braking = watch.sim_time(stopped[0]) - sim_at_kill.v["SimTime"]
        assert braking < 5.0, f"the machine stopped {braking:.2f} s after the kill"
        again = watch.mark  # what comes from here on may be the new operator's
        operator = ecus.operator("operator-again")

        def driving_again() -> bool:
            restarted = watch.first("DM1_VEHICLE", again, has(Dtc.OPERATOR_RESTARTED))
            drive = watch.first(
                "MACHINE_CONTROLS",
                again,
                lambda r: (
                    r.v["ThrottleRequest"] > 0
                    and r.v["ServiceBrake"] < 1.0
                    and r.v["Direction"] != NEUTRAL
                ),
            )
            if restarted is None or drive is None:
                return False
            obeyed = watch.first("DM1_VEHICLE", restarted, lacks(Dtc.CONTROLS_LOST))
            moves = watch.first("VEHICLE_MOTION", drive, lambda r: abs(r.v["Speed"]) > 0.3)
            return obeyed is not None and moves is not None and moved_from(watch, again, 0.5)

        watch.until(driving_again, 60, "OPERATOR_RESTARTED, then the new operator driving")
        assert operator.poll() is None
        # until the new operator's first controls the machine stood in its safe state
        controls = watch.first("MACHINE_CONTROLS", stopped[0])
        assert controls is not None and controls >= again
        standing = watch.of("VEHICLE_MOTION", stopped[0], controls)
        assert standing and all(abs(r.v["Speed"]) < 0.05 for _, r in standing)
        gap = watch.of("DM1_VEHICLE", stopped[0], controls)
        assert all(has(Dtc.CONTROLS_LOST)(r) for _, r in gap), [r.dtcs for _, r in gap]
        check_site(watch, again)


# --------------------------------------------------------------------------- lock-step


def test_a_lockstep_plant_killed_and_restarted_restarts_the_cycle(tmp_path: Path) -> None:
    after = 2000  # ticks of the new plant to watch: 40 simulated seconds
    with session(tmp_path, "lockstep") as (watch, ecus):
        ecus.operator("operator")
        timeout = ("--lockstep-timeout", "30")  # busy cores: no ticking without the ACK
        plant = ecus.plant("plant", *timeout)
        begun = watch.mark
        watch.until(
            lambda: working(phase_now(watch) or 0) and moved_from(watch, begun, 2.0),
            60,
            "the machine working away from the bank",
        )
        ecus.kill(plant)
        killed = watch.mark
        ecus.plant("plant-again", *timeout)

        def new_ticks() -> tuple[int, list[float]] | None:
            """Where the new plant's ticks begin (its first one below the last before),
            and their numbers."""
            recs = watch.of(contract.SIM_TICK, begun)
            back = next(
                (k for k in range(1, len(recs)) if recs[k][0] >= killed
                 and recs[k][1].v["TickNumber"] < recs[k - 1][1].v["TickNumber"]),
                None,
            )  # fmt: skip
            if back is None:
                return None
            return recs[back][0], [r.v["TickNumber"] for _, r in recs[back:]]

        def acked(n: int) -> bool:
            """The operator acknowledged tick ``n`` of the new plant."""
            on_site(watch)
            new = new_ticks()
            ack = watch.last("SIM_TICK_ACK")
            # an ACK after the new plant's first tick: not the old plant's
            return (
                new is not None
                and ack is not None
                and ack.v["TickNumber"] >= n
                and (watch.first("SIM_TICK_ACK", new[0]) is not None)
            )

        watch.until(lambda: acked(after), 120, f"{after} ticks of the new plant, acknowledged")
        new = new_ticks()
        assert new is not None
        _, ticks = new
        assert ticks[0] == 0, f"the new plant's ticks began at {ticks[0]}"
        # lock-step goes on: ticks by one (a tick repeated while waiting for its ACK)
        steps = {b - a for a, b in itertools.pairwise(ticks)}
        assert steps <= {0.0, 1.0}, sorted(steps)
        check_restart(watch, killed)
        check_site(watch, killed)
