"""The metrics a study can report per variant, and how each is read from a session.

Three families, all computed from the session's bus frames:

- the indicators of :mod:`loaderbus.study.indicators`, by their plain names
  (``productivity_tph``, ``control_effort``, ...), over the steady cycles;
- ``totals.NAME``: a field of ``summary.json``'s totals (:mod:`loaderbus.summary`), e.g.
  ``totals.tonnes_per_hour``;
- ``cycle.NAME``: a numeric per-cycle field of ``summary.json``, nested fields joined with
  dots (``cycle.reversing_point.x_m``, ``cycle.arrival.bucket_height_m``), averaged over
  the steady cycles;
- ``session.NAME``: how the session ran (``sim_time_s``, ``cycles_completed``, ``ticks``,
  ``frames``).

The ``totals.`` and ``cycle.`` names are read from the summary's own dataclasses, so a
field added to ``summary.json`` (say a per-cycle ``spilled_kg``) is a metric at once.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from dbc.errors import BadInput
from loaderbus import summary as summary_mod
from loaderbus.study import indicators

SESSION = ("sim_time_s", "cycles_completed", "ticks", "frames")

#: Reported when a study names no metrics.
DEFAULT: tuple[str, ...] = (
    "productivity_tph",
    "efficiency_tpl",
    "cycle_time_s",
    "payload_t",
    "control_effort",
    "lever_actions",
    "lever_reversals",
    "direction_changes",
    "full_throttle_share",
    "wait_5a_s",
    "harmony_straightness",
    "path_length_m",
    "spill_kg",
    "totals.tonnes_per_hour",
    "totals.tonnes_per_litre",
)

#: Per-cycle fields that are not figures.
_NOT_FIGURES = frozenset({"index", "completed", "phases", "start_s"})


def _fields(cls: type, prefix: str) -> list[str]:
    """Dotted names of the numeric fields of a dataclass, nested dataclasses expanded."""
    out: list[str] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in _NOT_FIGURES:
            continue
        hint = hints[f.name]
        args = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            out += _fields(inner[0], f"{prefix}{f.name}.")  # type: ignore[arg-type]
        elif len(inner) == 1 and inner[0] in (int, float, bool):
            out.append(f"{prefix}{f.name}")
    return out


def catalogue() -> list[str]:
    """Every metric name a study may ask for."""
    return [
        *indicators.NAMES,
        *_fields(summary_mod.Totals, "totals."),
        *_fields(summary_mod.CycleSummary, "cycle."),
        *(f"session.{n}" for n in SESSION),
    ]


def check(names: Iterable[str], where: str) -> None:
    known = set(catalogue())
    bad = [n for n in names if n not in known]
    if bad:
        raise BadInput(f"{where}: unknown metric(s) {bad}; known: {', '.join(catalogue())}")


def _flat(node: Mapping[str, Any], prefix: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in node.items():
        if k in _NOT_FIGURES:
            continue
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, bool | int | float):
            out[f"{prefix}{k}"] = float(v)
    return out


def _cycle_means(
    cycles: Sequence[Mapping[str, Any]], steady: Sequence[int], names: Iterable[str]
) -> dict[str, float]:
    flats = [_flat(cycles[i], "cycle.") for i in steady if i < len(cycles)]
    out = {}
    for name in names:
        vals = [f[name] for f in flats if name in f and not math.isnan(f[name])]
        out[name] = sum(vals) / len(vals) if vals else math.nan
    return out


def values(
    summary: Mapping[str, Any], ind: indicators.Indicators, session: Mapping[str, float]
) -> dict[str, float]:
    """Every metric of the catalogue for one session (NaN where undefined): the summary
    as ``summary.json`` has it, the indicators, and the session's own figures."""
    out: dict[str, float] = dict(ind.values())
    out.update(_flat(summary.get("totals", {}), "totals."))
    names = [n for n in catalogue() if n.startswith("cycle.")]
    out.update(_cycle_means(summary.get("cycles", []), ind.steady, names))
    for name in SESSION:
        out[f"session.{name}"] = float(session.get(name, math.nan))
    return out
