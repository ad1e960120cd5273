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
                                          ``operator_ecu.geometry.theoretical_path`` exists)
    ``/paper/location/path``              the driven path, one strip per phase (static)
    ``/paper/location/reversing_points``  the direction changes, labelled (static)
    ``/paper/location/machine/front``     front frame outline with bucket (static shape,
                                          temporal transform: one per pose sample)
    ``/paper/location/machine/rear``      rear frame outline (static shape, temporal
                                          transform at the current articulation)
    ``/paper/harmony``                    static transform scaling the diagram to the view
    ``/paper/harmony/bucket_height``      bucket height over travelled distance, one strip
                                          per phase (static; Fig. 4/14)
    ``/paper/harmony/now``                the current point (temporal, one per sample)
    ``/paper/harmony/axes``               frame and labelled ticks (m over m)
    ``/paper/fig5``, ``/paper/fig5/bucket_height``, ``/paper/fig5/now``,
    ``/paper/fig5/axes``                  bucket height over bucket angle (Fig. 5), same
                                          structure as the harmony diagram
    ``/paper/fig13/<control>``            Scalars, Fig. 13's control inputs on the common
                                          time base: throttle, brake, steering, lift, tilt
                                          (signed %, + raise / + roll back), direction
    ``/paper/phase``                      Scalars, the phase as a number (raw / 10: 5a = 5.1)
    ``/paper/travelled_distance``         Scalars, ∫|speed| dt, m
    ``/log/phase``                        TextLog, one entry per phase change
    ``/log/dm1/<MESSAGE>``                TextLog, one entry per change of a DM1 message's
                                          first DTC or lamps

"Samples" on the common time base (``/paper/fig13/*``, ``/paper/phase``,
``/paper/travelled_distance``, ``/paper/*/now``, the machine transforms) are the union of
the sample times of the messages the figures use (:func:`bus.viz.derive.time_base`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
from cantools.database.can import Database

from bus.viz import blueprint, derive
from bus.viz.derive import CycleSeries, LogLike

log = logging.getLogger(__name__)

TIMELINE = blueprint.TIMELINE
_ASPECT = blueprint.DIAGRAM_ASPECT
_GREY = (150, 150, 150)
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
    rec.save(str(path), default_blueprint=blueprint.default_blueprint())
    try:
        return log_recording(decoded, rec)
    finally:
        rec.flush()
        rec.disconnect()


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


def _log_site(decoded: LogLike, rec: rr.RecordingStream) -> dict[str, int]:
    wp = derive.workplace_of(decoded)
    counts: dict[str, int] = {}
    rec.log("/paper/location", rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0])), static=True)
    z_top = max(wp.a + 8.0, 20.0)
    z_low = -wp.receiver_width - 3.0
    rec.log(
        "/paper/location/bank",
        rr.LineStrips2D([[[0.0, z_low], [0.0, z_top]]], colors=[(200, 170, 90)], labels=["bank"]),
        static=True,
    )
    crest = -wp.pile_height / max(math.tan(math.radians(wp.pile_repose_angle)), 1e-6)
    rec.log(
        "/paper/location/pile",
        rr.LineStrips2D(
            [[[0.0, z_low], [crest, z_low], [crest, z_top], [0.0, z_top]]],
            colors=[(160, 130, 70)],
            labels=["pile"],
        ),
        static=True,
    )
    x0, x1, w = wp.receiver_x_min, wp.receiver_x_max, wp.receiver_width
    rec.log(
        "/paper/location/receiver",
        rr.LineStrips2D(
            [[[x0, 0.0], [x1, 0.0], [x1, -w], [x0, -w], [x0, 0.0]]],
            colors=[(90, 160, 230)],
            labels=["receiver"],
        ),
        static=True,
    )
    counts |= {"/paper/location/bank": 1, "/paper/location/pile": 1, "/paper/location/receiver": 1}
    path = derive.theoretical_path(wp.a, wp.b)
    if path is not None:
        rec.log(
            "/paper/location/theoretical_path",
            rr.LineStrips2D(
                [path],
                colors=[(230, 230, 230)],
                radii=rr.Radius.ui_points(1.0),
                labels=["theoretical path (Eq. 5-7)"],
            ),
            static=True,
        )
        counts["/paper/location/theoretical_path"] = 1
    return counts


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


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """Round tick values covering [lo, hi], about ``n`` of them."""
    if not math.isfinite(lo) or not math.isfinite(hi) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    return np.arange(math.floor(lo / step) * step, hi + step * 0.5, step)


def _log_diagram(
    rec: rr.RecordingStream,
    root: str,
    xs: np.ndarray,
    ys: np.ndarray,
    t: np.ndarray,
    cs: CycleSeries,
    db: Database,
    x_label: str,
    y_label: str,
    since_s: float | None,
) -> dict[str, int]:
    """A y-over-x diagram in a 2D view: scaled to the view's aspect, y up, labelled axes."""
    ok = ~(np.isnan(xs) | np.isnan(ys))
    if not np.any(ok):
        return {}
    xt = nice_ticks(float(np.min(xs[ok])), float(np.max(xs[ok])))
    yt = nice_ticks(float(np.min(ys[ok])), float(np.max(ys[ok])), 4)
    sx = 1.0 / float(xt[-1] - xt[0])
    sy = _ASPECT / float(yt[-1] - yt[0])
    # normalised: the diagram spans x in [0, 1] and y in [-_ASPECT, 0] of its view (y up)
    rec.log(
        root,
        rr.Transform3D(
            translation=[-sx * float(xt[0]), sy * float(yt[0]), 0.0],
            mat3x3=np.diag([sx, -sy, 1.0]),
        ),
        static=True,
    )
    strips, colours, labels = _phase_strips(xs, ys, cs.phase_raw, db)
    rec.log(
        f"{root}/bucket_height",
        rr.LineStrips2D(strips, colors=colours, labels=labels, radii=rr.Radius.ui_points(1.5)),
        static=True,
    )
    x0, x1, y0, y1 = float(xt[0]), float(xt[-1]), float(yt[0]), float(yt[-1])
    frame = np.array([[x0, y1], [x0, y0], [x1, y0]])
    tick_len_x, tick_len_y = 0.015 / sx, 0.015 / sy
    ticks = [np.array([[x, y0], [x, y0 - tick_len_y]]) for x in xt]
    ticks += [np.array([[x0, y], [x0 - tick_len_x, y]]) for y in yt]
    rec.log(f"{root}/axes", rr.LineStrips2D([frame, *ticks], colors=[_GREY]), static=True)
    fmt = "{:g}"
    points = [[x, y0 - 4 * tick_len_y] for x in xt] + [[x0 - 5 * tick_len_x, y] for y in yt]
    texts = [fmt.format(round(x, 6)) for x in xt] + [fmt.format(round(y, 6)) for y in yt]
    points += [[(x0 + x1) / 2, y0 - 9 * tick_len_y], [x0, y1 + 4 * tick_len_y]]
    texts += [x_label, y_label]
    rec.log(
        f"{root}/axes/labels",
        rr.Points2D(
            points, labels=texts, radii=rr.Radius.ui_points(0.1), colors=[_TEXT], show_labels=True
        ),
        static=True,
    )
    keep = ok if since_s is None else ok & (t > since_s)
    n = int(np.count_nonzero(keep))
    if n:
        rec.send_columns(
            f"{root}/now",
            indexes=_time(t[keep]),
            columns=rr.Points2D.columns(positions=np.column_stack([xs[keep], ys[keep]])),
        )
        rec.log(
            f"{root}/now",
            rr.Points2D.from_fields(radii=rr.Radius.ui_points(5.0), colors=[(255, 255, 255)]),
            static=True,
        )
    return {f"{root}/bucket_height": 1, f"{root}/now": n}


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
) -> int:
    keep = np.ones(times.shape, dtype=bool) if since_s is None else times > since_s
    if not np.any(keep):
        return 0
    idx = np.flatnonzero(keep)
    rec.send_columns(
        path,
        indexes=_time(times[idx]),
        columns=rr.TextLog.columns(
            text=[texts[int(i)] for i in idx], level=[levels[int(i)] for i in idx]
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
            rr.LineStrips2D(strips, colors=colours, labels=labels, radii=rr.Radius.ui_points(1.5)),
            static=True,
        )
        counts["/paper/location/path"] = 1
    rps = cs.reversing()
    if rps:
        rec.log(
            "/paper/location/reversing_points",
            rr.Points2D(
                [[cs.x[p.index], cs.z[p.index]] for p in rps],
                labels=[f"reversing point {p.t_s:.1f} s" for p in rps],
                colors=[(255, 80, 80)],
                radii=rr.Radius.ui_points(6.0),
            ),
            static=True,
        )
        counts["/paper/location/reversing_points"] = len(rps)
    counts |= _log_machine(decoded, cs, rec, since_s)
    counts |= _log_diagram(
        rec,
        "/paper/harmony",
        cs.distance,
        cs.bucket_height,
        cs.t,
        cs,
        db,
        "travelled distance [m]",
        "bucket height [m]",
        since_s,
    )
    counts |= _log_diagram(
        rec,
        "/paper/fig5",
        cs.bucket_angle,
        cs.bucket_height,
        cs.t,
        cs,
        db,
        "bucket angle [deg]",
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
    )
    for name, series in decoded.messages.items():
        if name.startswith("DM1_"):
            times, texts, levels = _dm1_texts(
                np.asarray(series.t_s, dtype=float), dict(series.signals), name, db
            )
            counts[f"/log/dm1/{name}"] = _log_text(
                times, texts, levels, f"/log/dm1/{name}", rec, since_s
            )
    return counts
