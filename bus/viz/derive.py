"""Derived quantities of a loading cycle, as the paper plots them.

Pure functions on numpy arrays and on a decoded log (:class:`LogLike`, which
``bus.mcaplog.reader.DecodedLog`` satisfies); no wall clock, no I/O.

- :func:`travelled_distance`: the machine harmony diagram's abscissa, ``∫|speed| dt``
  (paper Fig. 4/14: "integrated machine speed").
- :func:`reversing_points`: where the signed speed changes sign (the cusp of the V-pattern,
  paper Fig. 10a; Fig. 16/17 compare where it lies).
- :func:`phase_spans`: contiguous runs of one operator phase (OPERATOR_STATUS.Phase, raw =
  10 x phase number + sub-phase), labelled with the DBC's value names.
- :func:`cycle_series`: the quantities of every figure on one common simulated-time base.
- :func:`frame_outlines`: the loader's two frames drawn at a pose and articulation.

Signal names are the DBC's; enum values are looked up by their DBC value names, never as
a second table of raw numbers. The control inputs are read with ``bus.signals`` (the one
mapping of which signal carries which control), not re-derived here.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any, Protocol

import cantools
import numpy as np
from cantools.database.can import Database

from bus import contract, signals
from bus import workplace as workplace_mod

log = logging.getLogger(__name__)

FloatArray = np.ndarray

#: Name of the operator phase message and signal (DBC).
PHASE_MESSAGE, PHASE_SIGNAL = "OPERATOR_STATUS", "Phase"
#: Speed below which the machine counts as standing when looking for reversing points, m/s.
STANDING_SPEED_MPS = 0.05


class SeriesLike(Protocol):
    """One DBC message's decoded samples (``bus.mcaplog.reader.MessageSeries``)."""

    @property
    def t_s(self) -> np.ndarray: ...

    @property
    def signals(self) -> Mapping[str, np.ndarray]: ...


class LogLike(Protocol):
    """A decoded log (``bus.mcaplog.reader.DecodedLog``): what every view reads."""

    @property
    def dbc_text(self) -> str: ...

    @property
    def config(self) -> Mapping[str, Any]: ...

    @property
    def messages(self) -> Mapping[str, SeriesLike]: ...


@lru_cache(maxsize=8)
def database_from_text(dbc_text: str) -> Database:
    """The cantools database of a log's DBC text (the contract when the text is empty)."""
    if not dbc_text:
        return contract.load_database()
    db = cantools.database.load_string(dbc_text, database_format="dbc", strict=False)
    assert isinstance(db, Database)
    return db


def hold(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> FloatArray:
    """Zero-order hold of samples ``(t_src, v_src)`` at times ``t`` (NaN before the first)."""
    t_src = np.asarray(t_src, dtype=float)
    v = np.asarray(v_src, dtype=float)
    out = np.full(np.shape(t), np.nan)
    if t_src.size == 0:
        return out
    idx = np.searchsorted(t_src, t, side="right") - 1
    ok = idx >= 0
    out[ok] = v[idx[ok]]
    return out


def travelled_distance(t_s: np.ndarray, speed_mps: np.ndarray) -> FloatArray:
    """Cumulative travelled distance ``∫|v| dt`` (trapezoidal), m; NaN speeds count as 0."""
    t = np.asarray(t_s, dtype=float)
    v = np.abs(np.nan_to_num(np.asarray(speed_mps, dtype=float)))
    out = np.zeros(t.shape)
    if t.size > 1:
        out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))
    return out


@dataclass(frozen=True)
class ReversingPoint:
    """A change of driving direction: the sample of least |speed| between the two motions."""

    index: int
    t_s: float
    to_forward: bool  # True: reverse -> forward (the V-cycle's cusp before the receiver)


def reversing_points(
    t_s: np.ndarray, speed_mps: np.ndarray, standing_mps: float = STANDING_SPEED_MPS
) -> list[ReversingPoint]:
    """Direction changes of the signed speed, ignoring standstill jitter below ``standing_mps``."""
    t = np.asarray(t_s, dtype=float)
    v = np.nan_to_num(np.asarray(speed_mps, dtype=float))
    moving = np.flatnonzero(np.abs(v) > standing_mps)
    points: list[ReversingPoint] = []
    if moving.size < 2:
        return points
    signs = np.sign(v[moving])
    for k in np.flatnonzero(signs[1:] != signs[:-1]):
        i0, i1 = int(moving[k]), int(moving[k + 1])
        i = i0 + int(np.argmin(np.abs(v[i0 : i1 + 1])))
        points.append(ReversingPoint(index=i, t_s=float(t[i]), to_forward=bool(signs[k + 1] > 0)))
    return points


@dataclass(frozen=True)
class PhaseSpan:
    """A contiguous run of one operator phase, [start_s, end_s)."""

    raw: int
    start_s: float
    end_s: float
    name: str  # DBC value name, e.g. "P5_TOWARDS_RECEIVER"

    @property
    def label(self) -> str:
        return phase_label(self.raw)


def phase_label(raw: int) -> str:
    """The paper's phase number for a raw Phase value: 50 -> "5", 51 -> "5a"; else the raw."""
    if 0 <= raw < 250:
        number, sub = divmod(int(raw), 10)
        return f"{number}{chr(ord('a') + sub - 1) if sub else ''}"
    return str(raw)


def phase_number(raw: np.ndarray) -> FloatArray:
    """Phase as a plottable number (raw / 10: 5a -> 5.1); NaN for the special values >= 250."""
    r = np.asarray(raw, dtype=float)
    return np.where(r < 250, r / 10.0, np.nan)


def value_names(db: Database, message: str, signal: str) -> dict[int, str]:
    """Raw value -> DBC value name of an enum signal ({} if it has none)."""
    choices: Mapping[Any, Any] = (
        db.get_message_by_name(message).get_signal_by_name(signal).choices or {}
    )
    return {int(k): str(v) for k, v in choices.items()}


def raw_of(db: Database, message: str, signal: str, name: str) -> int:
    """The raw value of a DBC value name (KeyError if the DBC does not define it)."""
    for raw, n in value_names(db, message, signal).items():
        if n == name:
            return raw
    raise KeyError(f"{message}.{signal} has no value {name!r}")


def phase_spans(
    t_s: np.ndarray, phase_raw: np.ndarray, db: Database | None = None
) -> list[PhaseSpan]:
    """Runs of equal phase; the last span ends at the last sample's time."""
    db = db or contract.load_database()
    names = value_names(db, PHASE_MESSAGE, PHASE_SIGNAL)
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(phase_raw)
    spans: list[PhaseSpan] = []
    if t.size == 0:
        return spans
    starts = np.concatenate([[0], np.flatnonzero(p[1:] != p[:-1]) + 1])
    ends = np.concatenate([starts[1:], [t.size - 1]])
    for s, e in zip(starts, ends, strict=True):
        raw = int(p[s])
        spans.append(PhaseSpan(raw, float(t[s]), float(t[e]), names.get(raw, str(raw))))
    return spans


# --- one time base for every figure ---------------------------------------------------------

#: (attribute, message, signal) of the held quantities in :class:`CycleSeries`.
_HELD: tuple[tuple[str, str, str], ...] = (
    ("x", "VEHICLE_POSE", "PositionX"),
    ("z", "VEHICLE_POSE", "PositionZ"),
    ("theta", "VEHICLE_POSE", "Orientation"),
    ("speed", "VEHICLE_MOTION", "Speed"),
    ("articulation", "VEHICLE_MOTION", "ArticulationAngle"),
    ("bucket_height", "IMPLEMENT_STATE", "BucketHeight"),
    ("bucket_angle", "IMPLEMENT_STATE", "BucketAngle"),
    ("engine_speed", "EEC1", "EngineSpeed"),
    ("fuel_rate", "LFE1", "EngineFuelRate"),
    ("bucket_payload", "PAYLOAD", "BucketPayload"),
    ("phase_raw", PHASE_MESSAGE, PHASE_SIGNAL),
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
    deflections in % (+ raise / + roll back, as ``bus.signals`` defines), ``direction`` is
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

    def __len__(self) -> int:
        return int(self.t.size)

    def spans(self, db: Database | None = None) -> list[PhaseSpan]:
        ok = ~np.isnan(self.phase_raw)
        return phase_spans(self.t[ok], self.phase_raw[ok].astype(int), db)

    def reversing(self) -> list[ReversingPoint]:
        return reversing_points(self.t, self.speed)


def _signal(log: LogLike, message: str, signal: str) -> tuple[np.ndarray, np.ndarray] | None:
    series = log.messages.get(message)
    if series is None or signal not in series.signals:
        return None
    return np.asarray(series.t_s, dtype=float), np.asarray(series.signals[signal])


def controls(decoded: LogLike, t: np.ndarray, db: Database | None = None) -> dict[str, FloatArray]:
    """Fig. 13's control inputs (:data:`CONTROL_SIGNALS`) held on the time base ``t``.

    Read with :func:`bus.signals.controls_arrays_from_values`, the same mapping the plant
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
    return sorted({m for _, m, _ in _HELD} | set(signals.CONTROL_MESSAGES))


def cycle_series(log: LogLike) -> CycleSeries:
    """The figures' quantities on one time base (zero-order hold of each message)."""
    db = database_from_text(log.dbc_text)
    t = time_base(log)
    held: dict[str, FloatArray] = {}
    for attr, message, signal in _HELD:
        s = _signal(log, message, signal)
        held[attr] = np.full(t.shape, np.nan) if s is None else hold(s[0], s[1], t)
    motion = _signal(log, "VEHICLE_MOTION", "Speed")
    if motion is None or motion[0].size == 0:
        distance = np.full(t.shape, np.nan)
    else:
        d_native = travelled_distance(motion[0], motion[1])
        distance = np.interp(t, motion[0], d_native, left=np.nan)
    return CycleSeries(t=t, distance=distance, **controls(log, t, db), **held)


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
    ``operator_ecu.geometry``; None while that module does not provide it."""
    try:
        from operator_ecu import geometry  # the operator engineer's Eq. 1-11
    except ImportError:
        log.info("operator_ecu.geometry is not available: no theoretical path")
        return None
    fn = getattr(geometry, "theoretical_path", None)
    if fn is None:
        log.info("operator_ecu.geometry has no theoretical_path: no theoretical path")
        return None
    path = np.asarray(fn(a, b, n), dtype=float)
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
