"""loaderbus replay: send a logged session onto a bus, or verify it open-loop.

Without --verify the logged frames (all, or those of --node / --message) go onto the
bus with their original spacing (--speed scales it, --no-timing sends back to back):
e.g. --node OPERATOR drives a plant ECU or a real machine controller with the recorded
operator.

--verify needs no bus: it replays the logged operator frames into a fresh plant ECU in
lock-step and compares every machine-state frame with the logged one; exit code 0 when
all are bit-identical, 1 with the first divergence, 2 for a log that is not lock-step.
The plant is configured from the log (parameters the log predates take today's
defaults); a log written without a configuration (a logger started by hand) is checked
against the built-in machine and workplace, or against --machine, --workplace and --set
as given to plant-ecu. A plant that ticked on after its peer left (an operator done
with its cycles) is compared up to the last tick the operator answered.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

import can

from bus.transports import (
    LINK_ERRORS,
    BusError,
    Server,
    add_bus_arguments,
    add_interlock_argument,
    check_interlock,
    close_bus,
    link_lost_message,
    open_bus,
    spec_from_args,
    start_server,
)
from bus.transports.hub import HubError
from dbc.errors import EXIT_SIGINT, BadInput
from loaderbus.command import (
    OneLineParser,
    Stop,
    add_trust_dbc_argument,
    run_command,
    stop_on_signals,
    trusted_dbc,
)
from loaderbus.daemon import add_set_argument
from loaderbus.plant_cli import plant_values
from loaderbus.replay import load_frames, replay, select_frames, verify

log = logging.getLogger(__name__)


#: One line for ``loaderbus --help``.
HELP = "send logged frames onto a bus, or --verify a log against a fresh plant"

#: The command's ``--help`` text.
DESCRIPTION = __doc__

FORMATTER = argparse.RawDescriptionHelpFormatter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="a loaderbus .mcap log")
    parser.add_argument(
        "--verify",
        action="store_true",
        help="open-loop check: logged operator frames into a fresh plant, compare states",
    )
    parser.add_argument(
        "--max-ticks", type=int, help="with --verify: compare only the first N ticks"
    )
    g = parser.add_argument_group(
        "the plant's configuration (--verify)",
        "as given to plant-ecu; replaces the configuration stored in the log",
    )
    g.add_argument("--machine", metavar="FILE", help="machine file")
    g.add_argument("--workplace", metavar="FILE", help="workplace file")
    add_set_argument(g, help="override a parameter (repeatable), routed as plant-ecu routes it")
    parser.add_argument(
        "--node",
        action="append",
        default=[],
        metavar="NODE",
        help="only frames sent by this DBC node (repeatable), e.g. OPERATOR",
    )
    parser.add_argument(
        "--message",
        action="append",
        default=[],
        metavar="NAME",
        help="only frames of this DBC message (repeatable), e.g. MACHINE_CONTROLS",
    )
    parser.add_argument(
        "--speed",
        type=positive_float,
        default=1.0,
        help="time scale, > 0: 2 = twice as fast (default 1)",
    )
    parser.add_argument("--no-timing", action="store_true", help="send the frames back to back")
    parser.add_argument(
        "--start-hub",
        action="store_true",
        help="start the bus's server if none serves it (the loaderbus broker, or a hub on a "
        "loopback address for -i remote; stopped at exit)",
    )
    add_bus_arguments(parser)
    add_interlock_argument(parser)
    add_trust_dbc_argument(parser)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="loaderbus replay",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    return parser


def plant_config(args: argparse.Namespace) -> dict[str, Any] | None:
    """The plant's configuration named on the command line (``--machine``,
    ``--workplace``, ``--set``), checked as plant-ecu checks it; None when none is."""
    if args.machine is None and args.workplace is None and not args.sets:
        return None
    try:
        machine, site = plant_values(args.machine, args.workplace, args.sets)
        return {"plant": machine, "workplace": site}
    except ValueError as exc:
        raise exc if isinstance(exc, BadInput) else BadInput(str(exc)) from exc


def _verify(args: argparse.Namespace) -> int:
    config = plant_config(args)
    result = verify(
        load_frames(args.input, trusted_dbc(args)), max_ticks=args.max_ticks, config=config
    )
    notes = []
    if result.config_source != "the log":
        notes.append(f"the plant configured from {result.config_source}")
    if result.unanswered_from is not None:
        notes.append(
            f"the operator did not answer tick {result.unanswered_from}: the "
            f"{result.logged_ticks - result.ticks} later ticks, run without it, not compared"
        )
    if not result.complete:
        notes.append("the log is truncated")
    note = "".join(f"; {n}" for n in notes)
    if result.divergence is not None:
        print(
            f"DIVERGED after {result.ticks} ticks, {result.frames} identical frames: "
            f"{result.divergence}{note}"
        )
        return 1
    print(
        f"identical: {result.frames} machine-state frames over {result.ticks} ticks "
        f"reproduced bit for bit{note}"
    )
    return 0 if result.ok else 1


def run(args: argparse.Namespace) -> int:
    """Exit code: 0 replayed (or identical), 1 diverged / not replayable / bus trouble,
    2 bad input.

    A missing or non-MCAP input, a damaged log or one ``--verify`` cannot check (not
    lock-step) raises a :class:`~dbc.errors.BadInput` (or OSError): ``loaderbus`` reports
    it in one line with exit code 2.
    """
    try:
        if args.verify:
            return _verify(args)
        logged = load_frames(args.input, trusted_dbc(args))
        frames = select_frames(logged, args.node, args.message)
    except BadInput:  # a file that is no (readable) log: one line, exit 2
        raise
    except (ValueError, RuntimeError) as exc:
        print(f"loaderbus replay: {exc}", file=sys.stderr)
        return 1
    with stop_on_signals() as stop:
        return _send(args, frames, stop)


def _send(args: argparse.Namespace, frames: list[can.Message], stop: Stop) -> int:
    spec = spec_from_args(args)
    check_interlock(spec, args.physical_bus, "logged machine controls and plant frames")
    hub: Server | None = None
    bus = None
    try:
        try:
            hub = start_server(spec) if args.start_hub else None
            bus = open_bus(spec)
        except (BusError, HubError) as exc:
            print(f"loaderbus replay: {exc}", file=sys.stderr)
            return 1
        try:
            stats = replay(bus, frames, speed=args.speed, timing=not args.no_timing, stop=stop)
        except LINK_ERRORS as exc:
            print(f"loaderbus replay: {link_lost_message(spec, exc)}", file=sys.stderr)
            return 1
        print(
            f"replayed {stats.frames} of {len(frames)} frames onto {spec.describe()} "
            f"in {stats.duration_s:.3f} s",
            file=sys.stderr,
        )
        # cut short by a signal: 130 after SIGINT, 143 after SIGTERM
        return 0 if stats.frames == len(frames) else stop.exit_code(EXIT_SIGINT)
    finally:
        close_bus(bus)
        if hub is not None:
            hub.stop()


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    return run_command("loaderbus replay", run, build_parser().parse_args(argv))
