"""Cost of one FMU step against the direct call, per tick of a loading cycle.

Runs the first ``--ticks`` ticks of the default cycle twice: with the models called
directly (``OperatorModel.step``, ``WheelLoader.step``) and with our two FMUs in fmpy
(set inputs, doStep, get outputs through fmpy's FMI 2.0 API; the FMUs exported first into
a temporary folder). Prints microseconds per step for each side (the fastest of
``--repeat`` runs) and the FMU overhead.
Usage: ``.venv/bin/python bench/fmu_step.py [--ticks 1000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from dbc.contract import tick_period_s
from dbc.workplace import Workplace, load_values
from loaderbus.fmu import export
from loaderbus.fmu.loop import FmuLoop
from operator_ecu.model import OperatorModel
from operator_ecu.params import load_operator
from plant_ecu.loader import WheelLoader
from plant_ecu.params import load_machine, machine_params


def direct(ticks: int) -> tuple[float, float]:
    """Seconds in OperatorModel.step and in WheelLoader.step (+ state()) over ``ticks``."""
    site = Workplace.from_values(load_values())
    loader = WheelLoader(machine_params(load_machine()), site)
    model = OperatorModel(load_operator(), site)
    period = tick_period_s()
    t_op = t_plant = 0.0
    for k in range(ticks):
        state = loader.state()
        t0 = time.perf_counter()
        controls = model.step(k * period, state)
        t1 = time.perf_counter()
        loader.step(controls, period)
        state = loader.state()
        t2 = time.perf_counter()
        t_op += t1 - t0
        t_plant += t2 - t1
    return t_op, t_plant


def through_fmus(ticks: int, folder: Path) -> tuple[float, float, float, float]:
    """Seconds in the operator FMU (set, doStep, get), the plant FMU, and in each one's
    doStep alone."""
    site = load_values()
    op = export.export("operator", folder / "operator.fmu", load_operator(), site).path
    plant = export.export("plant", folder / "plant.fmu", load_machine(), site).path
    period = tick_period_s()
    t_op = t_plant = do_op = do_plant = 0.0
    with FmuLoop(op, plant) as loop:
        for k in range(ticks):
            t = k * period
            state = loop.plant_state.get()
            t0 = time.perf_counter()
            loop.operator_state.set(state)
            t1 = time.perf_counter()
            loop.operator.do_step(t, period)
            t2 = time.perf_counter()
            controls = loop.operator_controls.get()
            t3 = time.perf_counter()
            loop.plant_controls.set(controls)
            t4 = time.perf_counter()
            loop.plant.do_step(t, period)
            t5 = time.perf_counter()
            loop.plant_state.get()
            t6 = time.perf_counter()
            t_op += t3 - t0
            t_plant += t6 - t3
            do_op += t2 - t1
            do_plant += t5 - t4
    return t_op, t_plant, do_op, do_plant


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--ticks", type=int, default=1000, help="ticks of the cycle (default 1000)")
    p.add_argument("--repeat", type=int, default=3, help="runs per side, the fastest counts")
    args = p.parse_args(argv)
    n = args.ticks
    runs = [direct(n) for _ in range(args.repeat)]
    d_op, d_plant = min(r[0] for r in runs), min(r[1] for r in runs)
    with tempfile.TemporaryDirectory() as tmp:
        fruns = [through_fmus(n, Path(tmp)) for _ in range(args.repeat)]
    f_op, f_plant, do_op, do_plant = (min(r[i] for r in fruns) for i in range(4))
    us = 1e6 / n
    print(f"{n} ticks of the default loading cycle, microseconds per step")
    head = ("", "direct", "FMU", "overhead", "doStep")
    print(f"{head[0]:26s}{head[1]:>9s}{head[2]:>9s}{head[3]:>10s}{head[4]:>9s}")
    rows = (
        ("operator (20 in, 10 out)", d_op, f_op, do_op),
        ("plant (8 in, 20 out)", d_plant, f_plant, do_plant),
    )
    for name, d, f, do in rows:
        print(f"{name:26s}{d * us:9.1f}{f * us:9.1f}{(f - d) * us:10.1f}{do * us:9.1f}")
    print("FMU = set inputs + doStep + get outputs through fmpy; doStep = that call alone")
    return 0


if __name__ == "__main__":
    sys.exit(main())
