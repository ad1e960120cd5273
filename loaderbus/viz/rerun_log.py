"""A decoded log as a Rerun recording, logged in bulk (``rr.send_columns``).

Timeline: ``sim_time`` (simulated time, s, a duration). Entity paths:

Raw signals, named after the DBC
    ``/can/<MESSAGE>/<Signal>``  Scalars, one sample per logged frame of that message
                                 (enums as raw values), styled with the DBC unit.

Derived views, named after the paper
    ``/paper/location``                   static transform: paper frame (x, z) drawn with
                                          x to the right and z up (top-down, as Fig. 14)
    ``/paper/location/bank``              the bank face line x = 0 (static)
    ``/paper/location/pile``              the pile's footprint, toe at x = 0 to the crest
                                          at x = -height / tan(repose angle) (static)
    ``/paper/location/receiver``          the load receiver's outline (static)
    ``/paper/location/theoretical_path``  Eq. 5-7 path for this layout (static; only when
                                          ``operator_ecu.geometry.theoretical_path`` exists),
                                          labelled at its far end
                                          (``/paper/location/theoretical_path/label``)
    ``/paper/location/path``              the driven path, one strip per phase, coloured by
                                          phase (static; phase on hover)
    ``/paper/location/phase_labels``      sparse phase numbers halfway along their pieces of
                                          path, longest first, 3 m apart (static)
    ``/paper/location/reversing_points``  the direction changes, labelled (static)
    ``/paper/location/machine/front``     front frame outline with bucket (static shape,
                                          temporal transform: one per pose sample)
    ``/paper/location/machine/rear``      rear frame outline (static shape, temporal
                                          transform at the current articulation)
    ``/paper/harmony``                    static transform scaling the diagram to the view
    ``/paper/harmony/bucket_height``      bucket height over travelled distance, one strip
                                          per phase (static; Fig. 4/14)
    ``/paper/harmony/phase_labels``       sparse phase numbers (as in the location plot)
    ``/paper/harmony/reversing_points``   the direction changes (static)
    ``/paper/harmony/now``                the current point (temporal, one per sample)
    ``/paper/harmony/axes``               frame and ticks; ``/paper/harmony/axes/labels``:
                                          tick values and axis titles (m over m)
    ``/paper/fig5``, ``/paper/fig5/bucket_height``, ``/paper/fig5/phase_labels``,
    ``/paper/fig5/now``, ``/paper/fig5/axes``, ``/paper/fig5/axes/labels``
                                          bucket height over bucket angle (Fig. 5), same
                                          structure as the harmony diagram

    ``/paper/fig13/<control>``            Scalars, Fig. 13's control inputs on the common
                                          time base: throttle, brake, steering, lift, tilt
                                          (signed %, + raise / + roll back), direction
    ``/paper/phase``                      Scalars, the phase as a number (raw / 10: 5a = 5.1)
    ``/paper/travelled_distance``         Scalars, ∫|speed| dt, m
    ``/log/phase``                        TextLog, one entry per phase change, in the
                                          phase's colour (the colour legend of the views)
    ``/log/reversing``                    TextLog, one entry per reversing point
    ``/log/bus_link``                     TextLog, one entry per gap in the logger's bus
                                          link (:mod:`loaderbus.gaps`), at the last frame
                                          before it
    ``/log/dm1/<MESSAGE>``                TextLog, one entry per change of a DM1 message's
                                          first DTC or lamps

"Samples" on the common time base (``/paper/fig13/*``, ``/paper/phase``,
``/paper/travelled_distance``, ``/paper/*/now``, the machine transforms) are the union of
the sample times of the messages the figures use (:func:`loaderbus.viz.derive.time_base`).

The diagrams are logged in data units; the static transform at their root maps the outer
ticks onto the view units of :mod:`loaderbus.viz.layout`, whose margins the blueprint's visual
bounds include, so a diagram always fits its view. Phase names are not drawn along the
lines (the text log, in the phases' colours, is the legend).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
from cantools.database.can import Database

from dbc import files
from loaderbus import gaps
from loaderbus.viz import blueprint, derive, layout
from loaderbus.viz.derive import CycleSeries, LogLike

log = logging.getLogger(__name__)

TIMELINE = blueprint.TIMELINE
_GREY = (150, 150, 150)
_RED = (255, 80, 80)
_TEXT = (220, 220, 220)


def viewer_binary() -> Path:
    """The Rerun viewer/CLI binary shipped with rerun-sdk (``rerun_cli/rerun``)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("rerun_cli is not installed (it ships with rerun-sdk)")
    return Path(spec.origin).parent / "rerun"


def write_rrd(
    decoded: LogLike, path: str | Path, *, application_id: str = "loaderbus"
) -> dict[str, int]:
    """Write ``decoded`` as a Rerun recording file with the default blueprint.

    Returns the number of samples logged per entity path (static data counts 1).
    """
    rec = rr.RecordingStream(application_id, recording_id=f"{application_id}-{Path(path).stem}")
    bounds = location_bounds(decoded, derive.cycle_series(decoded))
    # written under a temporary name, renamed when complete (never a half recording)
    with files.atomic_path(path) as tmp:
        rec.save(str(tmp), default_blueprint=blueprint.default_blueprint(location_bounds=bounds))
        try:
            counts = log_recording(decoded, rec)
        finally:
            rec.flush()
            rec.disconnect()
    return counts


def log_recording(
    decoded: LogLike, rec: rr.RecordingStream, *, since_s: float | None = None, static: bool = True
) -> dict[str, int]:
    """Log every documented entity of ``decoded`` into ``rec``.

    ``since_s``: only samples after this simulated time (for incremental live logging);
    the static views (path, diagrams) are always rewritten from the whole log.
    ``static``: also log the static site geometry (once per recording is enough).
    """
    db = derive.database_from_text(decoded.dbc_text)
    counts: dict[str, int] = {}
    counts |= log_raw_signals(decoded, rec, db, since_s=since_s, styles=static)
    cs = derive.cycle_series(decoded)
    if static:
        counts |= _log_site(decoded, rec)
    counts |= _log_derived(decoded, cs, rec, db, since_s=since_s, styles=static)
    return counts


def _time(t: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=np.float64))]


def log_raw_signals(
    decoded: LogLike,
    rec: rr.RecordingStream,
    db: Database,
    *,
    since_s: float | None = None,
    styles: bool = True,
) -> dict[str, int]:
    """``/can/<MESSAGE>/<Signal>`` for every signal in the log."""
    counts: dict[str, int] = {}
    for name, series in decoded.messages.items():
        t = np.asarray(series.t_s, dtype=np.float64)
        keep = slice(None) if since_s is None else t > since_s
        t = t[keep]
        try:
            units = {s.name: s.unit or "" for s in db.get_message_by_name(name).signals}
        except KeyError:
            units = {}
        for signal, values in series.signals.items():
            path = f"/can/{name}/{signal}"
            if styles:
                unit = units.get(signal, "")
                label = f"{signal} [{unit}]" if unit else signal
                rec.log(path, rr.SeriesLines(names=label), static=True)
            if t.size:
                v = np.asarray(values, dtype=np.float64)[keep]
                rec.send_columns(path, indexes=_time(t), columns=rr.Scalars.columns(scalars=v))
            counts[path] = int(t.size)
    return counts


def _strip_list(pieces: Iterable[np.ndarray]) -> list[np.ndarray]:
    return [p for p in pieces if p.shape[0] >= 2]


@dataclass(frozen=True)
class Site:
    """The workplace as the location plot draws it, paper frame (x, z), m."""

    bank: np.ndarray  # (2, 2) the bank face line x = 0
    pile: np.ndarray  # the pile's footprint outline
    receiver: np.ndarray  # the load receiver's outline (closed)
    theoretical_path: np.ndarray | None  # Eq. 5-7, (n, 2)

    def outlines(self) -> list[np.ndarray]:
        parts = [self.bank, self.pile, self.receiver]
        return parts if self.theoretical_path is None else [*parts, self.theoretical_path]


def site_of(decoded: LogLike) -> Site:
    """The drawn site of a run: bank and pile a little beyond where the cycle goes (from
    the receiver's far side to above the start z = a and the theoretical path)."""
    wp = derive.workplace_of(decoded)
    path = derive.theoretical_path(wp.a, wp.b)
    z_top = max(wp.a, float(np.nanmax(path[:, 1])) if path is not None else wp.a) + 3.0
    z_low = -wp.receiver_width - 2.0
    crest = -wp.pile_height / max(math.tan(math.radians(wp.pile_repose_angle)), 1e-6)
    x0, x1, w = wp.receiver_x_min, wp.receiver_x_max, wp.receiver_width
    return Site(
        bank=np.array([[0.0, z_low], [0.0, z_top]]),
        pile=np.array([[0.0, z_low], [crest, z_low], [crest, z_top], [0.0, z_top]]),
        receiver=np.array([[x0, 0.0], [x1, 0.0], [x1, -w], [x0, -w], [x0, 0.0]]),
        theoretical_path=path,
    )


#: Margin around the location plot's contents, as a fraction of their larger extent.
LOCATION_MARGIN = 0.05


def location_bounds(
    decoded: LogLike, cs: CycleSeries | None = None
) -> tuple[list[float], list[float]]:
    """Visual bounds of the location view ((x_range, y_range) in its view space, y = -z):
    the site, the driven path and the machine's frames at every pose, plus a margin.

    Rerun's automatic fit leaves out what a temporal transform moves (the machine), which
    then stuck out of the view; without ``cs`` (live, before the run): the site, widened
    by the machine's length on every side.
    """
    parts = site_of(decoded).outlines()
    geo = derive.frame_geometry(decoded.config.get("plant"))
    reach = 0.0
    if cs is not None and len(cs):
        ok = np.flatnonzero(np.isfinite(cs.x) & np.isfinite(cs.z) & np.isfinite(cs.theta))
        parts.append(np.column_stack([cs.x[ok], cs.z[ok]]))
        for i in ok[:: max(1, ok.size // 400)].tolist() + ok[-1:].tolist():
            art = float(np.nan_to_num(cs.articulation[i]))
            outlines = derive.frame_outlines(cs.x[i], cs.z[i], cs.theta[i], art, geo)
            parts.extend(outlines.values())
    else:
        reach = (
            geo.front_overhang
            + geo.hinge_to_front_axle
            + geo.hinge_to_rear_axle
            + geo.rear_overhang
        )
    pts = np.vstack(parts)
    lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
    margin = LOCATION_MARGIN * float(np.max(hi - lo))
    return (
        [float(lo[0] - margin), float(hi[0] + margin)],
        [float(-hi[1] - margin), float(-lo[1] + margin)],
    )


THEORETICAL_PATH_LABEL = "theoretical path (Eq. 5-7)"


def _log_site(decoded: LogLike, rec: rr.RecordingStream) -> dict[str, int]:
    site = site_of(decoded)
    rec.log("/paper/location", rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
    for name, outline, colour in (
        ("bank", site.bank, (200, 170, 90)),
        ("pile", site.pile, (160, 130, 70)),
        ("receiver", site.receiver, (90, 160, 230)),
    ):
        rec.log(
            f"/paper/location/{name}",
            rr.LineStrips2D([outline], colors=[colour], labels=[name]),
            static=True,
        )
    counts = {"/paper/location/bank": 1, "/paper/location/pile": 1, "/paper/location/receiver": 1}
    if site.theoretical_path is not None:
        rec.log(
            "/paper/location/theoretical_path",
            rr.LineStrips2D(
                [site.theoretical_path],
                colors=[(185, 185, 185)],
                radii=rr.Radius.ui_points(0.8),
                labels=[THEORETICAL_PATH_LABEL],
                show_labels=False,  # labelled where it is clear of the driven path
            ),
            static=True,
        )
        counts["/paper/location/theoretical_path"] = 1
    return counts


def _dense(outline: np.ndarray, step: float = 0.5) -> np.ndarray:
    """Points every ``step`` m along a polyline (for distance checks)."""
    pieces = [outline[:1]]
    for p, q in itertools.pairwise(outline):
        n = max(1, int(np.ceil(np.hypot(*(q - p)) / step)))
        pieces.append(p + (q - p) * (np.arange(1, n + 1)[:, None] / n))
    return np.vstack(pieces)


def _log_theoretical_label(
    decoded: LogLike, cs: CycleSeries, rec: rr.RecordingStream, avoid: Sequence[np.ndarray]
) -> int:
    """The theoretical path's label where the path is farthest from everything else drawn
    (the driven path, the bank, the pile, the receiver, ``avoid``: other labels), so
    that it covers none of them."""
    site = site_of(decoded)
    path = site.theoretical_path
    if path is None:
        return 0
    ok = np.isfinite(cs.x) & np.isfinite(cs.z)
    driven = np.column_stack([cs.x[ok], cs.z[ok]])[:: max(1, int(ok.sum()) // 500)]
    others = np.vstack(
        [
            driven,
            *(_dense(o) for o in (site.bank, site.pile, site.receiver)),
            *(np.reshape(a, (-1, 2)) for a in avoid),
        ]
    )
    gaps = np.min(np.hypot(*(path[:, None, :] - others[None, :, :]).transpose(2, 0, 1)), axis=1)
    rec.log(
        "/paper/location/theoretical_path/label",
        rr.Points2D(
            [path[int(np.argmax(gaps))]],
            labels=[THEORETICAL_PATH_LABEL],
            colors=[(185, 185, 185)],
            radii=rr.Radius.ui_points(0.1),
            show_labels=True,
        ),
        static=True,
    )
    return 1


def _phase_strips(
    xs: np.ndarray, ys: np.ndarray, phase_raw: np.ndarray, db: Database
) -> tuple[list[np.ndarray], list[tuple[int, int, int]], list[str]]:
    strips, colours, labels = [], [], []
    ok = ~(np.isnan(xs) | np.isnan(ys))
    for raw, (x, y, good) in derive.segments_by_phase([xs, ys, ok], phase_raw):
        pts = np.column_stack([x[good], y[good]])
        if pts.shape[0] >= 2:
            strips.append(pts)
            colours.append(derive.phase_colour(raw, db))
            labels.append(derive.phase_label(raw))
    return strips, colours, labels


def _phase_labels(
    rec: rr.RecordingStream,
    path: str,
    xy: np.ndarray,
    spacing_xy: np.ndarray,
    phase_raw: np.ndarray,
    min_spacing: float,
    db: Database,
    taken: Sequence[np.ndarray] = (),
) -> list[int]:
    """Label the phases of a drawn line, sparsely: the paper's phase number in the phase's
    colour halfway along its piece of line; the phases drawn longest first, each only
    where it is ``min_spacing`` (in ``spacing_xy``'s units) from every label taken before
    it and from ``taken`` (e.g. the reversing point's). The phase names go with the
    colours in the text log. Returns the labelled sample indices."""
    idx, raws = layout.phase_labels(spacing_xy, phase_raw, min_spacing, taken)
    if not idx:
        return idx
    rec.log(
        path,
        rr.Points2D(
            xy[idx],
            labels=[derive.phase_label(r) for r in raws],
            colors=[derive.phase_colour(r, db) for r in raws],
            radii=rr.Radius.ui_points(0.1),
            show_labels=True,
        ),
        static=True,
    )
    return idx


#: Least distance between two phase labels in the location plot, m.
LOCATION_LABEL_SPACING_M = 3.0
#: Least distance between two phase labels in a diagram, view units.
DIAGRAM_LABEL_SPACING = 0.09


def _log_diagram(
    rec: rr.RecordingStream,
    root: str,
    xs: np.ndarray,
    ys: np.ndarray,
    cs: CycleSeries,
    db: Database,
    x_title: str,
    y_title: str,
    since_s: float | None,
    *,
    reversing: bool = False,
) -> dict[str, int]:
    """A y-over-x diagram in a 2D view, in data units under a transform that maps it into
    the view units of :mod:`loaderbus.viz.layout` (the blueprint's bounds are those units)."""
    try:
        diagram = layout.Diagram.of(xs, ys)
    except ValueError:
        return {}
    translation, matrix = diagram.transform()
    rec.log(root, rr.Transform3D(translation=translation, mat3x3=matrix), static=True)
    strips, colours, labels = _phase_strips(xs, ys, cs.phase_raw, db)
    rec.log(
        f"{root}/bucket_height",
        rr.LineStrips2D(
            strips,
            colors=colours,
            labels=labels,
            show_labels=False,  # phase names on hover; sparse labels: _phase_labels
            radii=rr.Radius.ui_points(1.5),
        ),
        static=True,
    )
    rec.log(f"{root}/axes", rr.LineStrips2D(diagram.axes(), colors=[_GREY]), static=True)
    points, texts = diagram.texts(x_title, y_title)
    rec.log(
        f"{root}/axes/labels",
        rr.Points2D(
            points, labels=texts, radii=rr.Radius.ui_points(0.1), colors=[_TEXT], show_labels=True
        ),
        static=True,
    )
    xy = np.column_stack([xs, ys])
    counts = {f"{root}/bucket_height": 1}
    counts[f"{root}/phase_labels"] = len(
        _phase_labels(
            rec,
            f"{root}/phase_labels",
            xy,
            diagram.to_view(xs, ys),
            cs.phase_raw,
            DIAGRAM_LABEL_SPACING,
            db,
        )
    )
    if reversing:
        rps = [p for p in cs.reversing() if np.all(np.isfinite(xy[p.index]))]
        if rps:
            rec.log(
                f"{root}/reversing_points",
                rr.Points2D(
                    [xy[p.index] for p in rps], colors=[_RED], radii=rr.Radius.ui_points(4.0)
                ),
                static=True,
            )
        counts[f"{root}/reversing_points"] = len(rps)
    ok = np.isfinite(xs) & np.isfinite(ys)
    keep = ok if since_s is None else ok & (cs.t > since_s)
    n = int(np.count_nonzero(keep))
    if n:
        rec.send_columns(
            f"{root}/now",
            indexes=_time(cs.t[keep]),
            columns=rr.Points2D.columns(positions=xy[keep]),
        )
        rec.log(
            f"{root}/now",
            rr.Points2D.from_fields(radii=rr.Radius.ui_points(5.0), colors=[(255, 255, 255)]),
            static=True,
        )
    counts[f"{root}/now"] = n
    return counts


def _quaternions_z(angle_rad: np.ndarray) -> np.ndarray:
    half = np.asarray(angle_rad, dtype=np.float64) / 2.0
    zeros = np.zeros_like(half)
    return np.column_stack([zeros, zeros, np.sin(half), np.cos(half)])


def _log_machine(
    decoded: LogLike, cs: CycleSeries, rec: rr.RecordingStream, since_s: float | None
) -> dict[str, int]:
    geo = derive.frame_geometry(decoded.config.get("plant"))
    local = derive.frame_outlines(0.0, 0.0, 0.0, 0.0, geo)
    hinge_local = np.array([geo.hinge_to_front_axle, 0.0])
    ok = ~(np.isnan(cs.x) | np.isnan(cs.z) | np.isnan(cs.theta))
    keep = ok if since_s is None else ok & (cs.t > since_s)
    colour = (250, 200, 40)
    rec.log(
        "/paper/location/machine/front",
        rr.LineStrips2D([local["front"], local["bucket"]], colors=[colour]),
        static=True,
    )
    rec.log(
        "/paper/location/machine/rear",
        rr.LineStrips2D([local["rear"] - hinge_local], colors=[colour]),
        static=True,
    )
    n = int(np.count_nonzero(keep))
    if n:
        t = cs.t[keep]
        th = np.radians(cs.theta[keep])
        art = np.radians(np.nan_to_num(cs.articulation[keep]))
        pos = np.column_stack([cs.x[keep], cs.z[keep]])
        hinge = pos - geo.hinge_to_front_axle * derive.heading(cs.theta[keep])
        zeros = np.zeros((n, 1))
        rec.send_columns(
            "/paper/location/machine/front",
            indexes=_time(t),
            columns=rr.Transform3D.columns(
                translation=np.hstack([pos, zeros]), quaternion=_quaternions_z(th)
            ),
        )
        rec.send_columns(
            "/paper/location/machine/rear",
            indexes=_time(t),
            columns=rr.Transform3D.columns(
                translation=np.hstack([hinge, zeros]), quaternion=_quaternions_z(th - art)
            ),
        )
    return {"/paper/location/machine/front": n, "/paper/location/machine/rear": n}


def _dm1_texts(
    series_t: np.ndarray, signals: dict[str, np.ndarray] | None, name: str, db: Database
) -> tuple[np.ndarray, list[str], list[str]]:
    """One entry per change of a DM1 message's lamps or first DTC."""
    if not signals:
        return np.zeros(0), [], []
    keys = [
        k
        for k in (
            "DTC1_SPN_Low",
            "DTC1_SPN_High",
            "DTC1_FMI",
            "AmberWarningLampStatus",
            "RedStopLampStatus",
            "ProtectLampStatus",
            "MalfunctionIndicatorLampStatus",
        )
        if k in signals
    ]
    if not keys or np.asarray(series_t).size == 0:
        return np.zeros(0), [], []
    table = np.column_stack([np.asarray(signals[k], dtype=np.int64) for k in keys])
    change = np.concatenate([[True], np.any(table[1:] != table[:-1], axis=1)])
    try:
        fmi_names = derive.value_names(db, name, "DTC1_FMI")
        lamp_on = {k: derive.raw_of(db, name, k, "ON") for k in keys if k.endswith("LampStatus")}
    except KeyError:
        fmi_names, lamp_on = {}, {}
    times, texts, levels = [], [], []
    for i in np.flatnonzero(change):
        row = dict(zip(keys, (int(v) for v in table[i]), strict=True))
        spn = row.get("DTC1_SPN_Low", 0) + 65536 * row.get("DTC1_SPN_High", 0)
        lamps = [k.removesuffix("LampStatus") for k, on in lamp_on.items() if row.get(k) == on]
        if spn == 0 and not lamps:
            text, level = f"{name}: no active DTC", "INFO"
        else:
            fmi = row.get("DTC1_FMI", 0)
            text = f"{name}: SPN {spn} FMI {fmi} {fmi_names.get(fmi, '')}".rstrip()
            if lamps:
                text += f", lamps on: {', '.join(lamps)}"
            level = "ERROR" if "RedStop" in lamps or "Protect" in lamps else "WARN"
        times.append(float(series_t[i]))
        texts.append(text)
        levels.append(level)
    return np.asarray(times), texts, levels


def _log_text(
    times: np.ndarray,
    texts: Sequence[str],
    levels: Sequence[str],
    path: str,
    rec: rr.RecordingStream,
    since_s: float | None,
    colours: Sequence[tuple[int, int, int]] | None = None,
) -> int:
    """Text entries (``colours``: one per entry, e.g. the phase's, so the log is the legend)."""
    keep = np.ones(times.shape, dtype=bool) if since_s is None else times > since_s
    if not np.any(keep):
        return 0
    idx = np.flatnonzero(keep)
    extra = {} if colours is None else {"color": [colours[int(i)] for i in idx]}
    rec.send_columns(
        path,
        indexes=_time(times[idx]),
        columns=rr.TextLog.columns(
            text=[texts[int(i)] for i in idx], level=[levels[int(i)] for i in idx], **extra
        ),
    )
    return int(idx.size)


def _log_derived(
    decoded: LogLike,
    cs: CycleSeries,
    rec: rr.RecordingStream,
    db: Database,
    *,
    since_s: float | None,
    styles: bool,
) -> dict[str, int]:
    counts: dict[str, int] = {}
    keep = np.ones(cs.t.shape, dtype=bool) if since_s is None else cs.t > since_s
    t = cs.t[keep]
    scalars: dict[str, tuple[np.ndarray, str]] = {
        f"/paper/fig13/{attr}": (getattr(cs, attr), f"{label} [{unit}]")
        for attr, (label, unit) in derive.CONTROL_SIGNALS.items()
    }
    scalars["/paper/phase"] = (derive.phase_number(cs.phase_raw), "phase (5a = 5.1)")
    scalars["/paper/travelled_distance"] = (cs.distance, "travelled distance [m]")
    for path, (values, label) in scalars.items():
        if styles:
            rec.log(path, rr.SeriesLines(names=label), static=True)
        v = np.asarray(values, dtype=np.float64)[keep]
        good = ~np.isnan(v)
        if np.any(good):
            rec.send_columns(
                path, indexes=_time(t[good]), columns=rr.Scalars.columns(scalars=v[good])
            )
        counts[path] = int(np.count_nonzero(good))

    # location plot: driven path per phase and reversing points (static, whole log)
    strips, colours, labels = _phase_strips(cs.x, cs.z, cs.phase_raw, db)
    if strips:
        rec.log(
            "/paper/location/path",
            rr.LineStrips2D(
                strips,
                colors=colours,
                labels=labels,
                show_labels=False,  # phase numbers on hover; sparse labels: _phase_labels
                radii=rr.Radius.ui_points(1.5),
            ),
            static=True,
        )
        counts["/paper/location/path"] = 1
    xz = np.column_stack([cs.x, cs.z])
    rps = [p for p in cs.reversing() if np.all(np.isfinite(xz[p.index]))]
    label_spots = _phase_labels(
        rec,
        "/paper/location/phase_labels",
        xz,
        xz,
        cs.phase_raw,
        LOCATION_LABEL_SPACING_M,
        db,
        taken=[xz[p.index] for p in rps],
    )
    counts["/paper/location/phase_labels"] = len(label_spots)
    if rps:
        rec.log(
            "/paper/location/reversing_points",
            rr.Points2D(
                [xz[p.index] for p in rps],
                labels=["reversing point"] * len(rps),
                colors=[_RED],
                radii=rr.Radius.ui_points(5.0),
                show_labels=True,
            ),
            static=True,
        )
    counts["/paper/location/reversing_points"] = len(rps)
    counts["/paper/location/theoretical_path/label"] = _log_theoretical_label(
        decoded, cs, rec, [xz[p.index] for p in rps] + [xz[i] for i in label_spots]
    )
    counts |= _log_machine(decoded, cs, rec, since_s)
    counts |= _log_diagram(
        rec,
        "/paper/harmony",
        cs.distance,
        cs.bucket_height,
        cs,
        db,
        "travelled distance [m]",
        "bucket height [m]",
        since_s,
        reversing=True,
    )
    counts |= _log_diagram(
        rec,
        "/paper/fig5",
        cs.bucket_angle,
        cs.bucket_height,
        cs,
        db,
        "bucket angle [deg] (+ tilted back)",
        "bucket height [m]",
        since_s,
    )

    # text log: phase changes and DM1 changes
    spans = cs.spans(db)
    counts["/log/phase"] = _log_text(
        np.asarray([s.start_s for s in spans]),
        [f"phase {s.label}: {s.name}" for s in spans],
        ["INFO"] * len(spans),
        "/log/phase",
        rec,
        since_s,
        colours=[derive.phase_colour(s.raw, db) for s in spans],
    )
    counts["/log/reversing"] = _log_text(
        np.asarray([p.t_s for p in rps]),
        [
            f"reversing point at x = {cs.x[p.index]:.1f} m, z = {cs.z[p.index]:.1f} m "
            f"({'reverse to forward' if p.to_forward else 'forward to reverse'})"
            for p in rps
        ],
        ["INFO"] * len(rps),
        "/log/reversing",
        rec,
        since_s,
        colours=[_RED] * len(rps),
    )
    for name, series in decoded.messages.items():
        if name.startswith("DM1_"):
            times, texts, levels = _dm1_texts(
                np.asarray(series.t_s, dtype=float), dict(series.signals), name, db
            )
            counts[f"/log/dm1/{name}"] = _log_text(
                times, texts, levels, f"/log/dm1/{name}", rec, since_s
            )
    link = [g for g in gaps.link_gaps(decoded) if g.at_s is not None]
    if link:
        counts["/log/bus_link"] = _log_text(
            np.asarray([g.at_s for g in link], dtype=float),
            [gaps.describe([g]) for g in link],
            ["WARN"] * len(link),
            "/log/bus_link",
            rec,
            since_s,
        )
    return counts
