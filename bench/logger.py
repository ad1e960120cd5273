"""The logger against python-can's own writers, from a live bus, and into Rerun (budget 7).

1. The same frames (the first ``--frames`` of a real lock-step session) through
   ``can.Logger`` into ``.blf``, ``.asc``, candump ``.log`` and our ``.mcap`` (raw and
   decoded channels), best of ``--repeat``, in this run. Budget 7a: ``.mcap`` at least as
   fast as ``.blf``.
2. A live bus: a sender process offers ``--rate`` frames/s for ``--seconds`` through a
   broker this benchmark starts (the frames of a real session, sent again and again),
   ``loaderbus log`` records them; the frames in the file
   against those sent, over the longer of the sender's time and the span of the logger's
   own receive stamps (a logger that falls behind is measured at its own pace). Budget
   7b: at least 100 000 frames/s sustained, none lost (a sender that cannot offer the
   rate is reported as such: the figure is what arrived).
3. Rerun: the ``.mcap`` of step 1 loaded and written as a Rerun recording
   (``loaderbus view``'s path: ``load_log`` + ``write_rrd``). Budget 7c: at least
   300 000 frames/s.

    .venv/bin/python bench/logger.py [--frames 100000] [--rate 100000] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
from budget import Budget, add_json_argument, report
from logger_throughput import best_of, session_frames

from bus.mcaplog.reader import iter_frames, load_log
from bus.transports.broker import BrokerProcess
from loaderbus.viz import rerun_log

ROOT = Path(__file__).resolve().parents[1]
LIVE_FPS, RERUN_FPS = 100_000.0, 300_000.0
FRAMES_PER_SIM_S = 480  # a lock-step session's bus load, about (a little less, to be sure)
FORMATS = (".blf", ".asc", ".log", ".mcap")

#: offers ``rate`` frames/s for ``seconds`` in 1 ms batches; prints sent and seconds
SENDER = r"""
import sys, time, can
bus = can.Bus(interface="loaderbus", channel=sys.argv[1])
rate, seconds = float(sys.argv[2]), float(sys.argv[3])
sys.path.insert(0, sys.argv[4])
from logger_throughput import session_frames
frames = session_frames(20.0)
n = len(frames)
print("ready", flush=True)
sys.stdin.readline()
sent, t0 = 0, time.perf_counter()
while True:
    now = time.perf_counter() - t0
    if now >= seconds:
        break
    due = int(now * rate) + 1
    while sent < due:
        bus.send(frames[sent % n])
        sent += 1
t1 = time.perf_counter()
print(sent, t1 - t0, flush=True)
bus.shutdown()
"""


def write_all(frames: Sequence[can.Message], path: Path) -> None:
    with can.Logger(str(path)) as out:
        for f in frames:
            out.on_message_received(f)


def same_frames(frames: Sequence[can.Message], tmp: Path, repeat: int) -> dict[str, float]:
    rates = {}
    for suffix in FORMATS:  # interleaved repeats: a busy moment hits every format alike
        rates[suffix] = float("inf")
    for _ in range(repeat):
        for suffix in FORMATS:
            t = best_of(1, lambda s=suffix: write_all(frames, tmp / f"same{s}"))
            rates[suffix] = min(rates[suffix], t)
    return {s: len(frames) / t for s, t in rates.items()}


def live(tmp: Path, rate: float, seconds: float) -> dict[str, Any]:
    sock, out, ready = tmp / "live.sock", tmp / "live.mcap", tmp / "logger.ready"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with BrokerProcess(sock):
        logger = subprocess.Popen(
            [sys.executable, "-m", "loaderbus.cli", "log", "-o", str(out), "-i", "loaderbus",
             "-c", str(sock), "--ready-file", str(ready)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
        sender = subprocess.Popen(
            [sys.executable, "-c", SENDER, str(sock), str(rate), str(seconds),
             str(ROOT / "bench")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        try:
            end = time.monotonic() + 30
            while not ready.exists():
                if logger.poll() is not None or time.monotonic() > end:
                    raise RuntimeError("loaderbus log did not start")
                time.sleep(0.02)
            assert sender.stdin is not None and sender.stdout is not None
            if sender.stdout.readline().strip() != "ready":
                raise RuntimeError("the sender did not start")
            sender.stdin.write("go\n")
            sender.stdin.flush()
            sent_s, took_s = sender.stdout.readline().split()
            sent, took = int(sent_s), float(took_s)
            sender.wait(30)
            # the logger drains what the broker holds for it, then stops on SIGTERM
            time.sleep(1.0)
            logger.send_signal(signal.SIGTERM)
            logger.wait(60)
        finally:
            for p in (sender, logger):
                if p.poll() is None:
                    p.kill()
                    p.wait()
    stamps = [f.timestamp for f in iter_frames(out)]  # the logger's receive times
    logged = len(stamps)
    span = max(took, stamps[-1] - stamps[0]) if stamps else took
    return {
        "offered_fps": rate,
        "sent": sent,
        "sender_fps": sent / took,
        "logged": logged,
        "lost": sent - logged,
        "logger_span_s": span,
        "logged_fps": logged / span,  # what the logger took in per second, keeping up or not
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=100_000, help="frames per format")
    p.add_argument("--repeat", type=int, default=3, help="best of N")
    p.add_argument("--rate", type=float, default=LIVE_FPS, help="frames/s offered live")
    p.add_argument("--seconds", type=float, default=5.0, help="seconds of live traffic")
    add_json_argument(p)
    args = p.parse_args(argv)
    # as received from one bus: no in-process channel name (BLF wants a small number)
    frames = [
        can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id,
                    is_extended_id=f.is_extended_id, dlc=f.dlc, data=f.data)
        for f in session_frames(args.frames / FRAMES_PER_SIM_S)[: args.frames]
    ]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        same = same_frames(frames, tmp, args.repeat)
        t0 = time.perf_counter()
        rerun_log.write_rrd(load_log(tmp / "same.mcap"), tmp / "same.rrd")
        rerun_fps = len(frames) / (time.perf_counter() - t0)
        lv = live(tmp, args.rate, args.seconds)
    for s, r in same.items():
        print(f"can.Logger {s:<6} {r:10.0f} frames/s ({len(frames)} frames)")
    print(
        f"live bus: offered {lv['offered_fps']:.0f} f/s, "
        f"the sender managed {lv['sender_fps']:.0f}; "
        f"logged {lv['logged']} of {lv['sent']} ({lv['lost']} lost) = {lv['logged_fps']:.0f} f/s"
    )
    print(f"mcap -> Rerun recording: {rerun_fps:.0f} frames/s")
    live_note = (
        f"took in {lv['logged_fps']:.0f} f/s, {lv['lost']} of {lv['sent']} lost "
        f"(0 counts when any is lost); the sender offered {lv['sender_fps']:.0f} f/s"
    )
    budgets = [
        Budget("7a", "logger .mcap against can.Logger .blf, same frames",
               same[".mcap"] / same[".blf"], 1.0, "x the BLF rate", "higher",
               note=f"mcap {same['.mcap']:.0f} f/s, blf {same['.blf']:.0f} f/s"),
        Budget("7b", "logger from a live bus, without loss",
               lv["logged_fps"] if lv["lost"] == 0 else 0.0, LIVE_FPS, "frames/s", "higher",
               note=live_note),
        Budget("7c", "log to Rerun (load + write a recording)", rerun_fps, RERUN_FPS,
               "frames/s", "higher"),
    ]  # fmt: skip
    report("logger", budgets, {"same_frames_fps": same, "live": lv, "rerun_fps": rerun_fps},
           args.json)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
