"""Speed of the plant physics alone: simulated seconds per wall-clock second (budget 1).

Runs three manoeuvres at the workplace (digging into the pile with lift and tilt,
reversing from the pile with lift and steering, lifting at a standstill) and one on open
ground, each for ``--seconds`` simulated seconds in ticks of the bus period (as the plant
ECU steps), and prints the real-time factor and the time per internal step. Budget 1
is the slowest of the workplace cases: at least 200x real time. A digging case starts
again from the workplace's start (a fresh machine, built outside the timing) every
6 simulated seconds, so it keeps digging instead of standing full.

    .venv/bin/python bench/plant_step.py [--seconds 60] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from budget import Budget, add_json_argument, report

from dbc.contract import tick_period_s
from dbc.vectors import Controls
from dbc.workplace import load_workplace
from plant_ecu.loader import WheelLoader
from plant_ecu.params import load_machine_params

BUDGET_X = 200.0  # x real time, the slowest workplace manoeuvre
DIG_RESTART_S = 6.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per case")
    add_json_argument(p)
    return p


CASES: dict[str, tuple[dict[str, float], Controls, bool]] = {
    # name: (placement, controls, at the workplace)
    "digging (into the pile, lift and tilt)": (
        {},
        Controls(throttle=0.7, direction=1, lift=0.15, tilt=0.3),
        True,
    ),
    "reversing from the pile (lift, steer)": (
        {},
        Controls(throttle=0.8, direction=-1, lift=0.7, steering=0.2),
        True,
    ),
    "lifting at a standstill (brake on)": (
        {},
        Controls(throttle=1.0, brake=1.0, lift=1.0),
        True,
    ),
    "open ground (reverse, lift, steer)": (
        dict(x=200.0, z=200.0),
        Controls(throttle=1.0, direction=-1, lift=1.0, steering=0.3),
        False,
    ),
}


def run_case(pose: dict[str, float], controls: Controls, seconds: float, restart_s: float) -> float:
    """Wall seconds for ``seconds`` simulated, a fresh machine every ``restart_s``."""
    machine, workplace = load_machine_params(), load_workplace()
    tick = tick_period_s()
    per_machine = max(1, round(restart_s / tick))
    left = round(seconds / tick)
    wall = 0.0
    while left > 0:
        wl = WheelLoader(machine, workplace)
        if pose:
            wl.place(**pose)
        n = min(left, per_machine)
        t0 = time.perf_counter()
        for _ in range(n):
            wl.step(controls, tick)
        wall += time.perf_counter() - t0
        left -= n
    return wall


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    dt = WheelLoader(load_machine_params(), load_workplace()).dt
    figures: dict[str, dict[str, float]] = {}
    workplace: list[float] = []
    for name, (pose, controls, at_workplace) in CASES.items():
        restart = DIG_RESTART_S if name.startswith("digging") else args.seconds
        wall = run_case(pose, controls, args.seconds, restart)
        factor = args.seconds / wall
        us = wall / round(args.seconds / dt) * 1e6
        figures[name] = {"x_real_time": factor, "us_per_step": us, "dt_ms": dt * 1e3}
        if at_workplace:
            workplace.append(factor)
        print(f"{name:<42} dt={dt * 1e3:.1f} ms  {factor:6.1f}x real time  {us:5.1f} us/step")
    budgets = [
        Budget(
            "1",
            "plant model alone, slowest workplace manoeuvre",
            min(workplace),
            BUDGET_X,
            "x real time",
            "higher",
        )
    ]
    report("plant_step", budgets, figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
