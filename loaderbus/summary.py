"""What a loading session achieved, computed from its decoded bus log.

Everything here is derived from frames on the bus (a :class:`~bus.mcaplog.reader.DecodedLog`),
never from model internals, so a log of real ECUs is summarised the same way. The
analysis itself (sampled signals, phase spans, reversing points, cycle boundaries) is
:mod:`loaderbus.analysis`, the same one every view draws; this module only puts it into the
per-cycle figures of ``summary.json``.

Cycle boundaries: the first cycle starts with the log; a new cycle starts at the first
entry into bucket filling, tilt back or leaving the bank (phases 1, 1a, 2) after a bucket
emptying (phase 6). A cycle is *completed* when the operator's cycle count rose within it
(its bucket was emptied). The return trip (phases 7-10) belongs to the cycle that emptied.

Per cycle (all SI, from the signals named in brackets):

- ``duration_s``; ``distance_m`` = integral of |speed| (VEHICLE_MOTION.Speed);
- ``reversing_point``: where the speed changes sign from reverse to forward, first time
  after leaving the bank (VEHICLE_POSE at that instant; motions not faster than
  :data:`loaderbus.analysis.REVERSING_SPEED_MPS` count as standing);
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
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from loaderbus import analysis, gaps
from loaderbus.analysis import DecodedLogLike, PhaseSpan

#: A reverse motion counts when it was faster than this, m/s (the analysis' one threshold).
REVERSE_SPEED_MIN = analysis.REVERSING_SPEED_MPS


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

    def to_dict(self) -> dict[str, Any]:
        """The cycle as ``summary.json`` documents it (phases as name, start, end)."""
        out = {f: getattr(self, f) for f in self.__dataclass_fields__ if f != "phases"}
        for key in ("reversing_point", "arrival"):
            if out[key] is not None:
                out[key] = asdict(out[key])
        out["phases"] = [
            {"phase": p.name, "start_s": p.start_s, "end_s": p.end_s} for p in self.phases
        ]
        return out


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
    link_gaps: list[gaps.LinkGap] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``: ``cycles`` (see :meth:`CycleSummary.to_dict`), ``totals`` and
        ``link_gaps`` (the logger's lost bus link, :mod:`loaderbus.gaps`)."""
        return {
            "cycles": [c.to_dict() for c in self.cycles],
            "totals": asdict(self.totals),
            "link_gaps": [g.to_dict() for g in self.link_gaps],
        }


def summarize(log: DecodedLogLike) -> SessionSummary:
    """Per-cycle and total figures of a loading session's decoded log."""
    span = analysis.log_span(log)
    if span is None:
        return SessionSummary([], Totals(0, 0.0, 0.0, 0.0, 0.0, 0.0), gaps.link_gaps(log))
    t_start, t_end = span
    spans = analysis.log_phase_spans(log, end_s=t_end)
    count = analysis.sampled(log, "cycle_count")
    speed = analysis.sampled(log, "speed_mps")
    abs_speed = speed.map(np.abs(speed.v))
    rev_speed = speed.map(np.where(speed.v < 0.0, -speed.v, 0.0))
    to_forward = [
        p.t_s
        for p in analysis.reversing_points(speed.t, speed.v, REVERSE_SPEED_MIN)
        if p.to_forward
    ]
    fuel_rate = analysis.sampled(log, "fuel_rate_lph")
    x = analysis.sampled(log, "x_m")
    z = analysis.sampled(log, "z_m")
    theta_raw = analysis.sampled(log, "theta_deg")
    theta = theta_raw.map(analysis.unwrap_deg(theta_raw.v))
    height = analysis.sampled(log, "bucket_height_m")
    receiver = analysis.sampled(log, "receiver_payload_kg")

    cycles: list[CycleSummary] = []
    bounds = analysis.cycle_bounds(spans, t_start, t_end)
    for i, (c0, c1) in enumerate(itertools.pairwise(bounds)):
        mine = [s.clipped(c0, c1) for s in spans if s.end_s > c0 and s.start_s < c1]
        completed = analysis.count_before(count, c0) < analysis.count_max(count, c0, c1)
        leave = next((s.start_s for s in mine if s.name == analysis.LEAVING_BANK), c0)
        t_rev = next((t for t in to_forward if leave <= t <= c1), None)
        arrival_t = next(
            (s.start_s for s in mine if s.name in (analysis.LIFT_AT_RECEIVER, analysis.EMPTYING)),
            None,
        )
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
                    analysis.wrap_deg(theta.at(arrival_t)),
                    height.at(arrival_t),
                ),
                wait_at_receiver_s=sum(
                    s.end_s - s.start_s for s in mine if s.name == analysis.LIFT_AT_RECEIVER
                ),
                fuel_l=fuel_rate.integral(c0, c1) / 3600.0,
                payload_t=analysis.positive_increments(receiver, c0, c1) / 1000.0,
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
    return SessionSummary(cycles, totals, gaps.link_gaps(log))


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
    if summary.link_gaps:
        lines.append(gaps.describe(summary.link_gaps))
    return "\n".join(lines)
