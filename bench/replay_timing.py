"""Replay timing against the log (budget 8).

A real lock-step session of ``--sim-s`` simulated seconds is logged to MCAP, then
``loaderbus replay`` (the command line, at ``--speed``) sends it onto a broker this
benchmark starts while a receiving process stamps every frame on arrival (monotonic
clock). Per frame: the error of its arrival offset (from the first frame's arrival)
against its offset in the log divided by the speed. Frames arrive in the order sent, so
the i-th arrival is the i-th logged frame. Prints p50, p99 and max of the error.

Budget 8: p99 at most 1 ms.

    .venv/bin/python bench/replay_timing.py [--sim-s 20] [--speed 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from budget import Budget, add_json_argument, percentile, report
from logger_throughput import session_frames

from bus.mcaplog.reader import iter_frames
from bus.mcaplog.writer import McapLogWriter
from bus.transports.broker import BrokerProcess

ROOT = Path(__file__).resolve().parents[1]
P99_MS = 1.0

#: stamps every frame until none came for 3 s; writes the stamps (ns), one per line
RECEIVER = r"""
import sys, time, can
bus = can.Bus(interface="loaderbus", channel=sys.argv[1])
n, stamps = int(sys.argv[3]), []
print("ready", flush=True)
while len(stamps) < n:
    m = bus.recv(3.0 if stamps else 60.0)
    if m is None:
        break
    stamps.append(time.monotonic_ns())
bus.shutdown()
with open(sys.argv[2], "w") as f:
    f.write("\n".join(map(str, stamps)))
print(len(stamps), flush=True)
"""


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds logged")
    p.add_argument("--speed", type=float, default=1.0, help="replay --speed")
    add_json_argument(p)
    args = p.parse_args(argv)
    frames = session_frames(args.sim_s)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        log, sock, out = tmp / "session.mcap", tmp / "replay.sock", tmp / "stamps.txt"
        with McapLogWriter(log, config={}) as w:
            for f in frames:
                w.on_message_received(f)
        logged = [f.timestamp for f in iter_frames(log)]
        with BrokerProcess(sock):
            receiver = subprocess.Popen(
                [sys.executable, "-c", RECEIVER, str(sock), str(out), str(len(logged))],
                stdout=subprocess.PIPE, text=True, env=env,
            )  # fmt: skip
            try:
                assert receiver.stdout is not None
                if receiver.stdout.readline().strip() != "ready":
                    raise RuntimeError("the receiver did not start")
                rc = subprocess.run(
                    [sys.executable, "-m", "loaderbus.cli", "replay", str(log), "-i", "loaderbus",
                     "-c", str(sock), "--speed", str(args.speed)],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    timeout=args.sim_s * 10 + 60,
                ).returncode  # fmt: skip
                if rc != 0:
                    raise RuntimeError(f"loaderbus replay exited with {rc}")
                receiver.wait(60)
            finally:
                if receiver.poll() is None:
                    receiver.kill()
                    receiver.wait()
        stamps = [int(x) for x in out.read_text().split()]
    if len(stamps) != len(logged):
        raise RuntimeError(f"{len(stamps)} frames arrived of {len(logged)} replayed")
    err_ms = [
        abs((s - stamps[0]) / 1e6 - (t - logged[0]) * 1e3 / args.speed)
        for s, t in zip(stamps, logged, strict=True)
    ]
    figures = {
        "frames": len(stamps),
        "speed": args.speed,
        "error_p50_ms": percentile(err_ms, 0.5),
        "error_p99_ms": percentile(err_ms, 0.99),
        "error_max_ms": max(err_ms),
    }
    print(
        f"replay of {len(stamps)} frames ({args.sim_s:g} s at speed {args.speed:g}): timing error "
        f"p50 {figures['error_p50_ms']:.3f} ms, p99 {figures['error_p99_ms']:.3f} ms, "
        f"max {figures['error_max_ms']:.3f} ms"
    )
    budgets = [
        Budget("8", "replay timing error p99 against the log", figures["error_p99_ms"], P99_MS,
               "ms", "lower"),
    ]  # fmt: skip
    report("replay_timing", budgets, figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
