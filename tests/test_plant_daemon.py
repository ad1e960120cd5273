"""The plant ECU: the controls watchdog and its safe state, and the daemon process."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from bus import j1939, transports
from bus.codec import Packer, Parser
from bus.ecu import TickInput
from dbc import contract
from dbc.diagnostics import Dtc, dm1_faults
from dbc.signals import controls_to_messages
from dbc.vectors import Controls, MachineState
from plant_ecu.ecu import ControlsWatchdog, PlantApplication, WatchdogState, safe_controls
from plant_ecu.params import load_machine

T_NS = round(contract.tick_period_s() * 1e9)
T_S = contract.tick_period_s()
MACHINE = load_machine()
TIMEOUT_NS = round(MACHINE["ecu"]["watchdog_timeout"] * 1e9)
FRESH = int(MACHINE["ecu"]["fresh_frames"])


# ------------------------------------------------------------------ watchdog alone
def test_watchdog_parameters_are_documented_in_machine_file() -> None:
    from plant_ecu.params import machine_meta

    meta = machine_meta()
    for key in ("watchdog_timeout", "fresh_frames", "safe_brake"):
        unit, source = meta[f"ecu.{key}"]
        assert unit and source


def test_watchdog_trips_only_after_the_timeout() -> None:
    wd = ControlsWatchdog(TIMEOUT_NS, FRESH)
    for k in range(10):
        assert wd.update(k * T_NS, valid=True, new_frames=1)
    last_good = 9 * T_NS
    k = 10
    while (k * T_NS - last_good) <= TIMEOUT_NS:
        assert wd.update(k * T_NS, valid=True, new_frames=0), f"tripped early at tick {k}"
        k += 1
    assert not wd.update(k * T_NS, valid=False, new_frames=0)
    assert wd.state is WatchdogState.SAFE and wd.fault_active and wd.occurrences == 1


def test_watchdog_leaves_safe_state_only_on_fresh_clean_frames() -> None:
    wd = ControlsWatchdog(TIMEOUT_NS, FRESH)
    wd.update(0, True, 1)
    t = TIMEOUT_NS + T_NS
    assert not wd.update(t, False, 0)
    # frames return, but one with a counter fault restarts the count
    results = []
    for i in range(FRESH + 3):
        t += T_NS
        results.append(wd.update(t, valid=True, new_frames=1, clean=(i != 1)))
    first_ok = results.index(True)
    assert first_ok == 1 + FRESH  # counting restarted after the unclean frame at i = 1
    assert all(results[first_ok:]) and not wd.fault_active
    # a second loss counts a second occurrence
    assert not wd.update(t + TIMEOUT_NS + T_NS, False, 0)
    assert wd.occurrences == 2


def test_watchdog_without_any_controls_from_the_start() -> None:
    wd = ControlsWatchdog(TIMEOUT_NS, FRESH)
    assert not wd.update(0, False, 0)
    assert wd.state is WatchdogState.WAITING and not wd.fault_active
    assert not wd.update(TIMEOUT_NS, False, 0)
    assert not wd.fault_active
    assert not wd.update(TIMEOUT_NS + T_NS, False, 0)
    assert wd.fault_active


def test_first_controls_are_taken_at_once() -> None:
    wd = ControlsWatchdog(TIMEOUT_NS, FRESH)
    assert not wd.update(0, False, 0)
    assert wd.update(T_NS, True, 1)


def test_safe_controls_hold_everything() -> None:
    c = safe_controls(1.0)
    assert (c.throttle, c.direction, c.lift, c.tilt, c.steering, c.kickdown) == (
        0.0,
        0,
        0.0,
        0.0,
        0.0,
        False,
    )
    assert c.brake == 1.0


# ------------------------------------------------- plant application, fake machine
@dataclass
class RecordingLoader:
    """Stands in for the wheel loader: records the controls it is stepped with."""

    steps: list[tuple[Controls, float]] = field(default_factory=list)
    dt: float = 0.001
    time_s: float = 0.0

    def step(self, controls: Controls, duration: float) -> None:
        self.steps.append((controls, duration))
        self.time_s += duration

    def state(self) -> MachineState:
        return MachineState()


class ControlsFeed:
    """Frames from an operator side into the plant's parser, tick by tick."""

    def __init__(self) -> None:
        self.packer = Packer()
        self.parser = Parser(messages=["MACHINE_CONTROLS", "BJM1", contract.SIM_TICK_ACK])

    def send(self, t_ns: int, c: Controls, corrupt: bool = False) -> dict[str, int]:
        got: dict[str, int] = {}
        for name, values in controls_to_messages(c).items():
            msg = self.packer.pack(name, values)
            if corrupt and name == "MACHINE_CONTROLS":
                msg.data[0] ^= 0xFF  # CRC broken
            if self.parser.update(t_ns, msg) is not None:
                got[name] = got.get(name, 0) + 1
        return got


DRIVE = Controls(throttle=0.8, direction=1, lift=0.5, steering=0.2)


def run_plant(
    ticks: int, sending: Any, corrupt: Any = lambda k: False
) -> tuple[PlantApplication, RecordingLoader, list[dict[str, Any]]]:
    loader = RecordingLoader()
    app = PlantApplication(MACHINE, _workplace(), tick_period_s=T_S, loader=loader)  # type: ignore[arg-type]
    feed = ControlsFeed()
    received: dict[str, int] = {}
    outputs = []
    for k in range(ticks):
        out = app.tick(TickInput(k, k * T_S, k * T_NS, feed.parser, received))
        outputs.append(out)
        # the operator answers tick k; the plant sees it at tick k + 1
        received = feed.send(k * T_NS, DRIVE, corrupt(k)) if sending(k) else {}
    return app, loader, outputs


def _workplace() -> Any:
    from dbc.workplace import load_workplace

    return load_workplace()


def _dtc(out: dict[str, Any]) -> list[int]:
    return [f.spn for f in dm1_faults(out["DM1_VEHICLE"])]


def test_controls_stop_safe_state_and_dm1_after_the_timeout_only() -> None:
    stop_after = 40  # the operator's last frames belong to tick 39
    _app, loader, outputs = run_plant(120, sending=lambda k: k < stop_after)
    applied = [c for c, _ in loader.steps]  # applied[i]: step from tick i to i + 1
    assert all(d == pytest.approx(T_S) for _, d in loader.steps)
    assert applied[0] == DRIVE  # first controls taken at once
    last_good_tick = stop_after  # frames of tick 39 seen at tick 40
    trip = next(i for i, c in enumerate(applied, start=1) if i > 1 and c != DRIVE)
    assert (trip - last_good_tick) * T_NS > TIMEOUT_NS
    assert (trip - 1 - last_good_tick) * T_NS <= TIMEOUT_NS
    assert all(c == safe_controls(MACHINE["ecu"]["safe_brake"]) for c in applied[trip - 1 :])
    # DM1_VEHICLE: CONTROLS_LOST from the trip on, not before (sent at DM1's cycle)
    for k, out in enumerate(outputs):
        assert _dtc(out) == ([int(Dtc.CONTROLS_LOST)] if k >= trip else []), k


def test_corrupted_controls_count_as_missing() -> None:
    app, loader, _ = run_plant(80, sending=lambda k: True, corrupt=lambda k: k >= 20)
    assert app.watchdog.fault_active
    assert loader.steps[-1][0] == safe_controls(MACHINE["ecu"]["safe_brake"])


def test_fresh_controls_leave_the_safe_state() -> None:
    gap = range(30, 60)
    app, loader, outputs = run_plant(120, sending=lambda k: k not in gap)
    applied = [c for c, _ in loader.steps]
    safe = safe_controls(MACHINE["ecu"]["safe_brake"])
    assert safe in applied
    back = max(i for i, c in enumerate(applied) if c == safe) + 1  # applied[i] at tick i + 1
    # frames resume for tick 60 and are seen from tick 61 on; the FRESH-th at 61 + FRESH - 1
    assert back + 1 == 61 + FRESH - 1
    assert all(c == DRIVE for c in applied[back:])
    assert not app.watchdog.fault_active
    assert _dtc(outputs[-1]) == []
    assert app.watchdog.occurrences == 1


# ------------------------------------------------------------ daemons as processes
def _start(args: list[str], log_path: Any) -> Any:
    import subprocess
    import sys

    from helpers.processes import python_env

    out = open(log_path, "w")  # noqa: SIM115 - closed by the caller
    proc = subprocess.Popen(
        [sys.executable, "-m", *args],
        stdin=subprocess.DEVNULL,
        stdout=out,
        stderr=subprocess.STDOUT,
        text=True,
        env=python_env(),
        start_new_session=True,
    )
    return proc, out


def _wait_file(path: Any, proc: Any, timeout: float = 60.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"exited with {proc.returncode} before it was ready"
        assert time.monotonic() < deadline, "not ready in time"
        time.sleep(0.02)


class _Recorder(can.Listener):
    """Keeps (name, tick number or None) of every frame, from a notifier thread."""

    def __init__(self) -> None:
        self.errors: list[Exception] = []
        self.db = contract.load_database()
        self.frames: list[tuple[str, int | None]] = []

    def on_message_received(self, msg: Any) -> None:
        m = contract.message_of_frame(self.db, msg.arbitration_id, msg.is_extended_id)
        if m is None:  # J1939 network management (address claims)
            self.frames.append((f"PGN {j1939.pgn_of(msg.arbitration_id)}", None))
            return
        tick = m.decode(msg.data)["TickNumber"] if "TICK" in m.name else None
        self.frames.append((m.name, tick))

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


def test_both_daemons_in_lockstep_over_a_hub(hub: Any, tmp_path: Any) -> None:
    import signal

    import can
    from helpers.processes import stop_process

    ticks = 300
    bus_args = ["-i", "remote", "-c", hub.channel, "--schedule", "lockstep", "--log-level", "INFO"]
    recorder = _Recorder()
    watch = transports.open_bus(hub.spec)
    notifier = can.Notifier(watch, [recorder], timeout=0.05)
    procs = []
    try:
        op, op_log = _start(
            ["loaderbus.operator_cli", *bus_args, "--ready-file", str(tmp_path / "op.ready")],
            tmp_path / "operator.log",
        )
        procs.append((op, op_log))
        _wait_file(tmp_path / "op.ready", op)
        plant, plant_log = _start(
            ["loaderbus.plant_cli", *bus_args, "--duration", str(ticks * T_S)],
            tmp_path / "plant.log",
        )
        procs.append((plant, plant_log))
        assert plant.wait(timeout=120) == 0, (tmp_path / "plant.log").read_text()
        op.send_signal(signal.SIGTERM)
        assert op.wait(timeout=30) == 0, (tmp_path / "operator.log").read_text()
    finally:
        for p, f in procs:
            stop_process(p)
            f.close()
        notifier.stop()
        transports.close_bus(watch)
    assert recorder.errors == []
    plant_text = (tmp_path / "plant.log").read_text()
    assert f"stopped after {ticks} ticks" in plant_text and " 0 ACK timeouts" in plant_text
    # every SIM_TICK(k) acknowledged, before SIM_TICK(k + 1), in tick order
    lock = [(n, k) for n, k in recorder.frames if k is not None]
    expected = []
    for k in range(ticks):
        expected += [(contract.SIM_TICK, k), (contract.SIM_TICK_ACK, k)]
    assert lock == expected
    # state frames precede their SIM_TICK; controls follow it
    first_tick = recorder.frames.index((contract.SIM_TICK, 0))
    assert {n for n, _ in recorder.frames[:first_tick]} >= {"EEC1", "VEHICLE_POSE", "DM1_VEHICLE"}
    assert "MACHINE_CONTROLS" in {n for n, _ in recorder.frames[first_tick : first_tick + 6]}
    assert "WARNING" not in plant_text.replace("WARNING bus.codec", ""), plant_text


def test_sigterm_stops_a_realtime_plant_with_exit_0(hub: Any, tmp_path: Any) -> None:
    import signal

    from helpers.processes import stop_process

    ready = tmp_path / "plant.ready"
    plant, log = _start(
        ["loaderbus.plant_cli", "-i", "remote", "-c", hub.channel, "--ready-file", str(ready)],
        tmp_path / "plant.log",
    )
    try:
        _wait_file(ready, plant)
        plant.send_signal(signal.SIGTERM)
        assert plant.wait(timeout=30) == 0, (tmp_path / "plant.log").read_text()
    finally:
        stop_process(plant)
        log.close()


def test_bad_configuration_is_one_error_line_and_exit_2() -> None:
    import contextlib
    import io

    from loaderbus.plant_cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["--set", "no_such_section.key=1"]) == 2
    lines = err.getvalue().strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("plant-ecu: error:")
        and "no_such_section" in lines[0]
    )
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["--set", "workplace.layout.nope=1"]) == 2
    assert "layout.nope" in err.getvalue()


def test_bench_subcommand_prints_json_without_a_bus(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from loaderbus.plant_cli import main

    assert main(["bench", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows and {"name", "simulated", "spec", "ok"} <= set(rows[0])
