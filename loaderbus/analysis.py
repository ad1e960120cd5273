"""One analysis of a loading session's decoded bus log, shared by ``summary.json``
(:mod:`loaderbus.summary`) and every view (:mod:`loaderbus.viz`).

Pure functions on numpy arrays and on a decoded log (:class:`DecodedLogLike`, which
``bus.mcaplog.reader.DecodedLog`` satisfies); no wall clock, no I/O. Everything is
derived from frames on the bus, never from model internals, so a log of real ECUs is
analysed the same way.

- :func:`signal_of`: which DBC message and signal carries a ``MachineState`` /
  ``OperatorStatus`` field (:func:`dbc.signals.signal_of`, from the contract's one table).
- :class:`Sampled` / :func:`sampled`: one signal's samples with its running trapezoidal
  integral, for windowed integrals (distance, fuel) in O(log n).
- :func:`travelled_distance`: ``∫|speed| dt``, the harmony diagram's abscissa.
- :func:`reversing_points`: changes of driving direction, with one threshold
  (:data:`REVERSING_SPEED_MPS`).
- :func:`phase_spans`: runs of one operator phase, named with the log's DBC value table.
- :func:`cycle_bounds`: where one loading cycle ends and the next begins.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol

import cantools
import numpy as np
from cantools.database.can import Database

from dbc import contract, signals

FloatArray = np.ndarray

#: A motion counts as driving (in one direction) when its |speed| exceeds this, m/s; slower
#: samples are standing (creep, numerical jitter around a stop). A reversing point is a
#: change of sign between two such motions.
REVERSING_SPEED_MPS = 0.1

#: Phase value names (the DBC's VAL_ of OPERATOR_STATUS.Phase) that start a cycle after
#: an emptying, the emptying itself, the wait at the receiver and leaving the bank.
LOADING_STARTS = ("P1_BUCKET_FILLING", "P1A_TILT_BACK", "P2_LEAVING_BANK")
EMPTYING = "P6_BUCKET_EMPTYING"
LIFT_AT_RECEIVER = "P5A_LIFT_AT_RECEIVER"
LEAVING_BANK = "P2_LEAVING_BANK"
FILLING = "P1_BUCKET_FILLING"


class SeriesLike(Protocol):
    """One DBC message's decoded samples (``bus.mcaplog.reader.MessageSeries``)."""

    @property
    def t_s(self) -> np.ndarray: ...

    @property
    def signals(self) -> Mapping[str, np.ndarray]: ...


class DecodedLogLike(Protocol):
    """What the analysis reads of a decoded log: its DBC text and messages by name."""

    @property
    def dbc_text(self) -> str: ...

    @property
    def messages(self) -> Mapping[str, SeriesLike]: ...


# --- the log's DBC -------------------------------------------------------------------------


@lru_cache(maxsize=8)
def database_from_text(dbc_text: str) -> Database:
    """The cantools database of a log's DBC text (the contract when the text is empty)."""
    if not dbc_text:
        return contract.load_database()
    db = cantools.database.load_string(dbc_text, database_format="dbc", strict=False)
    assert isinstance(db, Database)
    return db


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


# --- which signal carries which field: the contract's one table ---------------------------

signal_of = signals.signal_of


# --- sampled signals ------------------------------------------------------------------------


class Sampled:
    """One signal's samples ``(t, v)`` (t ascending, s) with its running trapezoidal
    integral, so that any windowed integral is two interpolations."""

    def __init__(self, t: np.ndarray, v: np.ndarray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.v = np.asarray(v, dtype=float)
        self.cum = np.zeros(self.t.shape)
        if self.t.size > 1:
            steps = np.diff(self.t) * (self.v[1:] + self.v[:-1]) / 2.0
            self.cum[1:] = np.cumsum(steps)

    def __len__(self) -> int:
        return int(self.t.size)

    def at(self, t: float) -> float:
        """The value at ``t``, linearly interpolated (NaN without samples)."""
        return float(np.interp(t, self.t, self.v)) if self.t.size else float("nan")

    def integral(self, t0: float, t1: float) -> float:
        """``∫ v dt`` over [t0, t1] (trapezoidal between samples, 0 outside them)."""
        if self.t.size < 2:
            return 0.0
        return float(np.interp(t1, self.t, self.cum) - np.interp(t0, self.t, self.cum))

    def map(self, values: np.ndarray) -> Sampled:
        """The same sample times with other values (e.g. |v|)."""
        return Sampled(self.t, values)


def sampled(log: DecodedLogLike, field: str) -> Sampled:
    """The samples of a field (:func:`signal_of`) in ``log``; empty when not logged."""
    message, signal = signal_of(field)
    series = log.messages.get(message)
    if series is None or signal not in series.signals:
        return Sampled(np.zeros(0), np.zeros(0))
    return Sampled(series.t_s, series.signals[signal])


def log_span(log: DecodedLogLike) -> tuple[float, float] | None:
    """(first, last) sample time over every message of the log; None if it is empty."""
    times = [np.asarray(s.t_s, dtype=float) for s in log.messages.values() if len(s.t_s)]
    if not times:
        return None
    return float(min(t[0] for t in times)), float(max(t[-1] for t in times))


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


def unwrap_deg(angle_deg: np.ndarray) -> FloatArray:
    """A heading without the jumps at ±180 deg (for interpolation)."""
    return np.degrees(np.unwrap(np.radians(np.asarray(angle_deg, dtype=float))))


def wrap_deg(angle: float) -> float:
    """``angle`` in [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def travelled_distance(t_s: np.ndarray, speed_mps: np.ndarray) -> FloatArray:
    """Cumulative travelled distance ``∫|v| dt`` (trapezoidal), m; NaN speeds count as 0."""
    speed = np.abs(np.nan_to_num(np.asarray(speed_mps, dtype=float)))
    return Sampled(t_s, speed).cum


# --- reversing points -----------------------------------------------------------------------


@dataclass(frozen=True)
class ReversingPoint:
    """A change of driving direction between two motions faster than the threshold.

    ``t_s``: when the speed crossed zero, the first time after the last sample of the
    old motion (linearly interpolated; with a standstill between the motions, the moment
    the machine stopped), i.e. where the machine was when it reversed. ``index``: the
    first sample at or after that crossing (the machine's position there is the point).
    """

    index: int
    t_s: float
    to_forward: bool  # True: reverse -> forward (the V-cycle's cusp before the receiver)


def reversing_points(
    t_s: np.ndarray, speed_mps: np.ndarray, moving_mps: float = REVERSING_SPEED_MPS
) -> list[ReversingPoint]:
    """Direction changes of the signed speed (NaN counts as standing), ignoring motions
    not faster than ``moving_mps`` (default :data:`REVERSING_SPEED_MPS`)."""
    t = np.asarray(t_s, dtype=float)
    v = np.nan_to_num(np.asarray(speed_mps, dtype=float))
    moving = np.flatnonzero(np.abs(v) > moving_mps)
    points: list[ReversingPoint] = []
    if moving.size < 2:
        return points
    signs = np.sign(v[moving])
    for k in np.flatnonzero(signs[1:] != signs[:-1]):
        i0, i1, old = int(moving[k]), int(moving[k + 1]), float(signs[k])
        # first sample after i0 that is no longer moving in the old direction
        j = i0 + 1 + int(np.argmax(old * v[i0 + 1 : i1 + 1] <= 0.0))
        va, vb = v[j - 1], v[j]
        frac = va / (va - vb) if va != vb else 0.0
        t_cross = float(t[j - 1] + (t[j] - t[j - 1]) * frac)
        points.append(ReversingPoint(index=j, t_s=t_cross, to_forward=old < 0))
    return points


# --- operator phases and cycles -------------------------------------------------------------


@dataclass(frozen=True)
class PhaseSpan:
    """A contiguous run of one operator phase, [start_s, end_s)."""

    raw: int
    start_s: float
    end_s: float
    name: str  # DBC value name, e.g. "P5_TOWARDS_RECEIVER"

    @property
    def phase(self) -> str:
        """The phase's DBC value name (as ``summary.json`` calls it)."""
        return self.name

    @property
    def label(self) -> str:
        return phase_label(self.raw)

    def clipped(self, t0: float, t1: float) -> PhaseSpan:
        return dataclasses.replace(self, start_s=max(self.start_s, t0), end_s=min(self.end_s, t1))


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


def phase_names(db: Database | None = None) -> dict[int, str]:
    """Raw Phase value -> DBC value name (of ``db``, default the contract)."""
    message, signal = signal_of("phase")
    return value_names(db or contract.load_database(), message, signal)


def phase_spans(
    t_s: np.ndarray,
    phase_raw: np.ndarray,
    db: Database | None = None,
    end_s: float | None = None,
) -> list[PhaseSpan]:
    """Runs of equal phase, named from ``db`` (the log's DBC; default the contract); the
    last span ends at ``end_s`` (default: the last sample's time)."""
    names = phase_names(db)
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(phase_raw).astype(np.int64)
    spans: list[PhaseSpan] = []
    if t.size == 0:
        return spans
    starts = np.concatenate([[0], np.flatnonzero(p[1:] != p[:-1]) + 1])
    ends = [float(t[i]) for i in starts[1:]] + [float(t[-1]) if end_s is None else end_s]
    for s, e in zip(starts, ends, strict=True):
        raw = int(p[s])
        spans.append(PhaseSpan(raw, float(t[s]), e, names.get(raw, str(raw))))
    return spans


def log_phase_spans(log: DecodedLogLike, end_s: float | None = None) -> list[PhaseSpan]:
    """The phase spans of a log, named from the log's own DBC."""
    phase = sampled(log, "phase")
    return phase_spans(phase.t, phase.v, database_from_text(log.dbc_text), end_s)


def cycle_bounds(spans: Sequence[PhaseSpan], t_start: float, t_end: float) -> list[float]:
    """Cycle boundaries [t_start, ..., t_end]: a new cycle starts at the first entry into
    bucket filling, tilt back or leaving the bank (:data:`LOADING_STARTS`) after a bucket
    emptying; the return trip belongs to the cycle that emptied."""
    bounds = [t_start]
    emptied = False
    for span in spans:
        if span.name == EMPTYING:
            emptied = True
        elif emptied and span.name in LOADING_STARTS:
            bounds.append(span.start_s)
            emptied = False
    bounds.append(t_end)
    return bounds


def count_before(count: Sampled, t: float) -> float:
    """The counter value in force at ``t`` (0 before its first sample)."""
    i = int(np.searchsorted(count.t, t, side="left"))
    return float(count.v[i - 1]) if i > 0 else 0.0


def count_max(count: Sampled, t0: float, t1: float) -> float:
    """The highest counter value in [t0, t1] (the one in force if it has no sample there)."""
    sel = count.v[(count.t >= t0) & (count.t <= t1)]
    return float(sel.max()) if sel.size else count_before(count, t0)


def positive_increments(sig: Sampled, t0: float, t1: float) -> float:
    """Sum of the rises of a counter-like signal within [t0, t1) (from the sample before)."""
    idx = np.flatnonzero((sig.t >= t0) & (sig.t < t1))
    if idx.size == 0:
        return 0.0
    lo = max(int(idx[0]) - 1, 0)
    v = sig.v[lo : int(idx[-1]) + 1]
    return float(np.clip(np.diff(v), 0.0, None).sum())
