"""Bus-less and in-process co-simulation speed, and the cost of each side's tick
(budgets 2 and 3).

One full loading cycle of the default machine and workplace, three times:

1. bus-less (:func:`loaderbus.cosim.run_cosim`, the studies' path): simulated seconds
   per wall second; budget 3a: at least 150x;
2. in-process over python-can's ``virtual`` bus (:func:`loaderbus.session.run_session`,
   both runners in one process); budget 3b: at least 100x;
3. bus-less again with each side's work timed per tick: the operator's decision
   (``OperatorModel.step``, budget 2: at most 50 us per tick, mean; p99 printed), the
   operator application's whole tick (decoding and encoding included), and the plant's.

    .venv/bin/python bench/cosim_speed.py [--cycles 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from budget import Budget, add_json_argument, percentile, report

from loaderbus import scenario
from loaderbus.cosim import CoSimulation, run_cosim
from loaderbus.session import run_session

BUSLESS_X, VIRTUAL_X, DECISION_US = 150.0, 100.0, 50.0


def _timed(fn: Callable[..., Any], into: list[float]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        into.append(time.perf_counter() - t0)
        return out

    return wrapper


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=1, help="loading cycles per run")
    p.add_argument("--max-sim-s", type=float, default=600.0, help="stop a run here")
    add_json_argument(p)
    args = p.parse_args(argv)
    cfg = scenario.defaults()
    common = dict(cycles=args.cycles, max_sim_time_s=args.max_sim_s)

    busless = run_cosim(cfg.plant, cfg.operator, cfg.workplace, **common)
    virtual = run_session(cfg.plant, cfg.operator, cfg.workplace, **common)

    sim = CoSimulation(cfg.plant, cfg.operator, cfg.workplace, cycles=args.cycles)
    decision: list[float] = []
    operator_tick: list[float] = []
    plant_tick: list[float] = []
    model = sim.operator_app.model
    model.step = _timed(model.step, decision)  # type: ignore[method-assign]
    sim.operator_app.tick = _timed(sim.operator_app.tick, operator_tick)  # type: ignore[method-assign]
    sim.plant_app.tick = _timed(sim.plant_app.tick, plant_tick)  # type: ignore[method-assign]
    timed = sim.run(args.max_sim_s)

    figures: dict[str, Any] = {}
    for name, r in (("bus-less", busless), ("in-process virtual bus", virtual)):
        factor = r.sim_time_s / r.wall_time_s
        figures[name] = {
            "sim_s": r.sim_time_s,
            "wall_s": r.wall_time_s,
            "x_real_time": factor,
            "frames": len(r.frames),
            "status": str(r.status),
        }
        print(
            f"{name:<24} {r.sim_time_s:6.1f} s simulated in {r.wall_time_s:6.2f} s "
            f"= {factor:6.1f}x real time ({len(r.frames)} frames)"
        )
    for name, xs in (
        ("operator decision (OperatorModel.step)", decision),
        ("operator application tick", operator_tick),
        ("plant application tick", plant_tick),
    ):
        us = [x * 1e6 for x in xs]
        figures[name] = {
            "ticks": len(us),
            "mean_us": statistics.fmean(us),
            "p50_us": percentile(us, 0.5),
            "p99_us": percentile(us, 0.99),
            "max_us": max(us),
        }
        f = figures[name]
        print(
            f"{name:<40} {len(us):6d} ticks  mean {f['mean_us']:7.1f} us  "
            f"p50 {f['p50_us']:7.1f}  p99 {f['p99_us']:7.1f}  max {f['max_us']:8.1f}"
        )
    figures["timed run"] = {"sim_s": timed.sim_time_s, "wall_s": timed.wall_time_s}
    dec = figures["operator decision (OperatorModel.step)"]
    budgets = [
        Budget(
            "2",
            "operator decision step, mean per tick",
            dec["mean_us"],
            DECISION_US,
            "us",
            "lower",
            note=f"p99 {dec['p99_us']:.0f} us",
        ),
        Budget(
            "3a",
            "bus-less co-simulation, full loading cycle",
            figures["bus-less"]["x_real_time"],
            BUSLESS_X,
            "x real time",
            "higher",
        ),
        Budget(
            "3b",
            "in-process over the virtual bus, full loading cycle",
            figures["in-process virtual bus"]["x_real_time"],
            VIRTUAL_X,
            "x real time",
            "higher",
        ),
    ]
    report("cosim_speed", budgets, figures, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
