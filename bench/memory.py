"""Resident memory of both ECUs over a long simulated session (budget 9).

``plant-ecu`` and ``operator-ecu`` run as separate processes in lock-step over a broker
this benchmark starts, for ``--sim-s`` simulated seconds (default one hour; the operator
loads until the receiver, the largest the workplace takes, is full: about 45 minutes),
while this process samples each one's resident memory (VmRSS from
/proc) every ``--every`` wall seconds. Prints start, peak and end per ECU, and the growth
from the end of the first tenth of the session (imports, caches and the allocator's
first arenas are settled by then) to the end.

Budget 9: no growth; counted as at most 1 MiB, the allocator's granularity.

    .venv/bin/python bench/memory.py [--sim-s 3600] [--every 0.5] [--json PATH]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
from budget import Budget, add_json_argument, report

from bus.transports.broker import BrokerProcess
from dbc import contract

GROWTH_MIB = 1.0
#: the largest receiver the workplace takes (500 t, 20 passes): about 70 cycles, 45 minutes
LONG_SITE = ("--set", "receiver.capacity=500000", "--set", "receiver.passes=20")


class SimClock(can.Listener):
    """The simulated time of the last SIM_TICK seen on the bus."""

    def __init__(self, sock: Path) -> None:
        self.db = contract.load_database()
        self.msg = self.db.get_message_by_name(contract.SIM_TICK)
        self.sim_s = 0.0
        self.bus = can.Bus(interface="loaderbus", channel=str(sock))
        self.notifier = can.Notifier(self.bus, [self], timeout=0.1)

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.msg.frame_id:
            self.sim_s = float(self.msg.decode(msg.data)["SimTime"])

    def __enter__(self) -> SimClock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.notifier.stop()
        self.bus.shutdown()


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim-s", type=float, default=3600.0, help="simulated seconds")
    p.add_argument("--every", type=float, default=0.5, help="wall seconds between samples")
    add_json_argument(p)
    args = p.parse_args(argv)
    py = sys.executable
    samples: dict[str, list[tuple[float, int]]] = {"plant-ecu": [], "operator-ecu": []}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sock = tmp / "memory.sock"
        common = ["-i", "loaderbus", "-c", str(sock), "--schedule", "lockstep", *LONG_SITE]
        with BrokerProcess(sock), open(tmp / "ecus.log", "w") as log, SimClock(sock) as clock:
            ready = tmp / "operator.ready"
            procs = {
                "operator-ecu": subprocess.Popen(
                    [py, "-m", "loaderbus.operator_cli", *common, "--ready-file", str(ready)],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
                )
            }  # fmt: skip
            try:
                end = time.monotonic() + 30
                while not ready.exists():
                    if procs["operator-ecu"].poll() is not None or time.monotonic() > end:
                        raise RuntimeError("operator-ecu did not start")
                    time.sleep(0.02)
                procs["plant-ecu"] = subprocess.Popen(
                    [py, "-m", "loaderbus.plant_cli", *common, "--duration", str(args.sim_s),
                     "--ready-file", str(tmp / "plant.ready")],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
                )  # fmt: skip
                while not (tmp / "plant.ready").exists():
                    if procs["plant-ecu"].poll() is not None or time.monotonic() > end + 30:
                        raise RuntimeError("plant-ecu did not start")
                    time.sleep(0.02)
                t0 = time.monotonic()
                while all(proc.poll() is None for proc in procs.values()):
                    for name, proc in procs.items():
                        kib = rss_kib(proc.pid)
                        if kib is not None:
                            samples[name].append((time.monotonic() - t0, kib))
                    time.sleep(args.every)
                wall = time.monotonic() - t0
                codes = {name: proc.poll() for name, proc in procs.items()}
                if any(code not in (None, 0) for code in codes.values()):
                    tail = (tmp / "ecus.log").read_text()[-2000:]
                    raise RuntimeError(f"an ECU failed ({codes}):\n{tail}")
                # the operator ends the session when the receiver is full (FINISHED)
                sim_s = clock.sim_s
            finally:
                for proc in procs.values():
                    if proc.poll() is None:
                        proc.terminate()
                for proc in procs.values():
                    try:
                        proc.wait(10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
    figures: dict[str, Any] = {"sim_s": sim_s, "asked_sim_s": args.sim_s, "wall_s": wall}
    budgets = []
    for name, xs in samples.items():
        if len(xs) < 10:
            raise RuntimeError(f"only {len(xs)} memory samples of {name}")
        settled = next(kib for t, kib in xs if t >= 0.1 * wall)
        f = {
            "start_mib": xs[0][1] / 1024,
            "settled_mib": settled / 1024,
            "peak_mib": max(k for _, k in xs) / 1024,
            "end_mib": xs[-1][1] / 1024,
            "growth_mib": (xs[-1][1] - settled) / 1024,
            "samples": len(xs),
        }
        figures[name] = f
        print(
            f"{name:<13} RSS start {f['start_mib']:.1f} MiB, after a tenth {f['settled_mib']:.1f}, "
            f"peak {f['peak_mib']:.1f}, end {f['end_mib']:.1f}: growth {f['growth_mib']:+.2f} MiB"
        )
        budgets.append(
            Budget("9", f"{name} resident memory growth over {sim_s:.0f} simulated s",
                   f["growth_mib"], GROWTH_MIB, "MiB", "lower",
                   note=f"start {f['start_mib']:.0f}, peak {f['peak_mib']:.0f}, "
                   f"end {f['end_mib']:.0f} MiB")
        )  # fmt: skip
    print(f"{sim_s:.0f} s simulated (of {args.sim_s:g} asked) in {wall:.1f} s wall")
    report("memory", budgets, figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
