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
- ``spilled_kg``: what left the bucket (PAYLOAD.BucketPayload decrements) but did not
  reach the receiver (ReceiverPayload increments); ``full_throttle_s``: time with
  MACHINE_CONTROLS.ThrottleRequest at its maximum; ``carried_back_kg``: what is still in
  the bucket (PAYLOAD.BucketPayload) when the emptying (phase 6) ends, the carry-back
  into the next fill (material that clings unless the bucket is shaken);
- ``arrival`` also holds ``articulation_deg`` (VEHICLE_MOTION.ArticulationAngle),
  ``rear_theta_deg`` (rear frame heading, theta - articulation), ``speed_mps``, the pass's
  aim point ``aim_x_m`` (OPERATOR_STATUS.AimX, b_k) and ``lateral_offset_m`` (x - aim);
- ``phases``: the phase spans.

Totals: the whole session (``tonnes_per_hour``, ``tonnes_per_litre``), and steady state
over the completed cycles that are neither the first (it starts from the session's start
pose) nor the last (no return to the bank): ``steady_cycle_s``, ``steady_tonnes_per_bucket``,
``steady_tonnes_per_hour``, ``steady_litres_per_hour``, ``steady_tonnes_per_litre`` (null
with fewer than three cycles). ``end``: how the session ended, from the operator's last
phase: ``finished`` (FINISHED: its cycles done or the receiver full), ``no progress``
(NO_PROGRESS, with the phase it was stuck in and, when the operator's last DM1 says so,
why: a collision or full throttle at standstill), ``stopped`` (the time limit, an
interrupt).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dbc import signals
from dbc.diagnostics import Dtc, dm1_faults
from loaderbus import analysis, gaps
from loaderbus.analysis import DecodedLogLike, PhaseSpan

#: A reverse motion counts when it was faster than this, m/s (the analysis' one threshold).
REVERSE_SPEED_MIN = analysis.REVERSING_SPEED_MPS


@dataclass
class Point:
    x_m: float
    z_m: float


@dataclass
class Pose:
    x_m: float
    z_m: float
    theta_deg: float
    articulation_deg: float


@dataclass
class Arrival:
    x_m: float
    z_m: float
    theta_deg: float
    bucket_height_m: float
    articulation_deg: float = math.nan
    rear_theta_deg: float = math.nan  # rear frame heading: theta - articulation
    speed_mps: float = math.nan
    aim_x_m: float = math.nan  # the pass's aim point b_k (x of its approach line)
    lateral_offset_m: float = math.nan  # x - aim_x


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
    spilled_kg: float = 0.0
    full_throttle_s: float = 0.0
    outbound_distance_m: float = math.nan  # leaving the bank to arrival
    lifted_at: float = math.nan  # share of it driven when the bucket reached arrival height
    emptying_s: float = 0.0  # phase 6
    carried_back_kg: float = math.nan  # in the bucket when phase 6 ends
    bank_arrival: Pose | None = None  # pose on entering bucket filling after the return
    phases: list[PhaseSpan] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """The cycle as ``summary.json`` documents it (phases as name, start, end)."""
        out = {f: getattr(self, f) for f in self.__dataclass_fields__ if f != "phases"}
        for key in ("reversing_point", "arrival", "bank_arrival"):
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
    spilled_kg: float = 0.0
    steady_cycles: int = 0  # completed cycles that are neither the first nor the last
    steady_tonnes_per_hour: float = math.nan
    steady_tonnes_per_litre: float = math.nan
    steady_litres_per_hour: float = math.nan
    steady_cycle_s: float = math.nan
    steady_tonnes_per_bucket: float = math.nan


@dataclass
class End:
    """How the session ended, from the operator's last reported phase."""

    reason: str  # "finished", "no progress", "stopped" (time limit, interrupted, lost)
    last_phase: str
    detail: str = ""


@dataclass
class SessionSummary:
    cycles: list[CycleSummary]
    totals: Totals
    end: End = field(default_factory=lambda: End("stopped", "-"))
    link_gaps: list[gaps.LinkGap] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.end.reason == "finished"

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``: ``cycles`` (see :meth:`CycleSummary.to_dict`), ``totals`` and
        ``end``, ``link_gaps`` (the logger's lost bus link, :mod:`loaderbus.gaps`); NaN (a
        figure with nothing to compute it from) as null."""
        return _no_nan(
            {
                "cycles": [c.to_dict() for c in self.cycles],
                "totals": asdict(self.totals),
                "end": asdict(self.end),
                "link_gaps": [g.to_dict() for g in self.link_gaps],
            }
        )


def _no_nan(v: Any) -> Any:
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, dict):
        return {k: _no_nan(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_no_nan(x) for x in v]
    return v


#: The operator's throttle pedal on the bus (%).
THROTTLE = next(
    (c.message, c.signal)
    for c in signals.CONTROLS
    if isinstance(c, signals.Carrier) and c.field == "throttle"
)
#: The throttle request that counts as full throttle, % (ThrottleRequest's last step).
FULL_THROTTLE_PCT = 99.5
#: The bucket counts as lifted within this of its height on arrival, m.
LIFTED_TOL_M = 0.05
#: Phases the operator ends a session in (DBC value names).
FINISHED, NO_PROGRESS = "FINISHED", "NO_PROGRESS"


class _Signals:
    """The sampled signals one summary reads."""

    def __init__(self, log: DecodedLogLike) -> None:
        self.count = analysis.sampled(log, "cycle_count")
        speed = analysis.sampled(log, "speed_mps")
        self.speed = speed
        self.abs_speed = speed.map(np.abs(speed.v))
        self.rev_speed = speed.map(np.where(speed.v < 0.0, -speed.v, 0.0))
        self.to_forward = [
            p.t_s
            for p in analysis.reversing_points(speed.t, speed.v, REVERSE_SPEED_MIN)
            if p.to_forward
        ]
        self.fuel_rate = analysis.sampled(log, "fuel_rate_lph")
        self.x = analysis.sampled(log, "x_m")
        self.z = analysis.sampled(log, "z_m")
        theta_raw = analysis.sampled(log, "theta_deg")
        self.theta = theta_raw.map(analysis.unwrap_deg(theta_raw.v))
        self.articulation = analysis.sampled(log, "articulation_deg")
        self.height = analysis.sampled(log, "bucket_height_m")
        self.receiver = analysis.sampled(log, "receiver_payload_kg")
        self.bucket = analysis.sampled(log, "bucket_payload_kg")
        self.aim = analysis.sampled(log, "aim_x_m")
        series = log.messages.get(THROTTLE[0])
        if series is not None and THROTTLE[1] in series.signals:
            throttle = analysis.Sampled(series.t_s, series.signals[THROTTLE[1]])
        else:
            throttle = analysis.Sampled(np.zeros(0), np.zeros(0))
        self.full_throttle = throttle.map((throttle.v >= FULL_THROTTLE_PCT) * 1.0)


def _arrival(sig: _Signals, t: float) -> Arrival:
    """The pose at ``t`` (the end of phase 5), with the pass's aim point from the
    operator's status."""
    theta = analysis.wrap_deg(sig.theta.at(t))
    art = sig.articulation.at(t)
    x = sig.x.at(t)
    aim = analysis.count_before(sig.aim, t + 1e-9) if len(sig.aim) else math.nan
    return Arrival(
        x,
        sig.z.at(t),
        theta,
        sig.height.at(t),
        articulation_deg=art,
        rear_theta_deg=analysis.wrap_deg(theta - art),
        speed_mps=sig.speed.at(t),
        aim_x_m=aim,
        lateral_offset_m=x - aim,
    )


def _cycle(sig: _Signals, i: int, c0: float, c1: float, spans: list[PhaseSpan]) -> CycleSummary:
    mine = [s.clipped(c0, c1) for s in spans if s.end_s > c0 and s.start_s < c1]
    completed = analysis.count_before(sig.count, c0) < analysis.count_max(sig.count, c0, c1)
    leave = next((s.start_s for s in mine if s.name == analysis.LEAVING_BANK), c0)
    t_rev = next((t for t in sig.to_forward if leave <= t <= c1), None)
    arrival_t = next(
        (s.start_s for s in mine if s.name in (analysis.LIFT_AT_RECEIVER, analysis.EMPTYING)),
        None,
    )
    outbound, lifted = math.nan, math.nan
    if arrival_t is not None and arrival_t > leave:
        outbound = sig.abs_speed.integral(leave, arrival_t)
        h_arr = sig.height.at(arrival_t)
        sel = (sig.height.t >= leave) & (sig.height.t <= arrival_t)
        reached = sig.height.t[sel][sig.height.v[sel] >= h_arr - LIFTED_TOL_M]
        if reached.size and outbound > 0:
            lifted = sig.abs_speed.integral(leave, float(reached[0])) / outbound
    filling = next(
        (s.start_s for s in spans if s.name == analysis.FILLING and c1 <= s.start_s <= c1 + 1.0),
        None,
    )
    bank = None
    if filling is not None:
        bank = Pose(
            sig.x.at(filling),
            sig.z.at(filling),
            analysis.wrap_deg(sig.theta.at(filling)),
            sig.articulation.at(filling),
        )
    emptied_t = next((s.end_s for s in mine if s.name == analysis.EMPTYING), None)
    gained = analysis.positive_increments(sig.receiver, c0, c1)
    dropped = analysis.positive_increments(sig.bucket.map(-sig.bucket.v), c0, c1)
    return CycleSummary(
        index=i,
        completed=completed,
        start_s=c0,
        duration_s=c1 - c0,
        distance_m=sig.abs_speed.integral(c0, c1),
        reversing_point=None if t_rev is None else Point(sig.x.at(t_rev), sig.z.at(t_rev)),
        reverse_distance_m=0.0 if t_rev is None else sig.rev_speed.integral(leave, t_rev),
        arrival=None if arrival_t is None else _arrival(sig, arrival_t),
        wait_at_receiver_s=sum(
            s.end_s - s.start_s for s in mine if s.name == analysis.LIFT_AT_RECEIVER
        ),
        fuel_l=sig.fuel_rate.integral(c0, c1) / 3600.0,
        payload_t=gained / 1000.0,
        spilled_kg=max(0.0, dropped - gained),
        full_throttle_s=sig.full_throttle.integral(c0, c1),
        outbound_distance_m=outbound,
        lifted_at=lifted,
        emptying_s=sum(s.end_s - s.start_s for s in mine if s.name == analysis.EMPTYING),
        carried_back_kg=math.nan if emptied_t is None else sig.bucket.at(emptied_t),
        bank_arrival=bank,
        phases=mine,
    )


#: The codes an operator that gave up reports (operator_ecu.supervision), but the plain
#: "no phase change", whose detail says for how long.
_GAVE_UP = {int(d): d for d in (Dtc.OPERATOR_COLLISION_STOP, Dtc.OPERATOR_PUSHING)}


def _gave_up(log: DecodedLogLike) -> Dtc | None:
    """Why the operator gave up, from the last DM1_OPERATOR of the log (None: no code of
    :data:`_GAVE_UP` in it)."""
    series = log.messages.get("DM1_OPERATOR")
    if series is None or len(series.t_s) == 0:
        return None
    values = {name: v[-1].item() for name, v in series.signals.items()}
    payload = getattr(series, "payload", None)  # a multi-DTC DM1, reassembled
    whole = payload(len(series.t_s) - 1) if callable(payload) else None
    return next((_GAVE_UP[f.spn] for f in dm1_faults(values, whole) if f.spn in _GAVE_UP), None)


def _end(spans: list[PhaseSpan], log: DecodedLogLike) -> End:
    if not spans:
        return End("stopped", "-", "no operator status on the bus")
    last = spans[-1]
    if last.name == FINISHED:
        return End("finished", last.name)
    if last.name == NO_PROGRESS:
        before = spans[-2] if len(spans) > 1 else last
        why = _gave_up(log)
        if why is not None:
            return End(
                "no progress", before.name, f"{why.description} ({why.name}), in {before.name}"
            )
        return End(
            "no progress",
            before.name,
            f"no phase change for {last.start_s - before.start_s:.1f} s in {before.name}",
        )
    return End("stopped", last.name, "the session ended before the operator finished")


def _steady(cycles: list[CycleSummary], totals: Totals) -> None:
    """Steady-state figures over the completed cycles that are neither the first nor the
    last (the first starts from the session's start pose, the last has no return)."""
    steady = [c for c in cycles[1:-1] if c.completed]
    totals.steady_cycles = len(steady)
    if not steady:
        return
    t = sum(c.payload_t for c in steady)
    s = sum(c.duration_s for c in steady)
    f = sum(c.fuel_l for c in steady)
    totals.steady_cycle_s = s / len(steady)
    totals.steady_tonnes_per_bucket = t / len(steady)
    if s > 0:
        totals.steady_tonnes_per_hour = t / (s / 3600.0)
        totals.steady_litres_per_hour = f / (s / 3600.0)
    if f > 0:
        totals.steady_tonnes_per_litre = t / f


def summarize(log: DecodedLogLike) -> SessionSummary:
    """Per-cycle and total figures of a loading session's decoded log."""
    span = analysis.log_span(log)
    if span is None:
        return SessionSummary([], Totals(0, 0.0, 0.0, 0.0, 0.0, 0.0), link_gaps=gaps.link_gaps(log))
    t_start, t_end = span
    spans = analysis.log_phase_spans(log, end_s=t_end)
    sig = _Signals(log)
    bounds = analysis.cycle_bounds(spans, t_start, t_end)
    cycles = [
        _cycle(sig, i, c0, c1, spans) for i, (c0, c1) in enumerate(itertools.pairwise(bounds))
    ]
    tonnes = sum(c.payload_t for c in cycles)
    fuel = sig.fuel_rate.integral(t_start, t_end) / 3600.0
    duration = t_end - t_start
    totals = Totals(
        cycles_completed=sum(c.completed for c in cycles),
        tonnes=tonnes,
        fuel_l=fuel,
        duration_s=duration,
        tonnes_per_hour=tonnes / (duration / 3600.0) if duration > 0 else 0.0,
        tonnes_per_litre=tonnes / fuel if fuel > 0 else 0.0,
        spilled_kg=sum(c.spilled_kg for c in cycles),
    )
    _steady(cycles, totals)
    return SessionSummary(cycles, totals, _end(spans, log), gaps.link_gaps(log))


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
    if t.steady_cycles:
        lines.append(
            f"steady ({t.steady_cycles} of cycles 2..{len(summary.cycles) - 1}): "
            f"{t.steady_cycle_s:.1f} s/cycle, {t.steady_tonnes_per_bucket:.2f} t/bucket, "
            f"{t.steady_tonnes_per_hour:.1f} t/h, {t.steady_litres_per_hour:.1f} L/h, "
            f"{t.steady_tonnes_per_litre:.2f} t/L"
        )
    end = summary.end
    if end.reason != "finished":
        lines.append(f"ended: {end.reason}: {end.detail or end.last_phase}")
    if summary.link_gaps:
        lines.append(gaps.describe(summary.link_gaps))
    return "\n".join(lines)
