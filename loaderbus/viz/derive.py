"""The quantities of the paper's figures, on one simulated-time base, from a decoded log.

The analysis (travelled distance, reversing points, phase spans named from the log's
DBC, which signal carries which field) is :mod:`loaderbus.analysis`, the same one that
``summary.json`` comes from; its names are re-exported here for the views. This module
adds what only drawing needs:

- :func:`cycle_series`: every plotted quantity held on one common time base;
- :func:`controls`: Fig. 13's control inputs, read with ``dbc.signals``;
- :func:`workplace_of`, :func:`theoretical_path`: the run's site and Eq. 5-7 path;
- :func:`frame_outlines`: the loader's two frames drawn at a pose and articulation;
- :func:`segments_by_phase`, :func:`phase_colour`: phase colouring.

Enum values are looked up by their DBC value names, never as a second table of raw numbers.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from cantools.database.can import Database

from dbc import contract, signals
from dbc import workplace as workplace_mod
from loaderbus.analysis import (
    REVERSING_SPEED_MPS,
    DecodedLogLike,
    PhaseSpan,
    ReversingPoint,
    SeriesLike,
    database_from_text,
    hold,
    phase_label,
    phase_number,
    phase_spans,
    raw_of,
    reversing_points,
    signal_of,
    travelled_distance,
    value_names,
)
from operator_ecu import geometry

__all__ = [
    "REVERSING_SPEED_MPS",
    "CycleSeries",
    "LogLike",
    "PhaseSpan",
    "ReversingPoint",
    "SeriesLike",
    "cycle_series",
    "database_from_text",
    "hold",
    "phase_label",
    "phase_number",
    "phase_spans",
    "raw_of",
    "reversing_points",
    "travelled_distance",
    "value_names",
]

log = logging.getLogger(__name__)

FloatArray = np.ndarray

#: Name of the operator phase message and signal (DBC), as dbc.signals maps them.
PHASE_MESSAGE, PHASE_SIGNAL = signal_of("phase")
#: Speed up to which the machine counts as standing (the analysis' one threshold), m/s.
STANDING_SPEED_MPS = REVERSING_SPEED_MPS


class LogLike(DecodedLogLike, Protocol):
    """A decoded log (``bus.mcaplog.reader.DecodedLog``): what every view reads."""

    @property
    def config(self) -> Mapping[str, Any]: ...


# --- one time base for every figure ---------------------------------------------------------

#: (attribute of :class:`CycleSeries`, field of ``dbc.signals`` carried on the bus) of the
#: held quantities; the DBC message and signal come from :func:`loaderbus.analysis.signal_of`.
_HELD: tuple[tuple[str, str], ...] = (
    ("x", "x_m"),
    ("z", "z_m"),
    ("theta", "theta_deg"),
    ("speed", "speed_mps"),
    ("articulation", "articulation_deg"),
    ("bucket_height", "bucket_height_m"),
    ("bucket_angle", "bucket_angle_deg"),
    ("engine_speed", "engine_speed_rpm"),
    ("fuel_rate", "fuel_rate_lph"),
    ("bucket_payload", "bucket_payload_kg"),
    ("phase_raw", "phase"),
)

#: Figure 13's control inputs: attribute -> (label, unit).
CONTROL_SIGNALS: dict[str, tuple[str, str]] = {
    "throttle": ("throttle", "%"),
    "brake": ("brake", "%"),
    "steering": ("steering", "%"),
    "lift": ("lift (+ raise)", "%"),
    "tilt": ("tilt (+ roll back)", "%"),
    "direction": ("direction (+1 fwd, -1 rev)", "1"),
}


@dataclass
class CycleSeries:
    """Every plotted quantity, held on one simulated-time base ``t`` (s).

    Units are the DBC's: m, deg, m/s, rpm, L/h, kg, %; ``lift``/``tilt`` are signed lever
    deflections in % (+ raise / + roll back, as ``dbc.signals`` defines), ``direction`` is
    +1 forward, 0 neutral, -1 reverse; ``distance`` is the travelled distance, m.
    """

    t: FloatArray
    x: FloatArray
    z: FloatArray
    theta: FloatArray
    speed: FloatArray
    articulation: FloatArray
    bucket_height: FloatArray
    bucket_angle: FloatArray
    engine_speed: FloatArray
    fuel_rate: FloatArray
    bucket_payload: FloatArray
    throttle: FloatArray
    brake: FloatArray
    steering: FloatArray
    lift: FloatArray
    tilt: FloatArray
    direction: FloatArray
    phase_raw: FloatArray
    distance: FloatArray
    #: The log's DBC (phase names); None: the contract.
    db: Database | None = None
    #: The reversing points found on the logged speed samples (as ``summary.json`` finds
    #: them), indexed onto ``t``; None: found on the held speed.
    reversals: list[ReversingPoint] | None = None

    def __len__(self) -> int:
        return int(self.t.size)

    def spans(self, db: Database | None = None) -> list[PhaseSpan]:
        """The phase spans, named from ``db`` or the log's DBC."""
        ok = ~np.isnan(self.phase_raw)
        return phase_spans(self.t[ok], self.phase_raw[ok].astype(int), db or self.db)

    def window(self, t0: float, t1: float) -> CycleSeries:
        """The part with ``t0 <= t < t1`` (one cycle): every per-sample array cut, the
        travelled distance counted from the window's start, the reversing points inside
        it re-indexed."""
        keep = (self.t >= t0) & (self.t < t1)
        idx = np.flatnonzero(keep)
        n = int(self.t.size)
        cut: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.shape == (n,):
                cut[f.name] = v[keep]
        if idx.size and cut["distance"].size:
            cut["distance"] = cut["distance"] - np.nan_to_num(cut["distance"][0])
        reversals = None
        if self.reversals is not None:
            first = int(idx[0]) if idx.size else 0
            reversals = [
                dataclasses.replace(p, index=p.index - first)
                for p in self.reversals
                if idx.size and idx[0] <= p.index <= idx[-1]
            ]
        return dataclasses.replace(self, reversals=reversals, **cut)

    def reversing(self) -> list[ReversingPoint]:
        """Direction changes (:func:`loaderbus.analysis.reversing_points`), ``index`` into ``t``."""
        if self.reversals is not None:
            return list(self.reversals)
        return reversing_points(self.t, self.speed)


def _signal(log: LogLike, field: str) -> tuple[np.ndarray, np.ndarray] | None:
    message, signal = signal_of(field)
    series = log.messages.get(message)
    if series is None or signal not in series.signals:
        return None
    return np.asarray(series.t_s, dtype=float), np.asarray(series.signals[signal])


def controls(decoded: LogLike, t: np.ndarray, db: Database | None = None) -> dict[str, FloatArray]:
    """Fig. 13's control inputs (:data:`CONTROL_SIGNALS`) held on the time base ``t``.

    Read with :func:`dbc.signals.controls_arrays_from_values`, the same mapping the plant
    applies to the frames (one definition of which signal carries which control and of
    the BJM1 side logic); levers and pedals in % (100 x the ``Controls`` fraction),
    direction +1 / 0 / -1. NaN where the carrying message is missing or not yet seen.
    """
    db = db or database_from_text(decoded.dbc_text)
    present = {
        m: decoded.messages[m].signals for m in signals.CONTROL_MESSAGES if m in decoded.messages
    }
    out = {attr: np.full(t.shape, np.nan) for attr in CONTROL_SIGNALS}
    try:
        per_message = signals.controls_arrays_from_values(present, db)
    except KeyError as e:  # a log from another DBC version: no control inputs
        log.warning("control inputs not plotted: signal %s missing in the log", e)
        return out
    for message, fields in per_message.items():
        t_src = np.asarray(decoded.messages[message].t_s, dtype=float)
        for attr, (_, unit) in CONTROL_SIGNALS.items():
            if attr in fields:  # a "%" is 100 x the Controls fraction; direction as is
                scale = 100.0 if unit == "%" else 1.0
                out[attr] = hold(t_src, fields[attr] * scale, t)
    return out


def time_base(log: LogLike) -> FloatArray:
    """Sorted union of the sample times of every message the figures use."""
    parts = [
        np.asarray(log.messages[m].t_s, dtype=float) for m in _used_messages() if m in log.messages
    ]
    if not parts:
        return np.zeros(0)
    return np.unique(np.concatenate(parts))


def _used_messages() -> list[str]:
    return sorted({signal_of(f)[0] for _, f in _HELD} | set(signals.CONTROL_MESSAGES))


def cycle_series(log: LogLike) -> CycleSeries:
    """The figures' quantities on one time base (zero-order hold of each message)."""
    db = database_from_text(log.dbc_text)
    t = time_base(log)
    held: dict[str, FloatArray] = {}
    for attr, name in _HELD:
        s = _signal(log, name)
        held[attr] = np.full(t.shape, np.nan) if s is None else hold(s[0], s[1], t)
    motion = _signal(log, "speed_mps")
    reversals: list[ReversingPoint] = []
    if motion is None or motion[0].size == 0:
        distance = np.full(t.shape, np.nan)
    else:
        d_native = travelled_distance(motion[0], motion[1])
        distance = np.interp(t, motion[0], d_native, left=np.nan)
        for p in reversing_points(motion[0], motion[1]):
            # the first sample of the common base at or after the logged sample p.index
            i = min(int(np.searchsorted(t, motion[0][p.index], side="left")), t.size - 1)
            reversals.append(dataclasses.replace(p, index=i))
    return CycleSeries(
        t=t, distance=distance, db=db, reversals=reversals, **controls(log, t, db), **held
    )


# --- workplace and machine geometry ---------------------------------------------------------


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def workplace_of(log: LogLike) -> workplace_mod.Workplace:
    """The run's workplace: the log's ``config["workplace"]`` over the default file."""
    values = _deep_merge(workplace_mod.load_values(), log.config.get("workplace", {}) or {})
    return workplace_mod.Workplace.from_values(values)


def theoretical_path(a: float, b: float, n: int = 200) -> FloatArray | None:
    """The paper's theoretical V path (Eq. 5-7) as an (n, 2) array of (x, z), from
    ``operator_ecu.geometry`` (the operator engineer's Eq. 1-11)."""
    path = np.asarray(geometry.theoretical_path(a, b, n), dtype=float)
    if path.ndim != 2 or path.shape[1] < 2:
        raise ValueError(f"theoretical_path returned shape {path.shape}, expected (n, 2)")
    return path[:, :2]


@dataclass(frozen=True)
class FrameGeometry:
    """Plan-view dimensions of an articulated loader, m (drawing only)."""

    hinge_to_front_axle: float
    hinge_to_rear_axle: float
    front_overhang: float  # front axle to bucket cutting edge
    rear_overhang: float  # rear axle to counterweight
    width: float  # frame (tyre) width
    bucket_width: float
    source: str


#: Stated default when the plant configuration carries no frame geometry: a 20-25 t loader.
DEFAULT_FRAME = FrameGeometry(
    hinge_to_front_axle=1.8,
    hinge_to_rear_axle=1.8,
    front_overhang=2.9,
    rear_overhang=2.3,
    width=2.9,
    bucket_width=3.2,
    source="default: estimate for a 20-25 t wheel loader (wheelbase 3.6 m, width 2.9 m)",
)

#: Where the plant configuration (``plant_ecu/machine.toml`` values) carries the frame
#: geometry: field -> dotted key.
_FRAME_KEYS: dict[str, str] = {
    "hinge_to_front_axle": "chassis.front_to_hinge",
    "hinge_to_rear_axle": "chassis.hinge_to_rear",
    "rear_overhang": "chassis.rear_overhang",
    "width": "chassis.width",
    "bucket_width": "bucket.width",
}


def frame_geometry(plant: Mapping[str, Any] | None) -> FrameGeometry:
    """Frame dimensions from the plant config (:data:`_FRAME_KEYS`), else
    :data:`DEFAULT_FRAME` for the missing ones."""
    found: dict[str, float] = {}
    for field_name, dotted in _FRAME_KEYS.items():
        node: Any = plant or {}
        for part in dotted.split("."):
            node = node.get(part) if isinstance(node, Mapping) else None
        if isinstance(node, int | float) and not isinstance(node, bool):
            found[field_name] = float(node)
    if not found:
        return DEFAULT_FRAME
    base: dict[str, Any] = asdict(DEFAULT_FRAME) | found
    base["source"] = f"plant config ({', '.join(sorted(found))}); others {DEFAULT_FRAME.source}"
    return FrameGeometry(**base)


def heading(theta_deg: np.ndarray | float) -> np.ndarray:
    """Unit vector(s) of the facing direction: theta = 0 faces -x, 90 deg faces -z."""
    th = np.radians(np.asarray(theta_deg, dtype=float))
    return np.stack([-np.cos(th), -np.sin(th)], axis=-1)


def frame_outlines(
    x: float, z: float, theta_deg: float, articulation_deg: float, geo: FrameGeometry
) -> dict[str, FloatArray]:
    """Closed outlines ((k, 2) arrays of x, z) of the front frame with bucket, and the rear
    frame, at front axle centre (x, z), front heading theta and articulation (front frame
    relative to rear, + counter-clockwise)."""
    pos = np.array([x, z], dtype=float)
    f = heading(theta_deg)
    r = heading(theta_deg - articulation_deg)
    hinge = pos - geo.hinge_to_front_axle * f

    def box(
        origin: np.ndarray, fwd: np.ndarray, ahead: float, behind: float, w: float
    ) -> FloatArray:
        side = np.array([-fwd[1], fwd[0]])
        corners = [
            origin + ahead * fwd + w / 2 * side,
            origin + ahead * fwd - w / 2 * side,
            origin - behind * fwd - w / 2 * side,
            origin - behind * fwd + w / 2 * side,
        ]
        return np.array([*corners, corners[0]])

    bucket_depth = 0.9
    return {
        "front": box(pos, f, geo.front_overhang - bucket_depth, geo.hinge_to_front_axle, geo.width),
        "bucket": box(
            pos + (geo.front_overhang - bucket_depth / 2) * f,
            f,
            bucket_depth / 2,
            bucket_depth / 2,
            geo.bucket_width,
        ),
        "rear": box(hinge, r, 0.0, geo.hinge_to_rear_axle + geo.rear_overhang, geo.width),
    }


def segments_by_phase(
    values: Sequence[np.ndarray], phase_raw: np.ndarray
) -> list[tuple[int, list[np.ndarray]]]:
    """Split parallel arrays at phase changes; each piece includes the next piece's first
    sample so that a plotted line stays connected. NaN phases are dropped."""
    p = np.asarray(phase_raw, dtype=float)
    ok = np.flatnonzero(~np.isnan(p))
    out: list[tuple[int, list[np.ndarray]]] = []
    if ok.size == 0:
        return out
    pv = p[ok]
    cuts = np.concatenate([[0], np.flatnonzero(pv[1:] != pv[:-1]) + 1, [ok.size]])
    for s, e in itertools.pairwise(cuts):
        idx = ok[s : min(e + 1, ok.size)]
        out.append((int(pv[s]), [np.asarray(v)[idx] for v in values]))
    return out


#: Phase colours (RGB 0-255), assigned in the order of the DBC's Phase values so that a
#: phase has the same colour in every view and every run (a palette, not a contract).
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (127, 127, 127),
    (31, 119, 180),
    (174, 199, 232),
    (255, 127, 14),
    (255, 187, 120),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (197, 176, 213),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (158, 218, 229),
    (82, 84, 163),
    (99, 121, 57),
)


def phase_colour(raw: int, db: Database | None = None) -> tuple[int, int, int]:
    """The colour of a phase (raw OPERATOR_STATUS.Phase value), RGB 0-255."""
    order = sorted(value_names(db or contract.load_database(), PHASE_MESSAGE, PHASE_SIGNAL))
    i = order.index(raw) if raw in order else len(order)
    return _PALETTE[i % len(_PALETTE)]
