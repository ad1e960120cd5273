"""Study throughput: single-cycle variants per minute on this machine, and the share of a
core each variant's session uses.

Runs a grid of ``--variants`` single-cycle variants (receiver position x lift speed, the
default bus-less runner) on the local process pool with ``--jobs`` workers (default: one
per core), then reports:

- variants per minute over the whole study (wall clock, including the workers' start);
- per variant: wall time, CPU time of the worker process, and CPU / wall = the share of
  a core its session used (below 1 where the machine is shared or the worker waits);
- the sessions' simulated seconds per wall second.

Budget 5: at least 200 variants per minute.

Usage: ``.venv/bin/python bench/study.py [--variants 12] [--jobs N] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path

from budget import Budget, add_json_argument, report

from loaderbus.study import driver, spec
from loaderbus.study.executors import PoolExecutor

VARIANTS_PER_MIN = 200.0  # budget 5


def grid(n: int) -> str:
    bs = [8.0 + 8.0 * i / max(n - 1, 1) for i in range(n)]
    return f"""
[study]
name = "bench"
cycles = 1
metrics = ["productivity_tph", "efficiency_tpl", "session.sim_time_s"]
[vary]
"layout.b" = {[round(b, 3) for b in bs]}
"""


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", type=int, default=12)
    p.add_argument("--jobs", type=int, default=None)
    add_json_argument(p)
    args = p.parse_args(argv)
    study = spec.parse(tomllib.loads(grid(args.variants)), source="bench", default_name="bench")
    pool = PoolExecutor(args.jobs)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        outcome = driver.run_study(
            study, driver.Options(out_dir=Path(tmp) / "bench", quiet=True, figures=False), pool
        )
        wall = time.perf_counter() - t0
    res = [outcome.results[v.key] for v in outcome.variants]
    ok = [r for r in res if r["status"] == "ok"]
    shares = [r["cpu_s"] / r["wall_s"] for r in ok if r["wall_s"] > 0]
    out = {
        "variants": len(res),
        "ok": len(ok),
        "workers": pool.workers,
        "cores": os.cpu_count(),
        "wall_s": wall,
        "variants_per_min": 60.0 * len(res) / wall,
        "variant_wall_s_median": statistics.median(r["wall_s"] for r in ok) if ok else None,
        "variant_cpu_s_median": statistics.median(r["cpu_s"] for r in ok) if ok else None,
        "core_share_median": statistics.median(shares) if shares else None,
        "core_share_min": min(shares) if shares else None,
        "sim_s_per_wall_s_median": statistics.median(
            r["sim_time_s"] / r["wall_s"] for r in ok if r["wall_s"] > 0
        )
        if ok
        else None,
        "load_average_1min": os.getloadavg()[0],
    }
    print(
        f"{len(res)} single-cycle variants ({len(ok)} ok) on {pool.workers} workers, "
        f"{os.cpu_count()} cores: {wall:.1f} s, {out['variants_per_min']:.1f} variants/min"
    )
    print(
        f"per variant (median): wall {out['variant_wall_s_median']:.2f} s, "
        f"cpu {out['variant_cpu_s_median']:.2f} s, "
        f"share of a core {out['core_share_median']:.2f} (min {out['core_share_min']:.2f}), "
        f"{out['sim_s_per_wall_s_median']:.1f} x real time; "
        f"load average {out['load_average_1min']:.1f}"
    )
    budgets = [
        Budget("5", "study, single-cycle variants per minute", out["variants_per_min"],
               VARIANTS_PER_MIN, "variants/min", "higher",
               note=f"{pool.workers} workers on {os.cpu_count()} cores"),
    ]  # fmt: skip
    report("study", budgets, out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
