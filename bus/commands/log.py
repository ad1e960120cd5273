"""``loaderbus log``: record every frame on a bus into a self-describing MCAP file.

Runs until SIGTERM or SIGINT (or ``--duration``), then finalises the file and logs the
frame counts. A logger killed harder (SIGKILL, power loss) leaves a file that
``loaderbus recover`` finalises, losing at most about the last second.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from pathlib import Path
from types import FrameType
from typing import Any

import can

from bus.mcaplog.writer import DEFAULT_FLUSH_INTERVAL_S, McapLogWriter
from bus.transport import BusError, add_bus_arguments, close_bus, open_bus, spec_from_args

log = logging.getLogger(__name__)

#: Wall-clock seconds spent, after a stop signal, logging frames already received.
DRAIN_S = 0.5


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "log",
        help="record the bus into an MCAP file (raw + decoded, with the DBC)",
        description=__doc__,
    )
    add_arguments(parser)
    parser.set_defaults(func=run)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, type=Path, help="the .mcap file")
    parser.add_argument(
        "--config", type=Path, help="a run configuration (JSON) to store in the log"
    )
    parser.add_argument(
        "--dbc", type=Path, help="decode with and store this DBC (default: the contract)"
    )
    parser.add_argument("--append", action="store_true", help="keep the frames of an existing file")
    parser.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=DEFAULT_FLUSH_INTERVAL_S,
        help=f"seconds between flushes to disk (default {DEFAULT_FLUSH_INTERVAL_S})",
    )
    parser.add_argument(
        "--rerun", action="store_true", help="also stream the bus live to a Rerun viewer"
    )
    parser.add_argument(
        "--ready-file",
        type=Path,
        help="create this file once the bus is open and the log started",
    )
    add_bus_arguments(parser)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="loaderbus log", description=__doc__)
    add_arguments(parser)
    return parser


def _read_config(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    value = json.loads(path.read_text(encoding="utf-8"))
    return value if isinstance(value, dict) else {"value": value}


def run(args: argparse.Namespace) -> int:
    """Record until a signal; exit code 0 when the file was finalised."""
    stop: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    spec = spec_from_args(args)
    bus = None
    writer: McapLogWriter | None = None
    listeners: list[can.Listener] = []
    try:
        try:
            config = _read_config(args.config)
            db_text = None if args.dbc is None else args.dbc.read_text(encoding="utf-8")
        except (OSError, ValueError) as exc:
            print(f"loaderbus log: {exc}", file=sys.stderr)
            return 2
        try:
            bus = open_bus(spec)
        except BusError as exc:
            print(f"loaderbus log: {exc}", file=sys.stderr)
            return 1
        writer = McapLogWriter(
            args.output,
            db_text,
            config,
            append=args.append,
            flush_interval_s=args.flush_interval,
        )
        listeners.append(writer)
        if args.rerun:
            from bus.viz.live import RerunLiveListener

            listeners.append(
                RerunLiveListener(config=config, db=writer.db, dbc_text=writer.db_text)
            )
        print(f"loaderbus log: recording {spec.describe()} into {args.output}", file=sys.stderr)
        sys.stderr.flush()
        if args.ready_file is not None:
            args.ready_file.touch()
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop and (deadline is None or time.monotonic() < deadline):
            msg = bus.recv(timeout=0.1)
            if msg is not None:
                for listener in listeners:
                    listener.on_message_received(msg)
        # frames already delivered to our side of the bus still belong to the log
        drain_until = time.monotonic() + DRAIN_S
        while time.monotonic() < drain_until and (msg := bus.recv(timeout=0.0)) is not None:
            for listener in listeners:
                listener.on_message_received(msg)
        return 0
    finally:
        for listener in listeners[1:]:
            listener.stop()
        if writer is not None:
            writer.stop()
            stats = writer.stats
            log.info("log %s: %s", args.output, json.dumps(stats.as_dict()))
            print(
                f"loaderbus log: {stats.frames} frames ({stats.decoded} decoded, "
                f"{stats.rejected} rejected, {stats.unknown} unknown id) in {args.output}",
                file=sys.stderr,
            )
        close_bus(bus)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    return run(build_parser().parse_args(argv))
