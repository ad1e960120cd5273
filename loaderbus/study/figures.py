"""A study's figures (PNG, matplotlib Agg), from its table and, for overlays, its logs.

- ``kpi_vs_<parameter>.png``: every reported metric against one varied parameter
  (each variant a dot, the mean per level a line; failed variants as red crosses on the
  axis, so none hides in an average);
- ``tph_vs_tpl.png``: productivity (t/h) against efficiency (t/L), coloured by the
  study's ``colour`` parameter;
- ``sensitivity.png``: per metric a tornado chart of the parameters' swings, largest on
  top, each bar labelled with its first-order index (:mod:`loaderbus.study.sensitivity`);
- ``overlay_location_harmony.png``, ``overlay_bucket.png``: the paths and machine
  harmony diagrams of the selected variants overlaid (``overlay`` in the study file,
  logs kept with ``--keep-logs``; :func:`loaderbus.viz.figures.compare`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from bus.mcaplog.reader import load_log
from loaderbus.study import sensitivity
from loaderbus.study.spec import Study
from loaderbus.viz import figures as viz_figures

DPI = 100
FIGURES = "figures"
TPH, TPL = "productivity_tph", "efficiency_tpl"
OVERLAY14, OVERLAY5 = "overlay_location_harmony.png", "overlay_bucket.png"


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", name).strip("_.")


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path)
    plt.close(fig)
    return path


def _grid(n: int) -> tuple[Figure, list[Axes]]:
    cols = min(3, max(n, 1))
    rows = max(1, math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), dpi=DPI, squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _positions(values: Sequence[Any]) -> tuple[list[float], list[str] | None]:
    """Numbers to plot a parameter's values at; tick labels for a categorical one."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    labels = sorted({repr(v) if not isinstance(v, str) else v for v in values})
    index = {lab: i for i, lab in enumerate(labels)}
    return [float(index[v if isinstance(v, str) else repr(v)]) for v in values], labels


def kpi_vs_parameter(study: Study, rows: Sequence[Mapping[str, Any]], parameter: str) -> Figure:
    metrics = list(study.metrics)
    fig, axes = _grid(len(metrics))
    xs, labels = _positions([r[parameter] for r in rows])
    ok = [r["status"] == "ok" for r in rows]
    for ax, m in zip(axes, metrics, strict=True):
        y = np.array([float(r[m]) if ok[i] else math.nan for i, r in enumerate(rows)])
        x = np.array(xs)
        ax.plot(x[np.array(ok)], y[np.array(ok)], "o", ms=4, alpha=0.6, color="tab:blue")
        levels = sorted(set(x[np.array(ok)].tolist()))
        if 1 < len(levels) <= 20:
            means = [np.nanmean(y[(x == lv) & np.array(ok)]) for lv in levels]
            ax.plot(levels, means, "-", color="k", lw=1.2, label="mean per level")
        bad = x[~np.array(ok)]
        if bad.size:
            ax.plot(
                bad,
                np.zeros_like(bad),
                "x",
                color="red",
                ms=7,
                transform=ax.get_xaxis_transform(),
                clip_on=False,
                label=f"failed ({bad.size})",
            )
            ax.legend(fontsize=6)
        ax.set_title(m, fontsize=9)
        ax.set_xlabel(parameter, fontsize=8)
        ax.grid(alpha=0.3)
        if labels is not None:
            ax.set_xticks(range(len(labels)), labels, fontsize=7)
    fig.suptitle(f"{study.name}: metrics against {parameter}")
    fig.tight_layout()
    return fig


def tph_vs_tpl(
    study: Study, rows: Sequence[Mapping[str, Any]], full: Sequence[Mapping[str, float]]
) -> Figure:
    """Productivity against efficiency (from every variant's full metrics)."""
    fig, ax = plt.subplots(figsize=(6.5, 5), dpi=DPI)
    ok = [i for i, r in enumerate(rows) if r["status"] == "ok"]
    x = np.array([full[i].get(TPL, math.nan) for i in ok], dtype=float)
    y = np.array([full[i].get(TPH, math.nan) for i in ok], dtype=float)
    colour = study.colour
    if colour is not None and ok:
        c, labels = _positions([rows[i][colour] for i in ok])
        sc = ax.scatter(x, y, c=c, cmap="viridis", s=28)
        bar = fig.colorbar(sc, ax=ax, label=colour)
        if labels is not None:
            bar.set_ticks(range(len(labels)), labels=labels)
    else:
        ax.scatter(x, y, s=28)
    ax.set_xlabel("efficiency [t/L]")
    ax.set_ylabel("productivity [t/h]")
    ax.set_title(f"{study.name}: productivity against efficiency ({len(ok)} variants)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def sensitivity_figure(study: Study, effects: Sequence[sensitivity.Effect]) -> Figure:
    metrics = list(study.metrics)
    fig, axes = _grid(len(metrics))
    for ax, m in zip(axes, metrics, strict=True):
        mine = [e for e in effects if e.metric == m and not math.isnan(e.swing)]
        mine.sort(key=lambda e: e.swing)
        names = [e.parameter for e in mine]
        ax.barh(range(len(mine)), [e.swing for e in mine], color="tab:orange")
        ax.set_yticks(range(len(mine)), names, fontsize=7)
        for k, e in enumerate(mine):
            ax.text(e.swing, k, f" S1={e.s1:.2f}", va="center", fontsize=7)
        ax.set_title(f"{m}: swing of the level means", fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle(f"{study.name}: sensitivity ranking (tornado; S1 = first-order index)")
    fig.tight_layout()
    return fig


def overlays(logs: Sequence[Path], names: Sequence[str], out_dir: Path) -> list[Path]:
    """The overlay figures of the given logs (location + harmony, bucket height/angle)."""
    decoded = [load_log(p) for p in logs]
    return [
        _save(viz_figures.build_compare14(decoded, names), out_dir / OVERLAY14),
        _save(viz_figures.build_compare5(decoded, names), out_dir / OVERLAY5),
    ]


def write_all(
    study: Study,
    rows: Sequence[Mapping[str, Any]],
    full_metrics: Sequence[Mapping[str, float]],
    out_dir: Path,
    overlay_logs: Sequence[tuple[str, Path]] = (),
) -> list[Path]:
    """Every figure of the study into ``out_dir/figures``; the paths written."""
    fig_dir = out_dir / FIGURES
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    ok_rows = [r for r in rows if r["status"] == "ok"]
    if not ok_rows:
        return paths
    for p in [*study.param_names, *study.draw_names]:
        paths.append(_save(kpi_vs_parameter(study, rows, p), fig_dir / f"kpi_vs_{_safe(p)}.png"))
    paths.append(_save(tph_vs_tpl(study, rows, full_metrics), fig_dir / "tph_vs_tpl.png"))
    names = [*study.param_names, *study.draw_names]
    if names and len(ok_rows) > 1:
        eff = sensitivity.effects(ok_rows, names, list(study.metrics))
        paths.append(_save(sensitivity_figure(study, eff), fig_dir / "sensitivity.png"))
    if overlay_logs:
        paths += overlays([p for _, p in overlay_logs], [n for n, _ in overlay_logs], fig_dir)
    return paths
