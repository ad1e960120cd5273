"""``loaderbus run``: a loading session as separate processes, logged to MCAP, summarised."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from bus import transports
from bus.secoc import SecOCKeyError
from dbc import parameters
from dbc.errors import exit_code_for_signal
from loaderbus import launcher

#: One line for ``loaderbus --help``.
HELP = "run a loading session: hub, plant-ecu, operator-ecu and logger as processes"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Run a loading session as separate processes over the bus (lock-step by "
    "default), log every frame to MCAP and print a summary. Without bus flags a private "
    "loaderbus broker (a Unix socket only you can reach) is started and stopped. The run folder "
    "gets bus.mcap, summary.json, the effective configuration, the figures and each "
    "process's log."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    transports.add_bus_arguments(p)
    transports.add_interlock_argument(p)
    p.add_argument(
        "--cycles",
        type=int,
        default=None,
        metavar="N",
        help="loading cycles to run (default: the receiver's passes, 4)",
    )
    p.add_argument(
        "--realtime", action="store_true", help="run against the wall clock instead of lock-step"
    )
    p.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="FILE",
        help="scenario TOML with [plant.*], [operator.*], [workplace.*] tables",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter, e.g. lift_control.scale=0.5 or "
        "workplace.layout.b=15 (repeatable)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="run folder (default: runs/<timestamp>/)",
    )
    p.add_argument(
        "--max-time",
        type=float,
        default=None,
        metavar="S",
        help="stop after this much simulated time (default: "
        f"{launcher.TIME_LIMIT_BASE_S:g} s + {launcher.TIME_LIMIT_PER_CYCLE_S:g} s per cycle)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the outputs of a previous run in --out (default: keep them and refuse)",
    )
    p.add_argument(
        "--secoc-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="run both ECUs in the authenticated mode (after AUTOSAR SecOC) with the AES-128 "
        "key in FILE (32 hex digits, mode 600); default: off",
    )
    p.add_argument("--rerun", action="store_true", help="stream the run live to a Rerun viewer")
    p.add_argument("--no-report", action="store_true", help="do not render the PNG figures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def run(args: argparse.Namespace) -> int:
    return main(args)


def _bus_spec(args: argparse.Namespace) -> transports.BusSpec | None:
    """The bus the user chose (flags, environment, ~/.canrc), or None for a private hub."""
    if args.interface or args.channel or args.bitrate:
        return transports.spec_from_args(args)
    resolved = transports.resolve_bus_spec()
    return None if resolved.source == "default" else resolved


class _ProgressLine:
    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, p: launcher.Progress) -> None:
        text = (
            f"cycles {p.cycles_done}/{p.cycles_target}  sim {p.sim_time_s:7.1f} s  "
            f"{p.speed_up:5.1f}x real time  {p.phase}"
        )
        if self.tty:
            sys.stderr.write("\r" + text.ljust(78))
            sys.stderr.flush()
        elif p.final or time.monotonic() - self.last > 5.0:
            sys.stderr.write(text + "\n")
            self.last = time.monotonic()


def main(args: argparse.Namespace) -> int:
    progress = None if args.quiet else _ProgressLine()
    bus = _bus_spec(args)
    if bus is not None:
        transports.check_interlock(bus, args.physical_bus, "machine controls and plant frames")
    options = launcher.RunOptions(
        out_dir=args.out,
        cycles=args.cycles,
        realtime=args.realtime,
        scenario_file=args.scenario,
        sets=args.sets,
        bus=bus,
        max_sim_time_s=args.max_time,
        rerun=args.rerun,
        report=not args.no_report,
        on_progress=progress,
        force=args.force,
        secoc_key=args.secoc_key,
    )
    try:
        result = launcher.run(options)
    except (parameters.ConfigError, launcher.LaunchError, SecOCKeyError) as e:
        print(f"loaderbus run: {e}", file=sys.stderr)
        return 2
    if progress is not None and progress.tty:
        sys.stderr.write("\n")
    launcher.print_result(result)
    if result.interrupted:
        return exit_code_for_signal(result.signum or signal.SIGINT)
    return 0 if result.ok else 1
