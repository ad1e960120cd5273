"""A wider sweep over the envelope (README, "The envelope"): one bus-less session per point,
each cycle judged against points 1-5 from its frames; prints a table. Not a test.

    .venv/bin/python bench/envelope.py            # the corners and centre, 1 cycle each
    .venv/bin/python bench/envelope.py --cycles 3 # with returns and steady figures
    .venv/bin/python bench/envelope.py --random 40 --seed 1 --cycles 2
                                                  # points drawn inside the whole envelope
    .venv/bin/python bench/envelope.py --random 40 --set return.look_ahead=4
                                                  # the same with a parameter changed
    .venv/bin/python bench/envelope.py --random 40 --seeds 1-5 --cycles 2
                                                  # five draws and their total
    .venv/bin/python bench/envelope.py --random 30 --seeds 101-102 --cycles 6 \
        --a 4-5.5 --b 7-8.5                       # the tight corner: bank and truck close

A change to the operator moves single points both ways (at the edges of the envelope
the cycle is sensitive to a few centimetres at the reversing point): judge it on the
total over several seeds, not on one draw.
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


#: The envelope's bank distance a and receiver position b, m (README, "The envelope").
A_RANGE = (4.0, 16.0)
B_RANGE = (7.0, 18.0)


def random_point(
    rng: random.Random,
    a_range: tuple[float, float] = A_RANGE,
    b_range: tuple[float, float] = B_RANGE,
) -> list[str]:
    """A point drawn uniformly inside the envelope of the README (issue 10), with a and
    b inside ``a_range`` and ``b_range`` (by default the envelope's)."""
    art = round(rng.uniform(30.0, 40.0), 1)
    return [
        f"layout.a={rng.uniform(*a_range):.2f}",
        f"layout.b={rng.uniform(*b_range):.2f}",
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
    ap.add_argument(
        "--seeds",
        type=seed_list,
        metavar="A-B|A,B,...",
        help="with --random: one draw per seed (overrides --seed); prints each seed's count "
        "and the total",
    )
    ap.add_argument(
        "--a",
        type=span,
        default=A_RANGE,
        metavar="LO-HI",
        help="with --random: draw a inside LO-HI m (within 4-16; default the envelope's)",
    )
    ap.add_argument(
        "--b",
        type=span,
        default=B_RANGE,
        metavar="LO-HI",
        help="with --random: draw b inside LO-HI m (within 7-18; e.g. --a 4-5.5 --b 7-8.5 "
        "for the corner where the bank and the receiver are closest)",
    )
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="a parameter for every point, after the point's own (repeatable): to sweep one",
    )
    args = ap.parse_args()
    if args.seeds and not args.random:
        ap.error("--seeds needs --random N")
    for name, (lo, hi), (env_lo, env_hi) in (("a", args.a, A_RANGE), ("b", args.b, B_RANGE)):
        if not env_lo <= lo <= hi <= env_hi:
            ap.error(f"--{name} {lo:g}-{hi:g} is not inside the envelope's {env_lo:g}-{env_hi:g}")
    seeds = args.seeds or [args.seed]
    counts = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for seed in seeds:
            points = [[*p, *args.set] for p in draw(args.random, seed, args.a, args.b)]
            n_ok = 0
            for misses, row in pool.map(judge, points, [args.cycles] * len(points)):
                n_ok += not misses
                print(row, flush=True)
            counts.append(n_ok)
            label = f" (seed {seed})" if args.seeds else ""
            print(f"{n_ok} of {len(points)} points meet points 1-5{label}", flush=True)
    if args.seeds:
        per = ", ".join(f"{s}: {n}" for s, n in zip(seeds, counts, strict=True))
        print(f"total {sum(counts)} of {len(seeds) * args.random} over seeds {per}")


def draw(
    random_points: int,
    seed: int,
    a_range: tuple[float, float] = A_RANGE,
    b_range: tuple[float, float] = B_RANGE,
) -> list[list[str]]:
    """The points of one run: ``random_points`` drawn with ``seed`` (a and b inside their
    ranges), or (0) the grid of :data:`AXES`."""
    if random_points:
        rng = random.Random(seed)
        return [random_point(rng, a_range, b_range) for _ in range(random_points)]
    keys = list(AXES)
    return [
        [f"{k}={v}" for k, v in zip(keys, values, strict=True)]
        for values in itertools.product(*AXES.values())
    ]


def seed_list(text: str) -> list[int]:
    """``1-5`` -> [1, 2, 3, 4, 5]; ``1,3,7`` -> [1, 3, 7]."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            if hi < lo:
                raise ValueError
            return list(range(lo, hi + 1))
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: seeds as A-B or A,B,...") from None


def span(text: str) -> tuple[float, float]:
    """``4-5.5`` -> (4.0, 5.5)."""
    try:
        lo, hi = (float(v) for v in text.split("-", 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a range as LO-HI, in m") from None
    if not lo <= hi:
        raise argparse.ArgumentTypeError(f"{text!r}: LO above HI")
    return lo, hi


if __name__ == "__main__":
    main()
