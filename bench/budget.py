"""What a benchmark reports against the performance issue's budgets (README, "Performance").

Not a benchmark itself: each ``bench/*.py`` that measures a budget builds :class:`Budget`
rows and calls :func:`report`, which prints them and, with ``--json PATH``, writes them
with the benchmark's other figures. ``bench/budgets.py`` (``make bench``) runs them all
and prints the one table. A budget is a figure and its limit, measured in the same run;
nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal


@dataclass(frozen=True)
class Budget:
    """One budget: ``value`` (in ``unit``) against ``limit``; ``better`` says which way."""

    number: str  # the budget's number in the issue / README ("1", "3a", ...)
    what: str
    value: float | None  # None: not measured (the note says why)
    limit: float
    unit: str
    better: Literal["higher", "lower"]
    note: str = ""

    @property
    def met(self) -> bool | None:
        if self.value is None:
            return None
        return self.value >= self.limit if self.better == "higher" else self.value <= self.limit

    @property
    def shortfall(self) -> str:
        """How far from the limit, as a factor ("" when met or not measured)."""
        if self.value is None or self.met:
            return ""
        if self.better == "higher":
            return f"{self.limit / self.value:.1f}x short" if self.value > 0 else "none"
        return f"{self.value / self.limit:.1f}x over" if self.limit > 0 else "over"

    def line(self) -> str:
        op = ">=" if self.better == "higher" else "<="
        value = "n/a" if self.value is None else f"{self.value:.4g}"
        status = {True: "met", False: "NOT MET", None: "not measured"}[self.met]
        extra = f" ({self.shortfall})" if self.shortfall else ""
        note = f"  [{self.note}]" if self.note else ""
        return (
            f"budget {self.number:>3}  {self.what}: {value} {self.unit} "
            f"(limit {op} {self.limit:g}) {status}{extra}{note}"
        )


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile (0..1) of ``values``: the nearest rank, no interpolation."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the figures here"
    )


def machine() -> dict[str, Any]:
    return {
        "cores": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "python": platform.python_version(),
        "host": platform.node(),
    }


def report(
    bench: str,
    budgets: Sequence[Budget],
    figures: Mapping[str, Any],
    json_path: Path | None,
) -> None:
    """Print each budget's line; write ``{"bench", "budgets", "figures", "machine"}`` to
    ``json_path`` when given."""
    for b in budgets:
        print(b.line())
    sys.stdout.flush()
    if json_path is None:
        return
    rows = [{**asdict(b), "met": b.met} for b in budgets]
    doc = {
        "bench": bench,
        "command": " ".join([".venv/bin/python", *sys.argv]),
        "budgets": rows,
        "figures": dict(figures),
        "machine": machine(),
    }
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
