"""The main job: a loading session as separate processes over the bus, logged to MCAP.

``loaderbus run`` starts, as separate processes, the hub (when the transport needs one),
the MCAP logger, ``operator-ecu`` and ``plant-ecu``; it watches the bus for progress,
stops everything when the operator has completed its cycles, and writes the run folder::

    runs/<timestamp>/
        bus.mcap        every frame, raw and decoded, with the DBC and the configuration
        config.toml     the effective configuration (plant, operator, workplace)
        plant.toml operator.toml workplace.toml   what each process was started with
        summary.json    per-cycle and total figures (loaderbus.summary)
        *.log           each process's stderr

Start order matters in lock-step: the logger and the operator must be listening before
the plant sends its first tick, so each child signals readiness by creating the file
given with ``--ready-file`` once its bus is open.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.metadata
import json
import logging
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

from bus import transports
from bus.codec import Parser
from bus.j1939 import is_network_frame
from bus.lifecycle import child_env
from bus.mcaplog.reader import DecodedLog, load_log
from bus.secoc import load_key
from bus.ticks import unanswered_ticks
from bus.transports import Server, start_server
from dbc import contract, files
from dbc.errors import BadInput, LinkError
from dbc.workplace import Workplace
from loaderbus import scenario
from loaderbus.command import stop_on_signals
from loaderbus.summary import SessionSummary, format_summary, summarize
from loaderbus.viz.figures import report_paths, steady_cycle, write_report
from loaderbus.viz.live import RerunLiveListener
from plant_ecu.loader import check_site
from plant_ecu.params import machine_params

log = logging.getLogger(__name__)

#: Wall-clock seconds a child may take to open its bus and say it is ready.
READY_TIMEOUT_S = 60.0
#: Wall-clock seconds a child may take to stop after SIGTERM before it is killed.
STOP_TIMEOUT_S = 10.0
#: Lock-step plant: wall-clock seconds to wait for an ACK before ticking without the
#: operator. The launcher watches the operator process itself, so waiting long is safe,
#: and a busy machine must never turn a lock-step run into a free-running one.
LOCKSTEP_TIMEOUT_S = 600.0
#: The default time limit of a session: this much simulated time, plus per cycle (a steady
#: short loading cycle takes 25-40 s; three times that is no longer making progress).
TIME_LIMIT_BASE_S = 60.0
TIME_LIMIT_PER_CYCLE_S = 120.0
#: Interfaces that connect only buses inside one process.
IN_PROCESS_INTERFACES = ("virtual",)


class LaunchError(BadInput):
    """The session cannot be started as asked (e.g. an in-process-only interface)."""


@dataclass
class Progress:
    cycles_done: int
    cycles_target: int
    sim_time_s: float
    wall_time_s: float
    phase: str
    final: bool = False  # the last report of the run

    @property
    def speed_up(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0


@dataclass
class RunOptions:
    out_dir: Path | None = None
    cycles: int | None = None  # None: the workplace's passes per receiver
    realtime: bool = False
    scenario_file: Path | None = None
    sets: Sequence[str] = ()
    bus: transports.BusSpec | None = None  # None: a private hub on a free loopback port
    max_sim_time_s: float | None = None  # None: time_limit(cycles)
    rerun: bool = False
    report: bool = True
    on_progress: Callable[[Progress], None] | None = None
    force: bool = False  # replace the outputs of a previous run in out_dir
    secoc_key: Path | None = None  # both ECUs in the authenticated mode (bus.secoc)


@dataclass
class ChildResult:
    name: str
    returncode: int | None
    log_path: Path


@dataclass
class RunResult:
    out_dir: Path
    children: list[ChildResult]
    summary: SessionSummary | None
    interrupted: bool = False
    signum: int | None = None  # the signal that stopped the session, if any
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (
            not self.interrupted
            and not self.errors
            and all(c.returncode == 0 for c in self.children)
        )


class _Child:
    def __init__(self, name: str, argv: list[str], out_dir: Path) -> None:
        self.name = name
        self.log_path = out_dir / f"{name}.log"
        self.ready_file = out_dir / f".{name}.ready"
        self.ready_file.unlink(missing_ok=True)
        self._log: IO[bytes] = open(self.log_path, "wb")  # noqa: SIM115 - closed in wait()
        log.info("starting %s: %s", name, " ".join(argv))
        self.proc = subprocess.Popen(
            [*argv, "--ready-file", str(self.ready_file)],
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=child_env(),  # it dies with us, however we die (bus.lifecycle)
            start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
        )

    def wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not self.ready_file.exists():
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"{self.name} exited with {self.proc.returncode} before it was ready; "
                    f"see {self.log_path}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"{self.name} not ready after {timeout:.0f} s; see {self.log_path}"
                )
            time.sleep(0.02)

    def last_line(self) -> str:
        """The last line the child wrote to its log."""
        try:
            self._log.flush()
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except (OSError, ValueError):
            return ""
        return lines[-1].strip() if lines else ""

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s; killing it", self.name, timeout)
                self.proc.kill()
                self.proc.wait()
        return self.wait()

    def wait(self, timeout: float | None = None) -> int | None:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._log.close()
        self.ready_file.unlink(missing_ok=True)
        return rc

    def result(self) -> ChildResult:
        return ChildResult(self.name, self.proc.returncode, self.log_path)


def default_out_dir(root: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = root / stamp
    n = 1
    while out.exists():
        n += 1
        out = root / f"{stamp}-{n}"
    return out


def _bus_argv(spec: transports.BusSpec) -> list[str]:
    argv = ["-i", spec.interface]
    if spec.channel is not None:
        argv += ["-c", str(spec.channel)]
    if spec.bitrate is not None:
        argv += ["-b", str(spec.bitrate)]
    return argv


class _Monitor(can.Listener):
    """Follows the operator's cycle count and the simulated time, for progress and stop."""

    def __init__(self) -> None:
        self.parser = Parser(messages=["OPERATOR_STATUS", contract.SIM_TICK])
        self.cycles = 0
        self.sim_time_s = 0.0
        self.phase = "-"

    def on_message_received(self, msg: can.Message) -> None:
        if is_network_frame(msg):  # claims, requests, TP: not the cycle's progress
            return
        name = self.parser.update(time.monotonic_ns(), msg)
        if name == "OPERATOR_STATUS":
            v = self.parser.values(name)
            self.cycles = int(v["CycleCount"])
            self.phase = str(v["Phase"])
        elif name == contract.SIM_TICK:
            self.sim_time_s = float(self.parser.values(name)["SimTime"])


def time_limit(cycles: int) -> float:
    """The default simulated-time limit of a session of ``cycles`` cycles, s."""
    return TIME_LIMIT_BASE_S + TIME_LIMIT_PER_CYCLE_S * max(cycles, 1)


def run(options: RunOptions) -> RunResult:
    """Run one loading session as separate processes and summarise its log."""
    _check(options)
    if options.secoc_key is not None:  # a bad key file is one line before anything starts
        load_key(options.secoc_key)
    cfg = scenario.build(options.scenario_file, options.sets)
    check_site(machine_params(cfg.plant), Workplace.from_values(cfg.workplace))
    cycles = (
        options.cycles if options.cycles is not None else int(cfg.workplace["receiver"]["passes"])
    )
    if options.max_sim_time_s is None:
        options = dataclasses.replace(options, max_sim_time_s=time_limit(cycles))
    out_dir = options.out_dir or default_out_dir()
    _prepare_out_dir(out_dir, options.force)
    run_info = {
        "schedule": "realtime" if options.realtime else "lockstep",
        "cycles": cycles,
        "max_sim_time_s": options.max_sim_time_s,
        "loaderbus_version": _version(),
    }
    paths = scenario.write(cfg, out_dir, run=run_info)
    config_json = out_dir / ".config.json"
    files.write_text(config_json, json.dumps({**cfg.to_dict(), "run": run_info}))
    session = _Processes(options, cfg, cycles, out_dir, paths, config_json)
    with stop_on_signals() as stop:
        session.run(stop)
    config_json.unlink(missing_ok=True)
    summary = _summarise(options, out_dir, session.errors)
    if summary is not None and not stop.is_set():
        end = summary.end
        if end.reason == "no progress":
            session.errors.append(f"no progress: {end.detail}")
        elif end.reason != "finished":
            session.errors.append(
                f"only {summary.totals.cycles_completed} of {cycles} cycles completed "
                f"within {options.max_sim_time_s:g} s of simulated time"
            )
    children = [c.result() for c in session.children]
    return RunResult(out_dir, children, summary, stop.is_set(), stop.signum, session.errors)


#: The children, in start order (each writes NAME.log into the run folder).
CHILDREN = ("logger", "operator-ecu", "plant-ecu")
#: What a run writes into its folder (with the figures and the children's logs).
RUN_OUTPUTS = (
    "bus.mcap",
    "summary.json",
    "config.toml",
    *(f"{side}.toml" for side in scenario.SIDES),
    ".config.json",
)


def run_outputs(out_dir: Path) -> list[Path]:
    """Every file a run writes into ``out_dir``."""
    names = [*RUN_OUTPUTS, *(f"{c}.log" for c in CHILDREN)]
    return [out_dir / n for n in names] + report_paths(1, out_dir)


def _prepare_out_dir(out_dir: Path, force: bool) -> None:
    """Refuse a run folder that holds a previous run's outputs unless ``force``; with
    ``force`` remove them (so that no stale figure or summary stays beside the new log)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise LaunchError(f"--out {out_dir}: a file, not a folder")
    previous = [p for p in run_outputs(out_dir) if p.exists()]
    if previous and not force:
        raise LaunchError(
            f"--out {out_dir} holds a previous run ({previous[0].name}): kept; choose "
            "another folder or pass --force to replace it"
        )
    for path in previous:
        path.unlink()


def _check(options: RunOptions) -> None:
    if options.bus is not None and options.bus.interface in IN_PROCESS_INTERFACES:
        raise LaunchError(
            f"interface {options.bus.interface!r} connects buses inside one process only; "
            "separate processes need 'remote' (the default hub) or a real bus such as "
            "socketcan; for one process use loaderbus.session.run_session"
        )
    if options.cycles is not None and options.cycles < 1:
        raise LaunchError(f"--cycles must be at least 1, got {options.cycles}")
    limit = options.max_sim_time_s
    if limit is not None and not (math.isfinite(limit) and limit > 0):
        raise LaunchError(f"--max-time must be positive and finite, got {limit}")


class _Processes:
    """The hub (if needed), the logger, the operator and the plant as child processes:
    started in that order, each waited for until ready, stopped in reverse."""

    def __init__(
        self,
        options: RunOptions,
        cfg: scenario.EffectiveConfig,
        cycles: int,
        out_dir: Path,
        paths: dict[str, Path],
        config_json: Path,
    ) -> None:
        self.options, self.cfg, self.cycles = options, cfg, cycles
        self.out_dir, self.paths, self.config_json = out_dir, paths, config_json
        self.children: list[_Child] = []
        self.errors: list[str] = []
        self.monitor = _Monitor()
        self.hub: Server | None = None
        self.watch_bus: can.BusABC | None = None
        self.notifier: can.Notifier | None = None

    def run(self, stop: threading.Event) -> None:
        t_wall0 = time.monotonic()
        try:
            spec = self._bus()
            self._start(spec)
            while not stop.is_set() and self._supervise():
                _report(self.options, self.monitor, self.cycles, t_wall0)
                stop.wait(0.25)
            _report(self.options, self.monitor, self.cycles, t_wall0, final=True)
        except (RuntimeError, LinkError) as e:
            self.errors.append(str(e))
        finally:
            self._stop()

    def _supervise(self) -> bool:
        """True while the session runs. An ECU that exits 0 ends it (the operator's cycles
        are done, the plant's time is up); any other exit, the logger's or the bus's,
        ends it with an error naming the child and its last words."""
        for child in self.children:
            code = child.proc.poll()
            if code is None:
                continue
            if code == 0 and child.name in ("operator-ecu", "plant-ecu"):
                return False
            self.errors.append(
                f"{child.name} exited with code {code} during the session: "
                f"{child.last_line() or 'no output'} (see {child.log_path})"
            )
            return False
        if self.hub is not None and not self.hub.running():
            # its exit code and last words say why (a busy machine, a signal, a crash)
            process = getattr(self.hub, "process", None)
            code = getattr(process, "returncode", None)
            tail = getattr(self.hub, "output_tail", lambda lines: "")(3)
            why = f" with code {code}" if code is not None else ""
            last = f": {' | '.join(tail.splitlines())}" if tail else ""
            self.errors.append(
                f"the bus ({self.hub.describe()}) stopped during the session{why}{last}"
            )
            return False
        return True

    def _bus(self) -> transports.BusSpec:
        spec = self.options.bus
        if spec is None:
            private = transports.private_server()
            if private is not None:
                self.hub, spec = private
                return spec
            return transports.resolve_bus_spec()
        self.hub = start_server(spec)
        return spec

    def _start(self, spec: transports.BusSpec) -> tuple[_Child, _Child]:
        py, out_dir, paths = sys.executable, self.out_dir, self.paths
        busargv = _bus_argv(spec)
        schedule = ["--schedule", "realtime" if self.options.realtime else "lockstep"]
        if self.options.secoc_key is not None:  # the same key file for both ECUs
            schedule += ["--secoc-key", str(Path(self.options.secoc_key).resolve())]
        self._child(
            "logger",
            [
                py,
                "-m",
                "loaderbus.cli",
                "log",
                "-o",
                str(out_dir / "bus.mcap"),
                "--config",
                str(self.config_json),
                *busargv,
            ],
        )
        listeners: list[can.Listener] = [self.monitor]
        if self.options.rerun:
            listeners.append(RerunLiveListener(config=self.cfg.to_dict()))
        self.watch_bus = transports.open_bus(spec)
        self.notifier = can.Notifier(self.watch_bus, listeners, timeout=0.1)
        operator = self._child(
            "operator-ecu",
            [
                py,
                "-m",
                "loaderbus.operator_cli",
                *busargv,
                *schedule,
                "--operator",
                str(paths["operator"]),
                "--workplace",
                str(paths["workplace"]),
                "--cycles",
                str(self.cycles),
            ],
        )
        plant = self._child(
            "plant-ecu",
            [
                py,
                "-m",
                "loaderbus.plant_cli",
                *busargv,
                *schedule,
                "--machine",
                str(paths["plant"]),
                "--workplace",
                str(paths["workplace"]),
                "--duration",
                str(self.options.max_sim_time_s),
                "--lockstep-timeout",
                str(LOCKSTEP_TIMEOUT_S),
            ],
        )
        return operator, plant

    def _child(self, name: str, argv: list[str]) -> _Child:
        child = _Child(name, argv, self.out_dir)
        self.children.append(child)
        child.wait_ready(READY_TIMEOUT_S)
        return child

    def _stop(self) -> None:
        # Operator first (it stops commanding), then the plant, then the logger, which
        # finalises the MCAP file, then the hub.
        for child in reversed(self.children):
            child.stop()
        if self.notifier is not None:
            self.notifier.stop()
        if self.watch_bus is not None:
            transports.close_bus(self.watch_bus)
        if self.hub is not None:
            self.hub.stop()


def _summarise(options: RunOptions, out_dir: Path, errors: list[str]) -> SessionSummary | None:
    mcap_path = out_dir / "bus.mcap"
    if not mcap_path.exists():
        errors.append(f"no log written ({mcap_path})")
        return None
    try:
        decoded = load_log(mcap_path)
        summary = summarize(decoded)
        files.write_text(out_dir / "summary.json", json.dumps(summary.to_dict(), indent=2))
        if options.report:
            _write_report(decoded, out_dir, errors, summary)
        gaps = 0 if options.realtime else _lockstep_gaps(decoded)
        if gaps:
            errors.append(
                f"lock-step degraded: the plant advanced {gaps} ticks without the "
                "operator's SIM_TICK_ACK (see plant-ecu.log); the run is not deterministic"
            )
        return summary
    except Exception as e:  # a broken log must not hide the children's results
        errors.append(f"summarising {mcap_path}: {e}")
        return None


def _version() -> str:
    try:
        return importlib.metadata.version("loaderbus")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _lockstep_gaps(decoded: DecodedLog) -> int:
    """Ticks the plant advanced without the operator's ACK (0 in a healthy lock-step
    run; :func:`bus.ticks.unanswered_ticks`)."""
    frames = decoded.frames
    names = [n for n, ok in zip(frames.name, frames.accepted.tolist(), strict=True) if ok]
    numbers = {
        name: iter(decoded.messages[name].signals["TickNumber"].tolist())
        for name in (contract.SIM_TICK, contract.SIM_TICK_ACK)
        if len(decoded.messages.get(name, ()))
    }
    events = [
        (name == contract.SIM_TICK_ACK, int(next(numbers[name])))
        for name in names
        if name in numbers
    ]
    return len(unanswered_ticks(events))


def _report(
    options: RunOptions, monitor: _Monitor, cycles: int, t_wall0: float, final: bool = False
) -> None:
    if options.on_progress is not None:
        wall = time.monotonic() - t_wall0
        p = Progress(monitor.cycles, cycles, monitor.sim_time_s, wall, monitor.phase, final)
        options.on_progress(p)


def _write_report(decoded: Any, out_dir: Path, errors: list[str], summary: SessionSummary) -> None:
    try:  # a steady cycle when the session has one (the first starts from the start pose)
        write_report([decoded], out_dir, cycle=steady_cycle(summary))
    except Exception as e:
        errors.append(f"figures: {e}")


def print_result(result: RunResult, stream: IO[str] = sys.stdout) -> None:
    if result.summary is not None:
        print(format_summary(result.summary), file=stream)
    for c in result.children:
        state = "ok" if c.returncode == 0 else f"exit {c.returncode}"
        if c.returncode != 0:
            print(f"{c.name}: {state} (see {c.log_path})", file=stream)
    for e in result.errors:
        print(f"error: {e}", file=stream)
    if result.interrupted:
        print(
            "interrupted: the ECUs, then the logger, then the bus were stopped; the log is "
            "finalised",
            file=stream,
        )
    print(f"run folder: {result.out_dir}", file=stream)
