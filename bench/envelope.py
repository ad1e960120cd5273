"""A wider sweep over the envelope (README, "The envelope"): one bus-less session per point,
each cycle judged against points 1-5 from its frames; prints a table. Not a test.

    .venv/bin/python bench/envelope.py            # the corners and centre, 1 cycle each
    .venv/bin/python bench/envelope.py --cycles 3 # with returns and steady figures
    .venv/bin/python bench/envelope.py --random 40 --seed 1 --cycles 2
                                                  # points drawn inside the whole envelope
    .venv/bin/python bench/envelope.py --random 40 --set return.look_ahead=4
                                                  # the same with a parameter changed
"""

from __future__ import annotations

import argparse
import itertools
import os
import random
import time
from concurrent.futures import ProcessPoolExecutor

from loaderbus.envelope import check_cycle, run_point

AXES = {
    "layout.a": (4.0, 10.0, 16.0),
    "layout.b": (7.0, 12.5, 18.0),
    "lift_control.scale": (0.35, 1.0),
    "style.mode": ("rough", "smooth"),
}


def random_point(rng: random.Random) -> list[str]:
    """A point drawn uniformly inside the envelope of the README (issue 10)."""
    art = round(rng.uniform(30.0, 40.0), 1)
    return [
        f"layout.a={rng.uniform(4.0, 16.0):.2f}",
        f"layout.b={rng.uniform(7.0, 18.0):.2f}",
        f"lift_control.scale={rng.uniform(0.35, 1.0):.3f}",
        f"engine.torque_scale={rng.uniform(0.7, 1.0):.3f}",
        f"chassis.articulation_max={art}",
        f"knowledge.max_articulation={art}",
        f"receiver.height={rng.uniform(2.5, 2.98):.2f}",
        f"style.mode={rng.choice(['rough', 'smooth'])}",
        f"style.reaction_time={rng.uniform(0.15, 0.4):.3f}",
        f"pile.density={rng.uniform(1500.0, 2600.0):.0f}",
    ]


def judge(sets: list[str], cycles: int) -> tuple[list[str], str]:
    """(the point, its table row)."""
    t0 = time.perf_counter()
    summary, cfg = run_point(sets, cycles=cycles)
    misses: list[str] = []
    for i, c in enumerate(summary.cycles):
        misses += [f"c{i + 1} {m}" for m in check_cycle(c, cfg, last=i == len(summary.cycles) - 1)]
    if summary.end.reason != "finished":
        misses.append(f"ended: {summary.end.reason}")
    c0 = summary.cycles[0] if summary.cycles else None
    lph = 3600.0 * c0.fuel_l / c0.duration_s if c0 and c0.duration_s else 0.0
    row = (
        f"{' '.join(sets)}\n    {'yes' if not misses else 'no':>3} "
        f"{c0.duration_s if c0 else 0:6.1f} s {c0.payload_t if c0 else 0:5.2f} t {lph:5.1f} L/h  "
        f"{'; '.join(misses)}  ({time.perf_counter() - t0:.0f} s)"
    )
    return misses, row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cycles", type=int, default=1)
    ap.add_argument("--random", type=int, default=0, metavar="N", help="N random points")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="a parameter for every point, after the point's own (repeatable): to sweep one",
    )
    args = ap.parse_args()
    if args.random:
        rng = random.Random(args.seed)
        points = [random_point(rng) for _ in range(args.random)]
    else:
        keys = list(AXES)
        points = [
            [f"{k}={v}" for k, v in zip(keys, values, strict=True)]
            for values in itertools.product(*AXES.values())
        ]
    points = [[*p, *args.set] for p in points]
    n_ok = 0
    with ProcessPoolExecutor(args.jobs) as pool:
        for misses, row in pool.map(judge, points, [args.cycles] * len(points)):
            n_ok += not misses
            print(row, flush=True)
    print(f"{n_ok} of {len(points)} points meet points 1-5")


if __name__ == "__main__":
    main()
