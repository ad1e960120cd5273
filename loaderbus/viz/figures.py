"""The paper's figures as PNGs (matplotlib, Agg), from decoded logs.

One run: ``fig13_controls.png`` (control inputs over the cycle, phase below),
``fig14_location_harmony.png`` (location plot and machine harmony diagram),
``fig05_bucket.png`` (bucket height over bucket angle): the whole log, or with ``cycle``
one cycle of it (summary.json's index; the default ``loaderbus run`` shows a steady
cycle, :func:`steady_cycle`), Fig. 14's theoretical path for the aim point of the pass it
shows (OPERATOR_STATUS.AimX, the dump position b_k; the whole log: its first pass). Several
runs, in addition:
``compare_location_harmony.png`` and ``compare_bucket.png`` overlay the runs (as the
paper's Fig. 15-17 compare runs), each run in its colour with its own receiver and Eq. 5-7
path (runs of different layouts, e.g. b = 10 and b = 14 m as in Fig. 15, show both).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon, Rectangle

from dbc import files
from dbc.workplace import Workplace
from loaderbus import analysis
from loaderbus.summary import SessionSummary, summarize
from loaderbus.viz import derive
from loaderbus.viz.derive import CycleSeries, LogLike

log = logging.getLogger(__name__)

DPI = 110
FIG13, FIG14, FIG5 = "fig13_controls.png", "fig14_location_harmony.png", "fig05_bucket.png"
COMPARE14, COMPARE5 = "compare_location_harmony.png", "compare_bucket.png"


def _rgb(raw: int) -> tuple[float, float, float]:
    r, g, b = derive.phase_colour(raw)
    return (r / 255, g / 255, b / 255)


def _phase_lines(ax: Axes, xs: np.ndarray, ys: np.ndarray, cs: CycleSeries) -> set[int]:
    seen: set[int] = set()
    for raw, (x, y) in derive.segments_by_phase([xs, ys], cs.phase_raw):
        ax.plot(x, y, color=_rgb(raw), lw=2.0)
        seen.add(raw)
    return seen


def _phase_legend(ax: Axes, raws: set[int], cs: CycleSeries, loc: str = "best") -> None:
    names = analysis.phase_names(cs.db)
    handles = [
        Patch(color=_rgb(r), label=f"{derive.phase_label(r)} {names.get(r, '')}")
        for r in sorted(raws)
    ]
    ax.legend(handles=handles, fontsize=7, title="phase", title_fontsize=8, loc=loc)  # type: ignore[call-overload]


def _bank_and_pile(ax: Axes, wp: Workplace) -> None:
    """The bank face line x = 0 and the pile's footprint up to its crest."""
    crest = -wp.pile_height / max(math.tan(math.radians(wp.pile_repose_angle)), 1e-6)
    ax.axvline(0.0, color="saddlebrown", lw=1.5)
    ax.axvspan(crest, 0.0, color="burlywood", alpha=0.5, label="pile")


#: Legend texts of a run's receiver and Eq. 5-7 path.
RECEIVER_LABEL, PATH_LABEL = "load receiver", "theoretical path (Eq. 5-7)"


def _receiver_and_path(
    ax: Axes,
    wp: Workplace,
    colour: Any,
    path_colour: Any = None,
    run: str | None = None,
    aim_x: float | None = None,
) -> None:
    """The load receiver's outline and the theoretical path of the run's layout (a, and
    the pass's aim point ``aim_x``, else b), in ``colour`` (the path in ``path_colour`` if
    given); ``run``: the run's name for the legend when several runs are drawn."""
    suffix = "" if run is None else f", {run}"
    # a log without the pass's aim point (no AimX, or 0: older logs) draws the layout's b
    b = aim_x if aim_x is not None and math.isfinite(aim_x) and aim_x > 0.0 else wp.b
    ax.add_patch(
        Rectangle(
            (wp.receiver_x_min, -wp.receiver_width),
            wp.receiver_length,
            wp.receiver_width,
            fill=False,
            ec=colour,
            lw=1.5,
            label=RECEIVER_LABEL + suffix,
        )
    )
    path = derive.theoretical_path(wp.a, b)
    if path is not None:
        ax.plot(
            path[:, 0],
            path[:, 1],
            "--",
            color=colour if path_colour is None else path_colour,
            lw=1.0,
            label=f"{PATH_LABEL}, b = {b:.2f} m{suffix}",
        )


def _site(ax: Axes, decoded: LogLike, aim_x: float | None = None) -> None:
    wp = derive.workplace_of(decoded)
    _bank_and_pile(ax, wp)
    _receiver_and_path(ax, wp, "tab:blue", path_colour="k", aim_x=aim_x)


class Shown:
    """What a run's figures show: the whole log, or cycle ``cycle`` of it (its time
    window from summary.json's cycle boundaries), and the aim point of the pass shown."""

    def __init__(
        self, decoded: LogLike, cycle: int | None = None, summary: SessionSummary | None = None
    ) -> None:
        cs = derive.cycle_series(decoded)
        cycles = (summary if summary is not None else summarize(decoded)).cycles
        self.aim_x: float | None = None
        if cycle is None:
            self.series = cs
            if cycles and cycles[0].arrival is not None:
                self.aim_x = cycles[0].arrival.aim_x_m
            return
        if not 0 <= cycle < len(cycles):
            raise ValueError(f"cycle {cycle} not in the log (cycles 0..{len(cycles) - 1})")
        c = cycles[cycle]
        self.series = cs.window(c.start_s, c.start_s + c.duration_s + 1e-9)
        if c.arrival is not None:
            self.aim_x = c.arrival.aim_x_m


def steady_cycle(summary: SessionSummary) -> int | None:
    """The cycle a run's figures show by default: the first steady one (neither the
    first, which starts from the session's start pose, nor the last, which has no
    return), None (the whole log) when there is none."""
    done = [c.index for c in summary.cycles if c.completed]
    return done[1] if len(done) >= 3 else None


def _location(
    ax: Axes,
    decoded: LogLike,
    cs: CycleSeries,
    *,
    site: bool = True,
    aim_x: float | None = None,
) -> set[int]:
    if site:
        _site(ax, decoded, aim_x)
    seen = _phase_lines(ax, cs.x, cs.z, cs)
    for k, rp in enumerate(cs.reversing()):
        label = "reversing point" if k == 0 else None
        ax.plot(cs.x[rp.index], cs.z[rp.index], "rv", ms=8, label=label)
    ok = ~np.isnan(cs.x)
    if np.any(ok):
        geo = derive.frame_geometry(decoded.config.get("plant"))
        i = int(np.flatnonzero(ok)[-1])
        frames = derive.frame_outlines(
            cs.x[i], cs.z[i], cs.theta[i], float(np.nan_to_num(cs.articulation[i])), geo
        )
        for k, outline in enumerate(frames.values()):
            ax.add_patch(
                Polygon(
                    outline,
                    closed=True,
                    fc=(0.98, 0.78, 0.16, 0.3),
                    ec="0.25",
                    lw=0.9,
                    label=f"machine at {cs.t[i]:.1f} s" if k == 0 else None,
                )
            )
    ax.set_xlabel("x [m] (bank face at x = 0)")
    ax.set_ylabel("z [m] (receiver side at z = 0)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_title("Location plot")
    return seen


def _harmony(ax: Axes, cs: CycleSeries) -> set[int]:
    seen = _phase_lines(ax, cs.distance, cs.bucket_height, cs)
    for rp in cs.reversing():
        ax.plot(cs.distance[rp.index], cs.bucket_height[rp.index], "rv", ms=8)
    ax.set_xlabel("travelled distance ∫|v|dt [m]")
    ax.set_ylabel("bucket height [m]")
    ax.set_title("Machine harmony diagram")
    ax.grid(alpha=0.3)
    return seen


def build_figure13(decoded: LogLike, cycle: int | None = None) -> Figure:
    cs = Shown(decoded, cycle).series
    fig, axes = plt.subplots(
        len(derive.CONTROL_SIGNALS) + 1, 1, sharex=True, figsize=(9, 9), dpi=DPI
    )
    spans = cs.spans()
    for ax, (attr, (label, unit)) in zip(axes, derive.CONTROL_SIGNALS.items(), strict=False):
        for s in spans:
            ax.axvspan(s.start_s, s.end_s, color=_rgb(s.raw), alpha=0.15, lw=0)
        ax.step(cs.t, getattr(cs, attr), where="post", color="k", lw=1.2)
        ax.set_ylabel(f"{label.split(' (')[0]}\n[{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title("Control input signals from the operator model (cf. paper Fig. 13)")
    ax = axes[-1]
    ax.step(cs.t, derive.phase_number(cs.phase_raw), where="post", color="k")
    for s in spans:
        ax.axvspan(s.start_s, s.end_s, color=_rgb(s.raw), alpha=0.6, lw=0)
        ax.text(
            (s.start_s + s.end_s) / 2,
            0.5,
            s.label,
            ha="center",
            va="bottom",
            fontsize=7,
            transform=ax.get_xaxis_transform(),
        )
    ax.set_ylabel("phase\n[#]", fontsize=8)
    ax.set_xlabel("simulated time [s]")
    fig.tight_layout()
    return fig


def build_figure14(decoded: LogLike, cycle: int | None = None) -> Figure:
    shown = Shown(decoded, cycle)
    cs = shown.series
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5), dpi=DPI)
    seen = _location(a1, decoded, cs, aim_x=shown.aim_x)
    a1.legend(fontsize=7, loc="upper left")
    seen |= _harmony(a2, cs)
    _phase_legend(a2, seen, cs, loc="lower right")
    which = "" if cycle is None else f", cycle {cycle}"
    fig.suptitle(f"Machine location plot and harmony diagram (cf. paper Fig. 14){which}")
    fig.tight_layout()
    return fig


def build_figure5(decoded: LogLike, cycle: int | None = None) -> Figure:
    cs = Shown(decoded, cycle).series
    fig, ax = plt.subplots(figsize=(6.5, 5), dpi=DPI)
    seen = _phase_lines(ax, cs.bucket_angle, cs.bucket_height, cs)
    ax.set_xlabel("bucket angle [deg] (+ tilted back)")
    ax.set_ylabel("bucket height [m]")
    ax.set_title("Bucket height over bucket angle (cf. paper Fig. 5)")
    ax.grid(alpha=0.3)
    _phase_legend(ax, seen, cs, loc="best")
    fig.tight_layout()
    return fig


def _save(fig: Figure, path: Path) -> Path:
    try:
        with files.atomic_path(path) as tmp:  # renamed into place once complete
            fig.savefig(tmp)
    finally:
        plt.close(fig)
    return path


def _run_label(i: int, decoded: LogLike, names: Sequence[str] | None) -> str:
    if names is not None and i < len(names):
        return names[i]
    wp = derive.workplace_of(decoded)
    return f"run {i + 1} (a = {wp.a:g} m, b = {wp.b:g} m)"


def run_colours(n: int) -> list[Any]:
    """One colour per run (matplotlib's default cycle), the same in every overlay."""
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return [colours[i % len(colours)] for i in range(n)]


def build_compare14(logs: Sequence[LogLike], names: Sequence[str] | None = None) -> Figure:
    """Location plot and harmony diagram of several runs overlaid (cf. paper Fig. 15-17):
    each run's path, receiver and Eq. 5-7 path for its layout, and reversing points, in
    the run's colour; the bank and pile of the first run."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5), dpi=DPI)
    for i, (decoded, c) in enumerate(zip(logs, run_colours(len(logs)), strict=True)):
        cs = derive.cycle_series(decoded)
        wp, label = derive.workplace_of(decoded), _run_label(i, decoded, names)
        if i == 0:
            _bank_and_pile(a1, wp)
        _receiver_and_path(a1, wp, c, run=label)
        a1.plot(cs.x, cs.z, color=c, lw=1.8, label=label)
        a2.plot(cs.distance, cs.bucket_height, color=c, lw=1.8, label=label)
        for rp in cs.reversing():
            a1.plot(cs.x[rp.index], cs.z[rp.index], "v", color=c, ms=8)
            a2.plot(cs.distance[rp.index], cs.bucket_height[rp.index], "v", color=c, ms=8)
    a1.set(xlabel="x [m]", ylabel="z [m]", title="Location plot (▼ reversing point)")
    a1.set_aspect("equal", adjustable="datalim")
    a2.set(
        xlabel="travelled distance ∫|v|dt [m]",
        ylabel="bucket height [m]",
        title="Machine harmony diagram",
    )
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Runs compared (cf. paper Fig. 15-17)")
    fig.tight_layout()
    return fig


def build_compare5(logs: Sequence[LogLike], names: Sequence[str] | None = None) -> Figure:
    """Bucket height over bucket angle of several runs overlaid, in the runs' colours."""
    fig, ax = plt.subplots(figsize=(6.5, 5), dpi=DPI)
    for i, (decoded, c) in enumerate(zip(logs, run_colours(len(logs)), strict=True)):
        cs = derive.cycle_series(decoded)
        ax.plot(
            cs.bucket_angle, cs.bucket_height, color=c, lw=1.8, label=_run_label(i, decoded, names)
        )
    ax.set(
        xlabel="bucket angle [deg]",
        ylabel="bucket height [m]",
        title="Bucket height over bucket angle",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def compare(
    logs: Sequence[LogLike], out_dir: Path, names: Sequence[str] | None = None
) -> list[Path]:
    """Overlay figures of several runs: location + harmony, and bucket height over angle."""
    return [
        _save(build_compare14(logs, names), out_dir / COMPARE14),
        _save(build_compare5(logs, names), out_dir / COMPARE5),
    ]


def run_suffixes(n: int, names: Sequence[str] | None = None) -> list[str]:
    """File name suffix of each run's figures: none for one run; else ``_<name>`` from
    ``names`` (made file-safe, numbered if two come out equal) or ``_<n>``."""
    if n == 1:
        return [""]
    out: list[str] = []
    for i in range(n):
        given = names[i] if names is not None and i < len(names) else ""
        safe = re.sub(r"[^A-Za-z0-9.+-]+", "_", given).strip("_.")
        suffix = f"_{safe}" if safe else f"_{i + 1}"
        out.append(suffix if suffix not in out else f"{suffix}_{i + 1}")
    return out


def report_paths(n: int, out_dir: str | Path, names: Sequence[str] | None = None) -> list[Path]:
    """The files :func:`write_report` writes for ``n`` logs into ``out_dir``, in order."""
    out = Path(out_dir)
    paths = [
        out / name.replace(".png", f"{suffix}.png")
        for suffix in run_suffixes(n, names)
        for name in (FIG13, FIG14, FIG5)
    ]
    return paths + ([out / COMPARE14, out / COMPARE5] if n > 1 else [])


def write_report(
    logs: Sequence[LogLike],
    out_dir: str | Path,
    names: Sequence[str] | None = None,
    cycle: int | None = None,
) -> list[Path]:
    """Write the figures of ``logs`` into ``out_dir``: per run Fig. 13, 14 and 5 (with
    several runs named by :func:`run_suffixes`: ``_<name>`` from ``names``, else ``_<n>``),
    of the whole log or of cycle ``cycle``; with several runs also the overlays (whole
    logs). Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for decoded, suffix in zip(logs, run_suffixes(len(logs), names), strict=True):
        for name, build in (
            (FIG13, build_figure13),
            (FIG14, build_figure14),
            (FIG5, build_figure5),
        ):
            fig = build(decoded, cycle)
            paths.append(_save(fig, out / name.replace(".png", f"{suffix}.png")))
    if len(logs) > 1:
        paths += compare(logs, out, names)
    return paths
