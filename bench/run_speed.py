"""``loaderbus run`` as separate processes over the default broker, against the broker's
own limit measured in the same run (budget 4).

1. ``loaderbus run`` (library call :func:`loaderbus.launcher.run`, lock-step, logger and
   monitor included) for ``--cycles`` cycles on a broker this benchmark starts; the speed
   is simulated over wall seconds between the first progress report with simulated time
   and the last (interpreter start-up left out).
2. On the same broker, with the same number of clients (plant, operator, logger,
   monitor): a lock-step tick with no physics. A "plant" process sends as many frames
   per tick as the run's plant did, the last one standing for SIM_TICK; an "operator"
   process answers with as many as the run's operator did once it has seen it; two
   clients only receive. Its mean time per tick is the transport's floor; the limit is
   the tick period over it.

Budget 4: at least 20x real time, and at least half of the transport's limit.

    .venv/bin/python bench/run_speed.py [--cycles 1] [--ticks 2000] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
from budget import Budget, add_json_argument, report

from bus.transports import BusSpec
from bus.transports.broker import BrokerProcess
from dbc.contract import tick_period_s
from loaderbus import launcher, scenario
from loaderbus.cosim import run_cosim

ROOT = Path(__file__).resolve().parents[1]
RUN_X, SHARE = 20.0, 0.5
TICK_ID, ACK_ID, STOP_ID = 0x18FF0100, 0x18FF0200, 0x1

#: the operator stand-in: answers each "SIM_TICK" with its frames, the last its "ACK"
OPERATOR = r"""
import sys, can
bus = can.Bus(interface="loaderbus", channel=sys.argv[1])
answer = int(sys.argv[2])
print("ready", flush=True)
while True:
    m = bus.recv(5.0)
    if m is None or m.arbitration_id == 0x1:
        break
    if m.arbitration_id == 0x18FF0100:
        for i in range(answer - 1):
            bus.send(can.Message(arbitration_id=0x18FF0300 + i, data=bytes(8)))
        bus.send(can.Message(arbitration_id=0x18FF0200, data=m.data))
bus.shutdown()
"""

LISTENER = r"""
import sys, can
bus = can.Bus(interface="loaderbus", channel=sys.argv[1])
print("ready", flush=True)
while True:
    m = bus.recv(5.0)
    if m is None or m.arbitration_id == 0x1:
        break
bus.shutdown()
"""


def _spawn(code: str, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "ready":
        raise RuntimeError("a bench client did not start")
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def frames_per_tick() -> tuple[int, int]:
    """Frames the plant and the operator send per tick (SIM_TICK / ACK included), over
    the first 10 simulated seconds of the default session."""
    cfg = scenario.defaults()
    r = run_cosim(cfg.plant, cfg.operator, cfg.workplace, cycles=1, max_sim_time_s=10.0)
    return (
        max(1, round(r.plant.frames_sent / r.ticks)),
        max(1, round(r.operator.frames_sent / r.ticks)),
    )


def run_session(channel: str, cycles: int, out: Path) -> dict[str, float]:
    marks: list[tuple[float, float]] = []

    def progress(p: launcher.Progress) -> None:
        if p.sim_time_s > 0:
            marks.append((time.monotonic(), p.sim_time_s))

    result = launcher.run(
        launcher.RunOptions(
            out_dir=out,
            cycles=cycles,
            bus=BusSpec("loaderbus", channel),
            report=False,
            on_progress=progress,
        )
    )
    if not result.ok or len(marks) < 2:
        raise RuntimeError(f"loaderbus run failed: {result.errors}")
    (w0, s0), (w1, s1) = marks[0], marks[-1]
    return {"sim_s": s1 - s0, "wall_s": w1 - w0, "x_real_time": (s1 - s0) / (w1 - w0)}


def tick_floor(channel: str, plant_frames: int, operator_frames: int, ticks: int) -> dict[str, Any]:
    listeners = [_spawn(LISTENER, channel) for _ in range(2)]
    operator = _spawn(OPERATOR, channel, str(operator_frames))
    bus = can.Bus(interface="loaderbus", channel=channel)
    per_tick: list[float] = []
    try:
        for k in range(ticks):
            t0 = time.perf_counter()
            for i in range(plant_frames - 1):
                bus.send(can.Message(arbitration_id=0x18FF0400 + i, data=bytes(8)))
            bus.send(can.Message(arbitration_id=TICK_ID, data=k.to_bytes(4, "little")))
            while True:
                m = bus.recv(5.0)
                if m is None:
                    raise RuntimeError("the operator stand-in did not answer")
                if m.arbitration_id == ACK_ID:
                    break
            per_tick.append(time.perf_counter() - t0)
        bus.send(can.Message(arbitration_id=STOP_ID, data=b""))
    finally:
        bus.shutdown()
        for p in (operator, *listeners):
            _stop(p)
    per_tick = per_tick[ticks // 10 :]  # the first tenth warms up
    mean = statistics.fmean(per_tick)
    return {
        "clients": 4,
        "plant_frames_per_tick": plant_frames,
        "operator_frames_per_tick": operator_frames,
        "tick_mean_us": mean * 1e6,
        "tick_p50_us": statistics.median(per_tick) * 1e6,
        "limit_x_real_time": tick_period_s() / mean,
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=1)
    p.add_argument("--ticks", type=int, default=2000, help="ticks of the transport's floor")
    add_json_argument(p)
    args = p.parse_args(argv)
    plant_frames, operator_frames = frames_per_tick()
    with tempfile.TemporaryDirectory() as tmp:
        sock = Path(tmp) / "bench.sock"
        with BrokerProcess(sock):
            run = run_session(str(sock), args.cycles, Path(tmp) / "run")
            floor = tick_floor(str(sock), plant_frames, operator_frames, args.ticks)
    print(
        f"loaderbus run, {args.cycles} cycle(s): {run['sim_s']:.1f} s simulated in "
        f"{run['wall_s']:.2f} s = {run['x_real_time']:.1f}x real time"
    )
    print(
        f"the broker's own lock-step tick ({plant_frames} + {operator_frames} frames, 4 clients): "
        f"mean {floor['tick_mean_us']:.0f} us, p50 {floor['tick_p50_us']:.0f} us "
        f"= at most {floor['limit_x_real_time']:.1f}x real time"
    )
    share = run["x_real_time"] / floor["limit_x_real_time"]
    budgets = [
        Budget("4a", "loaderbus run over the broker", run["x_real_time"], RUN_X,
               "x real time", "higher"),
        Budget("4b", "loaderbus run / the broker's own limit", share, SHARE, "of the limit",
               "higher", note=f"limit {floor['limit_x_real_time']:.0f}x"),
    ]  # fmt: skip
    report("run_speed", budgets, {"run": run, "transport": floor}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
