"""Productivity, efficiency and operability indicators of a session, from its bus frames.

Everything here reads a decoded log (:class:`~loaderbus.analysis.DecodedLogLike`: the
frames the two ECUs exchanged), never model internals, so a log of real ECUs is judged
the same way. Cycles are :func:`loaderbus.analysis.cycle_bounds` (as ``summary.json``
splits them); a cycle is *completed* when the operator's cycle count rose within it.

**Steady cycles.** The completed cycles that are neither the first nor the last when
three or more completed (the first starts from the paper's preset pose, the last may be
partial), else every completed cycle. Every indicator is taken over the steady cycles:
counts are means per cycle, shares are time-weighted, t/h and t/L are sums over sums.

Per cycle, from the signals named in brackets (:func:`dbc.signals.signal_of`):

- ``productivity_tph`` = payload / duration (PAYLOAD.ReceiverPayload rises; the cycle's
  span), ``efficiency_tpl`` = payload / fuel (∫ LFE1.EngineFuelRate dt);
- control effort after Filla (2012), from the lever and pedal commands the operator sent
  (MACHINE_CONTROLS steering, throttle, brake; BJM1 lift and tilt, decoded with
  :func:`dbc.signals.controls_arrays_from_values`, each as a fraction of full travel):

  - an *action* is one movement of a control: a run of samples in which its command keeps
    changing in one direction (a pause or a change of direction starts the next action);
  - *travel* is Σ|Δu| (one full stroke 0 -> 100 % is 1; a lever from full one way to
    full the other is 2);
  - a *reversal* is a change of a lever's sign across neutral (steer left, then right;
    raise, then lower);
  - ``lever_actions``, ``lever_travel``, ``lever_reversals`` sum steering, lift and
    tilt; ``pedal_actions``, ``pedal_travel`` sum throttle and brake;
    ``control_effort`` = lever travel + pedal travel (full strokes per cycle);
- ``direction_changes``: forward <-> reverse selections (MACHINE_CONTROLS.Direction,
  neutral skipped);
- ``full_throttle_share``: share of the cycle's time with the throttle at least
  :data:`FULL_THROTTLE` (zero-order hold of the command);
- ``wait_5a_s``: time in phase 5a, lift at the receiver (OPERATOR_STATUS.Phase);
- ``harmony_straightness``: how straight the machine harmony diagram (bucket height
  IMPLEMENT_STATE.BucketHeight over travelled distance ∫|VEHICLE_MOTION.Speed| dt) is
  from leaving the bank (entry into phase 2) to the start of emptying (phase 6, so a wait
  in 5a shows as the vertical rise it is): with A the area between the curve and its
  chord, over the box Δs·Δh, straightness = 1 - 2A; 1 is the paper's Fig. 4 ideal
  (lifting and driving in proportion), 0 is lifting all at one end;
- ``path_length_m``: the outbound distance ∫|v| dt from leaving the bank to arrival (end
  of phase 5); ``leaving_bucket_height_m``: bucket height when phase 2 starts;
- ``spill_kg``: material that left the bucket (Σ of PAYLOAD.BucketPayload drops) less
  the material the receiver gained (Σ of ReceiverPayload rises), at least 0;
- ``collision``: 1 when VEHICLE_MOTION.Collision reported a contact (receiver or pile).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from dbc import signals
from loaderbus import analysis
from loaderbus.analysis import DecodedLogLike, PhaseSpan, Sampled

#: Throttle command that counts as full throttle (fraction of full pedal).
FULL_THROTTLE = 0.98
#: Levers (signed, -1..1) and pedals (0..1) of the control effort.
LEVERS = ("steering", "lift", "tilt")
PEDALS = ("throttle", "brake")
#: Collision value names that count as a contact.
CONTACTS = ("RECEIVER", "PILE")
#: Phases that end the outbound leg (arrival) and start the emptying.
ARRIVAL_PHASES = (analysis.LIFT_AT_RECEIVER, analysis.EMPTYING)


@dataclass
class CycleIndicators:
    """The indicators of one cycle (see the module docstring)."""

    index: int
    completed: bool
    duration_s: float
    payload_t: float
    fuel_l: float
    lever_actions: int = 0
    lever_travel: float = 0.0
    lever_reversals: int = 0
    pedal_actions: int = 0
    pedal_travel: float = 0.0
    direction_changes: int = 0
    full_throttle_s: float = 0.0
    wait_5a_s: float = 0.0
    harmony_straightness: float = math.nan
    path_length_m: float = math.nan
    leaving_bucket_height_m: float = math.nan
    spill_kg: float = 0.0

    @property
    def control_effort(self) -> float:
        return self.lever_travel + self.pedal_travel


@dataclass
class Indicators:
    """The session's indicators over its steady cycles, and the cycles themselves."""

    cycles: list[CycleIndicators] = field(default_factory=list)
    steady: list[int] = field(default_factory=list)  # indices of the steady cycles
    collision: bool = False
    collision_kind: str = ""

    def values(self) -> dict[str, float]:
        """The indicators as one flat mapping (NaN where not defined)."""
        cs = [self.cycles[i] for i in self.steady]
        n = len(cs)
        duration = sum(c.duration_s for c in cs)
        payload = sum(c.payload_t for c in cs)
        fuel = sum(c.fuel_l for c in cs)

        def mean(attr: str) -> float:
            vals = [float(getattr(c, attr)) for c in cs]
            vals = [v for v in vals if not math.isnan(v)]
            return sum(vals) / len(vals) if vals else math.nan

        return {
            "steady_cycles": float(n),
            "productivity_tph": payload / (duration / 3600.0) if duration > 0 else math.nan,
            "efficiency_tpl": payload / fuel if fuel > 0 else math.nan,
            "cycle_time_s": duration / n if n else math.nan,
            "payload_t": payload / n if n else math.nan,
            "control_effort": mean("control_effort"),
            "lever_actions": mean("lever_actions"),
            "lever_travel": mean("lever_travel"),
            "lever_reversals": mean("lever_reversals"),
            "pedal_actions": mean("pedal_actions"),
            "pedal_travel": mean("pedal_travel"),
            "direction_changes": mean("direction_changes"),
            "full_throttle_share": (
                sum(c.full_throttle_s for c in cs) / duration if duration > 0 else math.nan
            ),
            "wait_5a_s": mean("wait_5a_s"),
            "harmony_straightness": mean("harmony_straightness"),
            "path_length_m": mean("path_length_m"),
            "leaving_bucket_height_m": mean("leaving_bucket_height_m"),
            "spill_kg": mean("spill_kg"),
            "collision": 1.0 if self.collision else 0.0,
        }

    def to_dict(self) -> dict[str, object]:
        return {
            "values": self.values(),
            "steady_cycles": list(self.steady),
            "collision": self.collision_kind,
            "cycles": [{**asdict(c), "control_effort": c.control_effort} for c in self.cycles],
        }


#: The names :meth:`Indicators.values` gives, in order.
NAMES: tuple[str, ...] = tuple(Indicators().values())


def steady_cycles(completed: Sequence[bool]) -> list[int]:
    """Indices of the steady cycles (see the module docstring)."""
    done = [i for i, c in enumerate(completed) if c]
    return done[1:-1] if len(done) >= 3 else done


# --- control commands -----------------------------------------------------------------------


def command_series(log: DecodedLogLike) -> dict[str, Sampled]:
    """The operator's commands as sent (``Controls`` fields: levers -1..1, pedals 0..1,
    direction +1 / 0 / -1), each on its message's sample times."""
    db = analysis.database_from_text(log.dbc_text)
    present = {
        m: log.messages[m].signals
        for m in signals.CONTROL_MESSAGES
        if m in log.messages and len(log.messages[m].t_s)
    }
    out: dict[str, Sampled] = {}
    for message, fields in signals.controls_arrays_from_values(present, db).items():
        t = np.asarray(log.messages[message].t_s, dtype=float)
        for name, values in fields.items():
            out[name] = Sampled(t, np.nan_to_num(np.asarray(values, dtype=float)))
    return out


def _window(s: Sampled, t0: float, t1: float) -> np.ndarray:
    """The values of ``s`` in force over [t0, t1): the one before t0 and those inside."""
    i0 = max(int(np.searchsorted(s.t, t0, side="right")) - 1, 0)
    i1 = int(np.searchsorted(s.t, t1, side="left"))
    return s.v[i0:i1]


def actions(u: np.ndarray) -> int:
    """Movements of a control: runs of steps that change it in one direction."""
    d = np.sign(np.diff(u))
    if d.size == 0:
        return 0
    prev = np.concatenate([[0.0], d[:-1]])
    return int(np.count_nonzero((d != 0) & (d != prev)))


def travel(u: np.ndarray) -> float:
    """Σ|Δu|: the control's travel in full strokes."""
    return float(np.abs(np.diff(u)).sum()) if u.size > 1 else 0.0


def sign_changes(u: np.ndarray) -> int:
    """Changes of sign across neutral (zeros skipped)."""
    s = np.sign(u)
    s = s[s != 0]
    return int(np.count_nonzero(s[1:] != s[:-1])) if s.size > 1 else 0


def held_time(s: Sampled, t0: float, t1: float, threshold: float) -> float:
    """Time within [t0, t1) during which the zero-order held ``s`` is >= ``threshold``."""
    if len(s) == 0 or t1 <= t0:
        return 0.0
    edges = np.clip(np.concatenate([s.t, [math.inf]]), t0, t1)
    widths = np.diff(edges)
    return float(widths[s.v >= threshold].sum())


# --- the harmony diagram --------------------------------------------------------------------


def straightness(distance: np.ndarray, height: np.ndarray) -> float:
    """1 - 2A of a curve h(s) against its chord (A: the area between them over the box
    Δs·Δh); NaN when the bucket rose less than 0.1 m or the machine drove less than 1 m."""
    if distance.size < 2:
        return math.nan
    ds = float(distance[-1] - distance[0])
    dh = float(height[-1] - height[0])
    if ds < 1.0 or dh < 0.1:
        return math.nan
    chord = height[0] + (distance - distance[0]) * dh / ds
    dev = np.abs(height - chord)
    area = float(np.sum(np.diff(distance) * (dev[1:] + dev[:-1]) / 2.0))
    return max(0.0, 1.0 - 2.0 * area / (ds * dh))


def _harmony(speed: Sampled, height: Sampled, t0: float, t1: float) -> float:
    sel = (speed.t >= t0) & (speed.t <= t1)
    t = speed.t[sel]
    if t.size < 2 or len(height) == 0:
        return math.nan
    dist = np.interp(t, speed.t, speed.cum)
    return straightness(dist, np.interp(t, height.t, height.v))


# --- the session ----------------------------------------------------------------------------


@dataclass
class _Signals:
    speed_abs: Sampled
    height: Sampled
    fuel: Sampled
    receiver: Sampled
    bucket: Sampled
    count: Sampled
    commands: dict[str, Sampled]


def _load(log: DecodedLogLike) -> _Signals:
    speed = analysis.sampled(log, "speed_mps")
    return _Signals(
        speed_abs=speed.map(np.abs(np.nan_to_num(speed.v))),
        height=analysis.sampled(log, "bucket_height_m"),
        fuel=analysis.sampled(log, "fuel_rate_lph"),
        receiver=analysis.sampled(log, "receiver_payload_kg"),
        bucket=analysis.sampled(log, "bucket_payload_kg"),
        count=analysis.sampled(log, "cycle_count"),
        commands=command_series(log),
    )


def _controls(
    cycle: CycleIndicators, commands: Mapping[str, Sampled], c0: float, c1: float
) -> None:
    for name in LEVERS:
        if name in commands:
            u = _window(commands[name], c0, c1)
            cycle.lever_actions += actions(u)
            cycle.lever_travel += travel(u)
            cycle.lever_reversals += sign_changes(u)
    for name in PEDALS:
        if name in commands:
            u = _window(commands[name], c0, c1)
            cycle.pedal_actions += actions(u)
            cycle.pedal_travel += travel(u)
    if "direction" in commands:
        cycle.direction_changes = sign_changes(_window(commands["direction"], c0, c1))
    if "throttle" in commands:
        cycle.full_throttle_s = held_time(commands["throttle"], c0, c1, FULL_THROTTLE)


def _cycle(
    i: int, c0: float, c1: float, spans: Sequence[PhaseSpan], sig: _Signals
) -> CycleIndicators:
    mine = [s.clipped(c0, c1) for s in spans if s.end_s > c0 and s.start_s < c1]
    completed = analysis.count_before(sig.count, c0) < analysis.count_max(sig.count, c0, c1)
    gained = analysis.positive_increments(sig.receiver, c0, c1)
    cycle = CycleIndicators(
        index=i,
        completed=completed,
        duration_s=c1 - c0,
        payload_t=gained / 1000.0,
        fuel_l=sig.fuel.integral(c0, c1) / 3600.0,
        wait_5a_s=sum(s.end_s - s.start_s for s in mine if s.name == analysis.LIFT_AT_RECEIVER),
    )
    _controls(cycle, sig.commands, c0, c1)
    dropped = analysis.positive_increments(sig.bucket.map(-sig.bucket.v), c0, c1)
    cycle.spill_kg = max(0.0, dropped - gained)
    leave = next((s.start_s for s in mine if s.name == analysis.LEAVING_BANK), None)
    if leave is not None:
        cycle.leaving_bucket_height_m = sig.height.at(leave)
        arrive = next(
            (s.start_s for s in mine if s.name in ARRIVAL_PHASES and s.start_s > leave), None
        )
        empty = next(
            (s.start_s for s in mine if s.name == analysis.EMPTYING and s.start_s > leave), None
        )
        if arrive is not None:
            cycle.path_length_m = sig.speed_abs.integral(leave, arrive)
        if empty is not None:
            cycle.harmony_straightness = _harmony(sig.speed_abs, sig.height, leave, empty)
    return cycle


def _collision(log: DecodedLogLike) -> str:
    """The first contact VEHICLE_MOTION.Collision reported ("" if none)."""
    col = analysis.sampled(log, "collision")
    if len(col) == 0:
        return ""
    message, signal = analysis.signal_of("collision")
    names = analysis.value_names(analysis.database_from_text(log.dbc_text), message, signal)
    contacts = [raw for raw, name in names.items() if name in CONTACTS]
    hit = np.flatnonzero(np.isin(col.v.astype(np.int64), contacts))
    if hit.size == 0:
        return ""
    k = int(hit[0])
    return f"{names[int(col.v[k])]} at t = {col.t[k]:.2f} s"


def indicators(log: DecodedLogLike) -> Indicators:
    """The indicators of a decoded session log (see the module docstring)."""
    span = analysis.log_span(log)
    if span is None:
        return Indicators()
    t_start, t_end = span
    spans = analysis.log_phase_spans(log, end_s=t_end)
    sig = _load(log)
    bounds = analysis.cycle_bounds(spans, t_start, t_end)
    cycles = [
        _cycle(i, c0, c1, spans, sig) for i, (c0, c1) in enumerate(itertools.pairwise(bounds))
    ]
    kind = _collision(log)
    return Indicators(
        cycles=cycles,
        steady=steady_cycles([c.completed for c in cycles]),
        collision=bool(kind),
        collision_kind=kind,
    )
