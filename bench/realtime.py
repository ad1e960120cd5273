"""Real-time timing at the 20 ms tick, judged from the bus (budget 6).

The plant and operator ECUs run as separate processes in real time (``--schedule
realtime``) over a broker this benchmark starts; this process listens on the same bus
and stamps each SIM_TICK on arrival (monotonic clock). Per tick k: the period error
(arrival_k - arrival_k-1 - T) and the lateness (arrival_k - t0 - k T, t0 the earliest
offset seen); a miss is a tick more than one period late, or one that never came.
On an idle machine (``--seconds``), then (``--other-seconds`` each) with both cores
loaded by two busy processes at normal priority, and both again with the ECUs and the
broker at ``--rt-priority 10`` (SCHED_FIFO,
how a hardware-in-the-loop rig runs them; this process, the instrument, then listens at
the same priority, as a CAN interface stamps frames in hardware; skipped where this user
may not). Prints p50, p99,
max and misses of each.

Budget 6: period error p99 at most 1 ms idle and 2 ms loaded; no miss in 5 minutes idle
(the full run; ``--seconds`` shorter than 300 says so in its figures).

    .venv/bin/python bench/realtime.py [--seconds 300] [--other-seconds 60] [--json PATH]
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
from budget import Budget, add_json_argument, percentile, report

from bus.priority import set_realtime_priority
from bus.transports.broker import BrokerProcess
from dbc import contract

IDLE_P99_MS, LOADED_P99_MS, FULL_S = 1.0, 2.0, 300.0
RT_PRIORITY = 10
BUSY = "while True:\n    pass\n"


@contextmanager
def processes(argvs: Sequence[list[str]]) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        for argv in argvs:
            procs.append(
                subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
            )
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _wait_for(path: Path, procs: Sequence[subprocess.Popen[bytes]], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not path.exists():
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args[2]} exited with {p.returncode} before it was ready")
        if time.monotonic() > end:
            raise RuntimeError(f"no {path.name} after {timeout_s} s")
        time.sleep(0.02)


@contextmanager
def instrument_priority(rt: int) -> Iterator[None]:
    """This process (the instrument that stamps the frames) at ``rt`` while it listens,
    as a rig's CAN interface stamps in hardware; back to the normal scheduler after."""
    if not rt:
        yield
        return
    set_realtime_priority(rt)
    try:
        yield
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def may_use_fifo() -> bool:
    """Whether this user may run processes under SCHED_FIFO (root, CAP_SYS_NICE, rtprio)."""
    try:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    except (AttributeError, ValueError):
        return False
    return os.geteuid() == 0 or soft >= RT_PRIORITY


def measure(seconds: float, load: bool, tmp: Path, rt: int = 0) -> dict[str, Any]:
    db = contract.load_database()
    sim_tick = db.get_message_by_name(contract.SIM_TICK)
    period_s = contract.tick_period_s(db)
    run = f"{int(load)}-{rt}"
    sock = tmp / f"rt-{run}.sock"
    py = sys.executable
    bus_args = ["-i", "loaderbus", "-c", str(sock), "--schedule", "realtime"]
    if rt:
        bus_args += ["--rt-priority", str(rt)]
    broker_options = ["--rt-priority", str(rt)] if rt else []
    with BrokerProcess(sock, options=broker_options), instrument_priority(rt):
        listen = can.Bus(interface="loaderbus", channel=str(sock))
        try:
            op_ready, plant_ready = tmp / f"op-{run}", tmp / f"plant-{run}"
            ecus = [
                [py, "-m", "loaderbus.operator_cli", *bus_args, "--cycles", "6",
                 "--ready-file", str(op_ready)],
                [py, "-m", "loaderbus.plant_cli", *bus_args, "--duration", str(seconds + 5),
                 "--ready-file", str(plant_ready)],
            ]  # fmt: skip
            hogs = [[py, "-c", BUSY] for _ in range(os.cpu_count() or 2)] if load else []
            with processes(ecus) as procs, processes(hogs):
                _wait_for(op_ready, procs, 30)
                _wait_for(plant_ready, procs, 30)
                arrivals: dict[int, int] = {}
                end = time.monotonic() + seconds + 1.0  # one second to settle
                settle = time.monotonic() + 1.0
                while time.monotonic() < end:
                    m = listen.recv(0.5)
                    if m is None or m.arbitration_id != sim_tick.frame_id:
                        continue
                    t = time.monotonic_ns()
                    if t < settle * 1e9:
                        continue
                    k = int(sim_tick.decode(m.data, decode_choices=False)["TickNumber"])
                    arrivals.setdefault(k, t)
        finally:
            listen.shutdown()
    return {**_figures(arrivals, period_s, seconds, load), "rt_priority": rt}


def _figures(
    arrivals: dict[int, int], period_s: float, seconds: float, load: bool
) -> dict[str, Any]:
    ks = sorted(arrivals)
    if len(ks) < 10:
        raise RuntimeError(f"only {len(ks)} SIM_TICK frames arrived")
    # (the tick number wraps after 2**24 ticks, 93 hours: never within a run)
    t_ns = period_s * 1e9
    ticks = [(k, arrivals[k]) for k in ks]
    ticks.sort(key=lambda kt: kt[1])
    period_err, missing = [], 0
    for (k0, t0), (k1, t1) in itertools.pairwise(ticks):
        step = k1 - k0
        if step <= 0:
            continue  # out of order on the bus: counted by the lateness below
        missing += step - 1
        period_err.append(((t1 - t0) / step - t_ns) / 1e6)
    offsets = [t - k * t_ns for k, t in ticks]
    base = min(offsets)
    late_ms = [(o - base) / 1e6 for o in offsets]
    misses = missing + sum(1 for x in late_ms if x > period_s * 1e3)
    abs_err = [abs(x) for x in period_err]
    return {
        "loaded": load,
        "seconds": seconds,
        "full_length": seconds >= FULL_S,
        "ticks": len(ticks),
        "period_error_p50_ms": percentile(abs_err, 0.5),
        "period_error_p99_ms": percentile(abs_err, 0.99),
        "period_error_max_ms": max(abs_err),
        "lateness_p99_ms": percentile(late_ms, 0.99),
        "lateness_max_ms": max(late_ms),
        "misses": misses,
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=FULL_S, help="seconds of the idle run")
    p.add_argument("--other-seconds", type=float, default=60.0, help="seconds of each other run")
    add_json_argument(p)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        idle = measure(args.seconds, False, Path(tmp))
        loaded = measure(args.other_seconds, True, Path(tmp))
        fifo = may_use_fifo()
        idle_rt = measure(args.other_seconds, False, Path(tmp), RT_PRIORITY) if fifo else None
        rt = measure(args.other_seconds, True, Path(tmp), RT_PRIORITY) if fifo else None
    runs = [("idle", idle), ("both cores loaded", loaded)]
    if idle_rt is not None and rt is not None:
        runs.append((f"idle, --rt-priority {RT_PRIORITY}", idle_rt))
        runs.append((f"loaded, --rt-priority {RT_PRIORITY}", rt))
    for name, f in runs:
        print(
            f"{name:<28} {f['ticks']:6d} ticks  period error p50 {f['period_error_p50_ms']:.3f} "
            f"p99 {f['period_error_p99_ms']:.3f} max {f['period_error_max_ms']:.3f} ms  "
            f"lateness max {f['lateness_max_ms']:.2f} ms  misses {f['misses']}"
        )
    short = "" if idle["full_length"] else f"over {args.seconds:g} s, not the full 300 s"
    budgets = [
        Budget("6a", "real time idle, period error p99", idle["period_error_p99_ms"],
               IDLE_P99_MS, "ms", "lower", note="the normal scheduler"),
        Budget("6a", "real time idle, period error p99",
               None if idle_rt is None else idle_rt["period_error_p99_ms"], IDLE_P99_MS, "ms",
               "lower", note=f"--rt-priority {RT_PRIORITY}"
               + ("" if idle_rt is not None else ": not permitted here")),
        Budget("6b", "real time, both cores loaded, period error p99",
               loaded["period_error_p99_ms"], LOADED_P99_MS, "ms", "lower",
               note="the normal scheduler"),
        Budget("6b", "real time, both cores loaded, period error p99",
               None if rt is None else rt["period_error_p99_ms"], LOADED_P99_MS, "ms", "lower",
               note=f"--rt-priority {RT_PRIORITY}"
               + ("" if rt is not None else ": not permitted here")),
        Budget("6c", "real time idle, missed deadlines", float(idle["misses"]), 0.0,
               "ticks", "lower", note=short),
    ]  # fmt: skip
    figures = {"idle": idle, "loaded": loaded, "idle_rt": idle_rt, "loaded_rt": rt}
    report("realtime", budgets, figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
