"""A wider sweep over the envelope (README, "The envelope"): one bus-less session per point,
each cycle judged against points 1-5 from its frames; prints a table. Not a test.

    .venv/bin/python bench/envelope.py            # the corners and centre, 1 cycle each
    .venv/bin/python bench/envelope.py --cycles 3 # with returns and steady figures
"""

from __future__ import annotations

import argparse
import itertools
import time

from loaderbus.envelope import check_cycle, run_point

AXES = {
    "layout.a": (4.0, 10.0, 16.0),
    "layout.b": (7.0, 12.5, 18.0),
    "lift_control.scale": (0.35, 1.0),
    "style.mode": ("rough", "smooth"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cycles", type=int, default=1)
    args = ap.parse_args()
    keys = list(AXES)
    print(f"{'point':58s} {'ok':>3} {'cyc s':>6} {'t':>5} {'L/h':>5}  misses")
    n_ok = n = 0
    for values in itertools.product(*AXES.values()):
        sets = [f"{k}={v}" for k, v in zip(keys, values, strict=True)]
        t0 = time.perf_counter()
        summary, cfg = run_point(sets, cycles=args.cycles)
        misses: list[str] = []
        for i, c in enumerate(summary.cycles):
            misses += check_cycle(c, cfg, last=i == len(summary.cycles) - 1)
        if summary.end.reason != "finished":
            misses.append(f"ended: {summary.end.reason}")
        c0 = summary.cycles[0] if summary.cycles else None
        lph = 3600.0 * c0.fuel_l / c0.duration_s if c0 and c0.duration_s else 0.0
        n += 1
        n_ok += not misses
        print(
            f"{' '.join(sets):58s} {'yes' if not misses else 'no':>3} "
            f"{c0.duration_s if c0 else 0:6.1f} {c0.payload_t if c0 else 0:5.2f} {lph:5.1f}  "
            f"{'; '.join(misses)[:120]}  ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    print(f"{n_ok} of {n} points meet points 1-5")


if __name__ == "__main__":
    main()
