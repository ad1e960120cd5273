"""loaderbus log: record every frame on a bus into a self-describing MCAP file.

Runs until SIGTERM or SIGINT (or --duration), then finalises the file and logs the
frame counts. When the bus is lost (the hub died) it finalises the file too and exits 1.
A logger killed harder (SIGKILL, power loss) leaves a file that `loaderbus recover`
finalises, losing at most about the last second.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can

from bus.mcaplog.writer import DEFAULT_FLUSH_INTERVAL_S, TIME_BASES, DiskFull, McapLogWriter
from bus.transports import (
    LINK_ERRORS,
    BusLost,
    add_bus_arguments,
    close_bus,
    link_lost_message,
    open_bus,
    spec_from_args,
    start_server,
)
from dbc import files
from dbc.errors import BadInput
from loaderbus.command import OneLineParser, read_dbc, run_command, stop_on_signals
from loaderbus.viz.live import RerunLiveListener

log = logging.getLogger(__name__)

#: Wall-clock seconds spent, after a stop signal, logging frames already received.
DRAIN_S = 0.5
#: Wall-clock seconds a stop signal may take to finalise the file and close the bus;
#: after that the logger prints where it hung and exits (the file is recoverable).
STOP_BOUND_S = 10.0


#: One line for ``loaderbus --help``.
HELP = "record the bus into an MCAP file (raw + decoded, with the DBC)"

#: The command's ``--help`` text.
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, type=Path, help="the .mcap file")
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE.json",
        help="a run configuration to store in the log: a JSON object as loaderbus run "
        'writes it, {"plant": {...}, "workplace": {...}, "operator": {...}}, each the '
        "sections and keys of machine.toml, workplace.toml and operator.toml (what replay "
        "--verify builds its plant from; without it, --verify uses the built-in files or "
        "its own --machine/--workplace/--set)",
    )
    parser.add_argument(
        "--dbc", type=Path, help="decode with and store this DBC (default: the contract)"
    )
    parser.add_argument("--append", action="store_true", help="keep the frames of an existing file")
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace an existing file (default: refuse unless --append)",
    )
    parser.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=DEFAULT_FLUSH_INTERVAL_S,
        help=f"seconds between flushes to disk (default {DEFAULT_FLUSH_INTERVAL_S})",
    )
    parser.add_argument(
        "--time-base",
        choices=TIME_BASES,
        default="simulated",
        help="the records' log time: 'simulated' (default), the simulated time of each "
        "frame's lock-step tick from the SIM_TICK frames, so that any MCAP tool sees the "
        "DBC's cycle times even when the plant runs faster than real time; 'frame', the "
        "time the frame arrived. The arrival time stays in every raw record either way; "
        "frames of a bus without SIM_TICK keep it",
    )
    parser.add_argument(
        "--rerun", action="store_true", help="also stream the bus live to a Rerun viewer"
    )
    parser.add_argument(
        "--ready-file",
        type=Path,
        help="create this file once the bus is open and the log started",
    )
    parser.add_argument(
        "--start-hub",
        action="store_true",
        help="start the bus's server if none serves it (the loaderbus broker, or a hub on a "
        "loopback address for -i remote; stopped at exit)",
    )
    add_bus_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus log", description=__doc__)
    add_arguments(parser)
    return parser


def _read_config(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    text = files.read_text(path, "JSON configuration")
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise BadInput(f"--config {path}: not JSON ({exc})") from exc
    return value if isinstance(value, dict) else {"value": value}


def _check_output(args: argparse.Namespace) -> None:
    """Refuse an output that cannot be written or would replace something (before the bus
    is opened): an input, a directory, an existing log without --append or --force."""
    files.check_output(
        args.output, [args.config, args.dbc], force=args.force or args.append, what="log"
    )


def run(args: argparse.Namespace) -> int:
    """Record until a signal; exit code 0 when the file was finalised, 1 on a lost bus."""
    config = _read_config(args.config)
    db_text = None if args.dbc is None else read_dbc(args.dbc, "--dbc")
    _check_output(args)
    spec = spec_from_args(args)
    with stop_on_signals(exit_after_s=STOP_BOUND_S) as stop, contextlib.ExitStack() as resources:
        if args.start_hub:
            hub = start_server(spec)
            if hub is not None:
                resources.callback(hub.stop)
        bus = open_bus(spec)
        resources.callback(close_bus, bus)
        try:
            writer = McapLogWriter(
                args.output,
                db_text,
                config,
                append=args.append,
                flush_interval_s=args.flush_interval,
                time_base=args.time_base,
            )
        except OSError as exc:
            raise BadInput(f"cannot write {args.output}: {exc.strerror}") from exc
        resources.callback(_finish, writer, args.output)
        listeners: list[can.Listener] = [writer]
        if args.rerun:
            live = RerunLiveListener(config=config, db=writer.db, dbc_text=writer.db_text)
            resources.callback(live.stop)
            listeners.append(live)
        print(f"loaderbus log: recording {spec.describe()} into {args.output}", file=sys.stderr)
        sys.stderr.flush()
        if args.ready_file is not None:
            args.ready_file.touch()
        try:
            _pump(bus, listeners, stop, args.duration, writer)
        except LINK_ERRORS as exc:
            raise BusLost(link_lost_message(spec, exc)) from exc
    return 0


def _pump(
    bus: can.BusABC,
    listeners: list[can.Listener],
    stop: threading.Event,
    duration: float | None,
    writer: McapLogWriter,
) -> None:
    """Hand every frame to the listeners until ``stop`` or ``duration``, then drain; a
    bus that reconnects (``link_events``: the loaderbus bus) has its gaps logged."""
    deadline = None if duration is None else time.monotonic() + duration
    events: list[tuple[str, float]] = getattr(bus, "link_events", [])
    logged = len(events)
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        msg = bus.recv(timeout=0.1)
        if msg is not None:
            for listener in listeners:
                listener.on_message_received(msg)
        if writer.disk_full is not None:  # never "bus lost": the bus is fine, the disk not
            raise DiskFull(
                f"{writer.path}: {(writer.disk_full.strerror or 'no space left').lower()}; "
                "the log is finalised up to here"
            )
        while logged < len(events):
            event, t_wall = events[logged]
            writer.add_event(event, t_wall, str(bus.channel_info))
            print(f"loaderbus log: bus {event} ({bus.channel_info})", file=sys.stderr)
            logged += 1
    # frames already delivered to our side of the bus still belong to the log
    drain_until = time.monotonic() + DRAIN_S
    while time.monotonic() < drain_until and (msg := bus.recv(timeout=0.0)) is not None:
        for listener in listeners:
            listener.on_message_received(msg)


def _finish(writer: McapLogWriter, output: Path) -> None:
    writer.stop()
    stats = writer.stats
    log.info("log %s: %s", output, json.dumps(stats.as_dict()))
    print(
        f"loaderbus log: {stats.frames} frames ({stats.decoded} decoded, "
        f"{stats.rejected} rejected, {stats.unknown} unknown id, {stats.network} J1939 "
        f"network) in {output}",
        file=sys.stderr,
    )


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    return run_command("loaderbus log", run, build_parser().parse_args(argv))
