"""Which parameter moves each KPI most, from the study's own sample (no extra runs).

For a parameter X and a KPI Y over the variants that succeeded, the variants are grouped
by X: by its distinct values when it has at most :data:`MAX_LEVELS` of them (a grid, a
list), else into equally filled quantile bins (an LHS or Sobol' sample; about √n bins).
Then

- ``swing`` = the largest minus the smallest group mean of Y (KPI units): the length of
  the parameter's bar in the tornado chart;
- ``s1`` = Var(E[Y | X]) / Var(Y), the share of Y's variance explained by X alone: the
  first-order Sobol' index, estimated from given data by the correlation ratio
  (exact for the main effects of a full grid; for a sample the binning's estimate, which
  is biased upward by about (bins - 1) / n, so small values are noise).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MAX_LEVELS = 10


@dataclass(frozen=True)
class Effect:
    parameter: str
    metric: str
    swing: float
    s1: float
    groups: int


def _groups(x: Sequence[Any]) -> np.ndarray:
    """A group number per sample (see the module docstring)."""
    distinct = sorted(set(map(repr, x)))
    if len(distinct) <= MAX_LEVELS or not all(isinstance(v, int | float) for v in x):
        index = {d: i for i, d in enumerate(distinct)}
        return np.array([index[repr(v)] for v in x])
    n = len(x)
    bins = max(2, min(MAX_LEVELS, round(math.sqrt(n))))
    order = np.argsort(np.asarray(x, dtype=float), kind="stable")
    out = np.empty(n, dtype=int)
    out[order] = np.arange(n) * bins // n
    return out


def effect(parameter: str, metric: str, x: Sequence[Any], y: Sequence[float]) -> Effect:
    """The swing and first-order index of ``metric`` over ``parameter`` (NaN y skipped)."""
    pairs = [(a, float(b)) for a, b in zip(x, y, strict=True) if not math.isnan(float(b))]
    if len(pairs) < 2:
        return Effect(parameter, metric, math.nan, math.nan, 0)
    xs = [a for a, _ in pairs]
    ys = np.array([b for _, b in pairs])
    g = _groups(xs)
    levels = np.unique(g)
    means = np.array([ys[g == k].mean() for k in levels])
    counts = np.array([np.count_nonzero(g == k) for k in levels])
    total = float(((ys - ys.mean()) ** 2).sum())
    between = float((counts * (means - ys.mean()) ** 2).sum())
    s1 = between / total if total > 0 else 0.0
    return Effect(parameter, metric, float(means.max() - means.min()), s1, int(levels.size))


def effects(
    rows: Sequence[Mapping[str, Any]], parameters: Sequence[str], metrics: Sequence[str]
) -> list[Effect]:
    """Every (parameter, metric) effect over the rows; largest swing first per metric."""
    out: list[Effect] = []
    for m in metrics:
        per = [effect(p, m, [r[p] for r in rows], [r[m] for r in rows]) for p in parameters]
        out += sorted(per, key=lambda e: -np.nan_to_num(e.swing, nan=-1.0))
    return out
