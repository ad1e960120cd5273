"""What a loading session achieved, computed from its decoded bus log.

Everything here is derived from frames on the bus (a :class:`~bus.mcaplog.reader.DecodedLog`),
never from model internals, so a log of real ECUs is summarised the same way.

Cycle boundaries: the first cycle starts with the log; a new cycle starts at the first
entry into bucket filling, tilt back or leaving the bank (phases 1, 1a, 2) after a bucket
emptying (phase 6). A cycle is *completed* when the operator's cycle count rose within it
(its bucket was emptied). The return trip (phases 7-10) belongs to the cycle that emptied.

Per cycle (all SI, from the signals named in brackets):

- ``duration_s``; ``distance_m`` = integral of |speed| (VEHICLE_MOTION.Speed);
- ``reversing_point``: where the speed changes sign from reverse to forward, first time
  after leaving the bank (VEHICLE_POSE at that instant);
- ``reverse_distance_m``: distance driven in reverse from leaving the bank to that point;
- ``arrival``: the pose and bucket height when phase 5 ends (entry into 5a or 6);
- ``wait_at_receiver_s``: time spent in phase 5a;
- ``fuel_l`` = integral of LFE1.EngineFuelRate; ``payload_t``: material the receiver
  gained (PAYLOAD.ReceiverPayload increments);
- ``phases``: the phase spans.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import cantools
import numpy as np
from cantools.database.can import Database

LOADING_STARTS = ("P1_BUCKET_FILLING", "P1A_TILT_BACK", "P2_LEAVING_BANK")
EMPTYING = "P6_BUCKET_EMPTYING"
LIFT_AT_RECEIVER = "P5A_LIFT_AT_RECEIVER"
LEAVING_BANK = "P2_LEAVING_BANK"
#: A reverse motion counts when it was faster than this (m/s), to ignore creeping noise.
REVERSE_SPEED_MIN = 0.1


class _Series(Protocol):
    t_s: np.ndarray
    signals: dict[str, np.ndarray]


class _Log(Protocol):
    dbc_text: str
    messages: Any  # Mapping[str, _Series]


@dataclass
class PhaseSpan:
    phase: str
    start_s: float
    end_s: float


@dataclass
class Point:
    x_m: float
    z_m: float


@dataclass
class Arrival:
    x_m: float
    z_m: float
    theta_deg: float
    bucket_height_m: float


@dataclass
class CycleSummary:
    index: int
    completed: bool
    start_s: float
    duration_s: float
    distance_m: float
    reversing_point: Point | None
    reverse_distance_m: float
    arrival: Arrival | None
    wait_at_receiver_s: float
    fuel_l: float
    payload_t: float
    phases: list[PhaseSpan] = field(default_factory=list)


@dataclass
class Totals:
    cycles_completed: int
    tonnes: float
    fuel_l: float
    duration_s: float
    tonnes_per_hour: float
    tonnes_per_litre: float


@dataclass
class SessionSummary:
    cycles: list[CycleSummary]
    totals: Totals

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Signal:
    """A sampled signal with its running integral, for windowed integrals in O(log n)."""

    def __init__(self, t: np.ndarray, v: np.ndarray) -> None:
        self.t = np.asarray(t, dtype=float)
        self.v = np.asarray(v, dtype=float)
        if len(self.t) > 1:
            steps = np.diff(self.t) * (self.v[1:] + self.v[:-1]) / 2.0
            self.cum = np.concatenate(([0.0], np.cumsum(steps)))
        else:
            self.cum = np.zeros(len(self.t))

    def at(self, t: float) -> float:
        return float(np.interp(t, self.t, self.v)) if len(self.t) else math.nan

    def integral(self, t0: float, t1: float) -> float:
        if len(self.t) < 2:
            return 0.0
        return float(np.interp(t1, self.t, self.cum) - np.interp(t0, self.t, self.cum))


def _signal(log: _Log, message: str, signal: str) -> _Signal:
    series = log.messages.get(message)
    if series is None or signal not in series.signals:
        return _Signal(np.zeros(0), np.zeros(0))
    return _Signal(series.t_s, series.signals[signal])


def phase_names(db: Database) -> dict[int, str]:
    phase = db.get_message_by_name("OPERATOR_STATUS").get_signal_by_name("Phase")
    return {int(k): str(v) for k, v in (phase.choices or {}).items()}


def phase_spans(
    t: np.ndarray, raw: np.ndarray, names: dict[int, str], end_s: float
) -> list[PhaseSpan]:
    """Runs of equal phase values as spans; the last one ends at ``end_s``."""
    spans: list[PhaseSpan] = []
    if len(t) == 0:
        return spans
    change = np.flatnonzero(np.diff(raw.astype(np.int64))) + 1
    starts = np.concatenate(([0], change))
    for i, s in enumerate(starts):
        e_time = float(t[starts[i + 1]]) if i + 1 < len(starts) else end_s
        code = int(raw[s])
        spans.append(PhaseSpan(names.get(code, str(code)), float(t[s]), e_time))
    return spans


def _cycle_bounds(spans: Sequence[PhaseSpan], t_start: float, t_end: float) -> list[float]:
    bounds = [t_start]
    emptied = False
    for span in spans:
        if span.phase == EMPTYING:
            emptied = True
        elif emptied and span.phase in LOADING_STARTS:
            bounds.append(span.start_s)
            emptied = False
    bounds.append(t_end)
    return bounds


def _reversing(speed: _Signal, t0: float, t1: float) -> float | None:
    """Time where the speed changes sign from reverse to forward in [t0, t1]."""
    if len(speed.t) < 2:
        return None
    idx = np.flatnonzero((speed.t >= t0) & (speed.t <= t1))
    if len(idx) < 2:
        return None
    v = speed.v[idx]
    reversed_yet = np.maximum.accumulate(v < -REVERSE_SPEED_MIN)
    cross = np.flatnonzero(reversed_yet[:-1] & (v[:-1] < 0.0) & (v[1:] >= 0.0))
    if len(cross) == 0:
        return None
    i = idx[cross[0]]
    ta, tb, va, vb = speed.t[i], speed.t[i + 1], speed.v[i], speed.v[i + 1]
    return float(ta + (tb - ta) * (-va) / (vb - va)) if vb != va else float(ta)


def _count_before(count: _Signal, t: float) -> float:
    """The cycle count in force at ``t`` (0 before the first status frame)."""
    i = int(np.searchsorted(count.t, t, side="left"))
    return float(count.v[i - 1]) if i > 0 else 0.0


def _count_max(count: _Signal, t0: float, t1: float) -> float:
    sel = count.v[(count.t >= t0) & (count.t <= t1)]
    return float(sel.max()) if len(sel) else _count_before(count, t0)


def _positive_increments(sig: _Signal, t0: float, t1: float) -> float:
    idx = np.flatnonzero((sig.t >= t0) & (sig.t < t1))
    if len(idx) == 0:
        return 0.0
    lo = max(int(idx[0]) - 1, 0)
    v = sig.v[lo : int(idx[-1]) + 1]
    return float(np.clip(np.diff(v), 0.0, None).sum())


def summarize(log: _Log) -> SessionSummary:
    """Per-cycle and total figures of a loading session's decoded log."""
    db = cantools.database.load_string(log.dbc_text, database_format="dbc")
    assert isinstance(db, Database)
    names = phase_names(db)
    status = log.messages.get("OPERATOR_STATUS")
    all_t = [s.t_s for s in log.messages.values() if len(s.t_s)]
    if not all_t:
        return SessionSummary([], Totals(0, 0.0, 0.0, 0.0, 0.0, 0.0))
    t_start = float(min(t[0] for t in all_t))
    t_end = float(max(t[-1] for t in all_t))
    if status is None or len(status.t_s) == 0:
        spans: list[PhaseSpan] = []
        count = _Signal(np.zeros(0), np.zeros(0))
    else:
        spans = phase_spans(status.t_s, status.signals["Phase"], names, t_end)
        count = _Signal(status.t_s, status.signals["CycleCount"])

    speed = _signal(log, "VEHICLE_MOTION", "Speed")
    abs_speed = _Signal(speed.t, np.abs(speed.v))
    rev_speed = _Signal(speed.t, np.where(speed.v < 0.0, -speed.v, 0.0))
    fuel_rate = _signal(log, "LFE1", "EngineFuelRate")
    x = _signal(log, "VEHICLE_POSE", "PositionX")
    z = _signal(log, "VEHICLE_POSE", "PositionZ")
    theta_raw = _signal(log, "VEHICLE_POSE", "Orientation")
    theta = _Signal(theta_raw.t, np.degrees(np.unwrap(np.radians(theta_raw.v))))
    height = _signal(log, "IMPLEMENT_STATE", "BucketHeight")
    receiver = _signal(log, "PAYLOAD", "ReceiverPayload")

    bounds = _cycle_bounds(spans, t_start, t_end)
    cycles: list[CycleSummary] = []
    for i, (c0, c1) in enumerate(itertools.pairwise(bounds)):
        mine = [
            PhaseSpan(s.phase, max(s.start_s, c0), min(s.end_s, c1))
            for s in spans
            if s.end_s > c0 and s.start_s < c1
        ]
        completed = _count_before(count, c0) < _count_max(count, c0, c1)
        leave = next((s.start_s for s in mine if s.phase == LEAVING_BANK), c0)
        t_rev = _reversing(speed, leave, c1)
        arrival_t = next((s.start_s for s in mine if s.phase in (LIFT_AT_RECEIVER, EMPTYING)), None)
        cycles.append(
            CycleSummary(
                index=i,
                completed=completed,
                start_s=c0,
                duration_s=c1 - c0,
                distance_m=abs_speed.integral(c0, c1),
                reversing_point=None if t_rev is None else Point(x.at(t_rev), z.at(t_rev)),
                reverse_distance_m=0.0 if t_rev is None else rev_speed.integral(leave, t_rev),
                arrival=None
                if arrival_t is None
                else Arrival(
                    x.at(arrival_t),
                    z.at(arrival_t),
                    _wrap_deg(theta.at(arrival_t)),
                    height.at(arrival_t),
                ),
                wait_at_receiver_s=sum(
                    s.end_s - s.start_s for s in mine if s.phase == LIFT_AT_RECEIVER
                ),
                fuel_l=fuel_rate.integral(c0, c1) / 3600.0,
                payload_t=_positive_increments(receiver, c0, c1) / 1000.0,
                phases=mine,
            )
        )

    tonnes = sum(c.payload_t for c in cycles)
    fuel = fuel_rate.integral(t_start, t_end) / 3600.0
    duration = t_end - t_start
    totals = Totals(
        cycles_completed=sum(c.completed for c in cycles),
        tonnes=tonnes,
        fuel_l=fuel,
        duration_s=duration,
        tonnes_per_hour=tonnes / (duration / 3600.0) if duration > 0 else 0.0,
        tonnes_per_litre=tonnes / fuel if fuel > 0 else 0.0,
    )
    return SessionSummary(cycles, totals)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def format_summary(summary: SessionSummary) -> str:
    """The human-readable table printed at the end of ``loaderbus run``."""
    head = (
        f"{'cycle':>5} {'done':>4} {'time s':>7} {'dist m':>7} {'reverse at (x, z) m':>20} "
        f"{'rev m':>6} {'arrival (x, z) m':>17} {'theta':>6} {'bucket m':>8} "
        f"{'wait s':>6} {'fuel L':>6} {'load t':>6}"
    )
    lines = [head, "-" * len(head)]
    for c in summary.cycles:
        rp = c.reversing_point
        ar = c.arrival
        rev = "-" if rp is None else f"({rp.x_m:6.1f}, {rp.z_m:6.1f})"
        arr = "-" if ar is None else f"({ar.x_m:5.1f}, {ar.z_m:5.1f})"
        lines.append(
            f"{c.index + 1:>5} {'yes' if c.completed else 'no':>4} {c.duration_s:7.1f} "
            f"{c.distance_m:7.1f} {rev:>20} {c.reverse_distance_m:6.1f} {arr:>17} "
            f"{_fmt(None if ar is None else ar.theta_deg, '6.1f'):>6} "
            f"{_fmt(None if ar is None else ar.bucket_height_m, '8.2f'):>8} "
            f"{c.wait_at_receiver_s:6.1f} {c.fuel_l:6.2f} {c.payload_t:6.2f}"
        )
    t = summary.totals
    lines.append("-" * len(head))
    lines.append(
        f"total: {t.tonnes:.2f} t in {t.duration_s:.1f} s with {t.fuel_l:.2f} L: "
        f"{t.tonnes_per_hour:.1f} t/h, {t.tonnes_per_litre:.2f} t/L "
        f"({t.cycles_completed} {'cycle' if t.cycles_completed == 1 else 'cycles'} completed)"
    )
    return "\n".join(lines)
