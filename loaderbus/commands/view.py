"""``loaderbus view FILE.mcap``: a log as a Rerun recording (entity paths: viz.rerun_log)."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

from bus.mcaplog.reader import load_log
from dbc import files
from dbc.errors import RunError
from loaderbus.command import (
    OneLineParser,
    add_trust_dbc_argument,
    stop_on_signals,
    trusted_dbc,
)
from loaderbus.viz import rerun_log, screenshot, serve

log = logging.getLogger(__name__)


#: One line for ``loaderbus --help``.
HELP = "convert a loaderbus MCAP log into a Rerun recording (and open it)"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Decode a log with the DBC stored in it and write a Rerun recording "
    "with the default layout: location plot, harmony diagram, Fig. 5, Fig. 13 controls, "
    "engine speed, speed, fuel rate, phase and DM1 log."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="loaderbus MCAP log")
    parser.add_argument(
        "--rrd", type=Path, default=None, help="output recording (default: FILE.rrd beside the log)"
    )
    parser.add_argument("--spawn", action="store_true", help="open the native Rerun viewer on it")
    parser.add_argument(
        "--serve",
        action="store_true",
        help="serve it to the web viewer until Ctrl-C (prints the addresses it listens on)",
    )
    parser.add_argument(
        "--bind",
        default=serve.DEFAULT_BIND,
        metavar="ADDR",
        help=f"address --serve listens on (default: {serve.DEFAULT_BIND}; anything else "
        "exposes the recording to that network, unauthenticated)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=serve.DEFAULT_GRPC_PORT,
        help=f"gRPC port of --serve (default: {serve.DEFAULT_GRPC_PORT}; 0: any free port)",
    )
    parser.add_argument(
        "--web-port",
        type=int,
        default=serve.DEFAULT_WEB_PORT,
        help=f"web viewer port of --serve (default: {serve.DEFAULT_WEB_PORT}; 0: any free port)",
    )
    parser.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        metavar="PNG",
        help="also save a picture of the default layout from the real viewer, headless "
        "(needs a Vulkan driver; Mesa's software one will do)",
    )
    parser.add_argument(
        "--at",
        type=float,
        default=None,
        metavar="S",
        help="simulated time of the screenshot, s (default: the middle of the log)",
    )
    parser.add_argument(
        "--window-size",
        default="1400x900",
        metavar="WxH",
        help="viewer window for the screenshot (default: 1400x900)",
    )
    add_trust_dbc_argument(parser)
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace an existing recording or screenshot (default: keep it and refuse)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus view")
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    rrd = args.rrd or args.log.with_suffix(".rrd")
    files.check_regular(args.log, "MCAP log")
    files.check_output(rrd, [args.log], force=args.force, what="recording")
    if args.screenshot is not None:
        files.check_output(args.screenshot, [args.log, rrd], force=args.force, what="screenshot")
    t0 = time.perf_counter()
    decoded = load_log(args.log, trust_dbc=trusted_dbc(args))
    counts = rerun_log.write_rrd(decoded, rrd)
    print(
        f"{rrd}: {len(counts)} entities, {sum(counts.values())} samples "
        f"({time.perf_counter() - t0:.2f} s)"
    )
    if args.screenshot is not None:
        w, _, h = str(args.window_size).partition("x")
        at = args.at if args.at is not None else _middle_s(decoded)
        png = screenshot.screenshot(rrd, args.screenshot, at, window=(int(w), int(h)))
        print(f"{png}: the default layout at {at:.2f} s")
    if args.spawn:
        import subprocess

        subprocess.Popen([str(rerun_log.viewer_binary()), str(rrd)], start_new_session=True)
    if args.serve:
        return _serve(rrd, args)
    return 0


def _serve(rrd: Path, args: argparse.Namespace) -> int:
    with stop_on_signals() as stop:
        viewer = serve.serve(rrd, bind=args.bind, grpc_port=args.port, web_port=args.web_port)
        try:
            served = viewer.served
            assert served is not None
            print(f"serving {rrd} on {served.grpc} (gRPC); web viewer: {served.open}", flush=True)
            print("Ctrl-C to stop", flush=True)
            while not stop.is_set() and viewer.running():
                stop.wait(0.5)
            if not stop.is_set():
                raise RunError(f"the web viewer exited: {viewer.output_tail(3)}")
        finally:
            viewer.stop()
    return 0  # a service: being stopped is its normal end


def _middle_s(decoded: Any) -> float:
    ends = [float(s.t_s[-1]) for s in decoded.messages.values() if len(s.t_s)]
    return max(ends, default=0.0) / 2.0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING)
    return run(build_parser().parse_args(argv))
