"""What both ECU daemons (``plant-ecu``, ``operator-ecu``) share on the command line.

The runtime options (:func:`add_runtime_arguments`), the routing of ``--set`` items to
the ECU's own file or the workplace (:func:`split_sets`), logging, and
:func:`run_daemon`: serve until a signal, the exit code from :mod:`dbc.errors` (0 when
stopped, 1 when the bus could not be opened or was lost, with one line on stderr, never
a traceback).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Iterable, Sequence

import can

from bus.ecu import EcuRunner, Mode, serve
from bus.priority import PriorityError, priority_argument, set_realtime_priority
from bus.secoc import load_key
from bus.transports import BusSpec, add_interlock_argument, check_interlock
from dbc.errors import LinkError
from loaderbus.command import error_line, stop_on_signals

#: The workplace file's sections; ``--set`` items naming one go to the workplace.
WORKPLACE_PREFIX = "workplace."


def split_sets(
    items: Sequence[str], workplace_sections: Iterable[str]
) -> tuple[list[str], list[str]]:
    """Route ``section.key=value`` items: ``(own file's items, workplace items)``.

    An item whose section is a workplace section (``layout.b=12``) or that carries the
    explicit ``workplace.`` prefix goes to the workplace (prefix removed); every other
    item to the ECU's own file (whose loader rejects unknown sections).
    """
    sections = set(workplace_sections)
    own: list[str] = []
    site: list[str] = []
    for item in items:
        if item.startswith(WORKPLACE_PREFIX):
            site.append(item[len(WORKPLACE_PREFIX) :])
        elif item.split("=", 1)[0].split(".", 1)[0].strip() in sections:
            site.append(item)
        else:
            own.append(item)
    return own, site


#: Wall-clock seconds an ECU may take to stop after a signal (send its last frames, close
#: the bus); after that it prints where it hung and exits 1, never outliving its parent.
STOP_BOUND_S = 10.0


def add_set_argument(
    group: argparse._ActionsContainer,
    dest: str = "sets",
    help: str = "override a parameter (repeatable); sections of the workplace (layout, "
    "receiver, pile, start, or any with a 'workplace.' prefix) go to the workplace",
) -> None:
    """``--set SECTION.KEY=VALUE`` (repeatable, into ``dest``), routed by
    :func:`split_sets`."""
    group.add_argument(
        "--set", dest=dest, action="append", default=[], metavar="SECTION.KEY=VALUE", help=help
    )


def add_runtime_arguments(parser: argparse.ArgumentParser, default_schedule: str) -> None:
    """The daemon options both ECU command lines share (besides the bus flags)."""
    add_interlock_argument(parser)
    g = parser.add_argument_group("run")
    g.add_argument(
        "--schedule",
        choices=[m.value for m in Mode],
        default=default_schedule,
        help="realtime: tick on the wall clock; lockstep: tick with the peer through "
        f"SIM_TICK/SIM_TICK_ACK, as fast as the bus allows (default: {default_schedule})",
    )
    g.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S simulated seconds (0 = run until stopped; default 0)",
    )
    g.add_argument(
        "--lockstep-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="lock-step plant: wall-clock seconds to wait for SIM_TICK_ACK before ticking "
        "without it (default 2)",
    )
    g.add_argument(
        "--peer-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="lock-step plant: wall-clock seconds to wait for the first SIM_TICK_ACK at the "
        "start, repeating SIM_TICK meanwhile (default 30)",
    )
    g.add_argument(
        "--workplace",
        metavar="FILE",
        help="workplace file (default: the packaged dbc/workplace.toml)",
    )
    add_set_argument(g)
    g.add_argument(
        "--start-hub",
        action="store_true",
        help="start the bus's server if none serves it (the loaderbus broker, or a hub on a "
        "loopback address for -i remote)",
    )
    g.add_argument(
        "--ready-file",
        metavar="PATH",
        help="create PATH once the bus is open (for orchestrators that start in order)",
    )
    g.add_argument(
        "--rt-priority",
        type=priority_argument,
        default=0,
        metavar="N",
        help="run under SCHED_FIFO at priority N (1-99), as a hardware-in-the-loop rig "
        "runs its ECUs: with --schedule realtime the ticks keep their deadlines while "
        "other processes load the cores; needs root or CAP_SYS_NICE (default: the "
        "normal scheduler)",
    )
    g.add_argument(
        "--secoc-key",
        metavar="FILE",
        help="authenticated mode (after AUTOSAR SecOC, bus/secoc.py): an authenticator frame "
        "(truncated AES-128-CMAC over the frame and a freshness counter) before each frame "
        "of the proprietary groups, and received ones refused without a valid one; FILE "
        "holds the key as 32 hex digits, mode 600; both ECUs need the same key (default: off)",
    )
    g.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv)")
    g.add_argument(
        "--log-level",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="log level (overrides -v; default WARNING); logs go to stderr",
    )


def secoc_key(args: argparse.Namespace) -> bytes | None:
    """The key of ``--secoc-key`` (None: the authenticated mode is off); a key file that
    cannot be used is one :class:`~bus.secoc.SecOCKeyError` line (exit 2)."""
    path = getattr(args, "secoc_key", None)
    return None if path is None else load_key(path)


def add_fmu_arguments(parser: argparse.ArgumentParser, role: str) -> None:
    """``--fmu`` and ``--map``: an FMU instead of loaderbus's own model (loaderbus.fmu)."""
    g = parser.add_argument_group("FMU")
    g.add_argument(
        "--fmu",
        metavar="FILE.fmu",
        help=f"run an FMI 2.0 co-simulation {role} FMU instead of loaderbus's model; it and "
        "its mapping are checked before the run",
    )
    g.add_argument(
        "--map",
        metavar="MAPPING.toml",
        help="with --fmu: which FMU variable carries which DBC signal, with units (default: "
        "variables named as the DBC's signals, as in loaderbus's own FMUs)",
    )


def check_fmu_arguments(args: argparse.Namespace) -> None:
    """``--map`` needs ``--fmu``."""
    if getattr(args, "map", None) and not getattr(args, "fmu", None):
        raise ValueError("--map needs --fmu")


def configure_logging(args: argparse.Namespace) -> None:
    level = args.log_level or ["WARNING", "INFO", "DEBUG"][min(args.verbose, 2)]
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )


def run_daemon(
    prog: str,
    args: argparse.Namespace,
    spec: BusSpec,
    make_runner: Callable[[can.BusABC], EcuRunner],
    *,
    sends: str,
    max_ticks: int | None = None,
) -> int:
    """The ECU command lines' serve-and-report part: :func:`bus.ecu.serve` until a signal.

    ``args`` carries :func:`add_runtime_arguments` (``--start-hub``, ``--ready-file``).
    Returns the exit code: 0 when stopped (signal, ``max_ticks``, application done),
    1 when the bus could not be opened or was lost, with one line on stderr
    (``PROG: bus lost: hub at ws://... closed the connection``), never a traceback.
    """
    check_interlock(spec, args.physical_bus, sends)
    if args.rt_priority:
        try:
            set_realtime_priority(args.rt_priority)
        except PriorityError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 1
    with stop_on_signals(exit_after_s=STOP_BOUND_S) as stop:
        try:
            serve(
                spec,
                make_runner,
                stop,
                max_ticks=max_ticks,
                start_hub=args.start_hub,
                ready_file=args.ready_file,
            )
        except LinkError as e:
            print(f"{prog}: {error_line(e)}", file=sys.stderr)
            return e.exit_code
        except OSError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 1
    return 0
