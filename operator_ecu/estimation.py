"""The phase-3 estimation routine (paper §4): when may the operator stop reversing?

"As soon as the loader passes the load receiver, an estimation routine begins to
continuously extrapolate the current lifting/driving ratio in order to determine whether
the reversing phase can be entered." The remaining path to the receiver is the Eq. 8-11
arc-and-straight; the lift still needed is the dump height minus the bucket height; the
current ratio is bucket height gained per metre travelled over a short window. The
operator reverses when the remaining path is at least ``margin`` times the distance the
lift needs at that ratio.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from operator_ecu import geometry


class LiftDriveRatio:
    """The lifting/driving ratio: bucket height gained per metre travelled at full lift
    lever, judged from the lift's speed over the last ``window`` seconds of lifting and
    the present driving speed.

    Fed with samples ``(t, height, lever)``, ``lever`` the lift lever held since the
    previous sample; time is passed in. Only intervals with ``|lever| >= min_lever``
    count, each as ``dh / (dt |lever|)``: the lift's speed at full lever, which the
    operator knows from the last strokes even while it holds the lever back (pacing the
    lift, see :func:`operator_ecu.legs.outbound.lift_up`) or stands still. Without a
    lever the samples count as full lever (the paper's always-lifting operator).
    :meth:`ratio` divides it by the driving speed (at least ``min_speed``).
    """

    def __init__(self, window: float, min_speed: float = 0.5, min_lever: float = 0.3) -> None:
        self.window = window
        self.min_speed = min_speed
        self.min_lever = min_lever
        self._last: tuple[float, float] | None = None
        self._steps: deque[tuple[float, float]] = deque()  # (dt * lever, dh)
        self._time = 0.0

    def clear(self) -> None:
        self._last = None
        self._steps.clear()
        self._time = 0.0

    def update(self, t: float, height: float, lever: float = 1.0) -> None:
        last = self._last
        self._last = (t, height)
        if last is None or abs(lever) < self.min_lever:
            return
        dt = t - last[0]
        if dt <= 0.0:
            return
        self._steps.append((dt * abs(lever), height - last[1]))
        self._time += dt * abs(lever)
        while len(self._steps) > 1 and self._time - self._steps[0][0] >= self.window:
            self._time -= self._steps.popleft()[0]

    def rate(self) -> float | None:
        """The lift's speed at full lever (m/s; < 0 lowering), None before a stroke."""
        if self._time < 0.1 * self.window or not self._steps:
            return None
        return sum(step[1] for step in self._steps) / self._time

    def ratio(self, speed: float) -> float | None:
        """dh/ds at full lever when driving at ``speed`` (m/s), None before a stroke."""
        rate = self.rate()
        if rate is None:
            return None
        return rate / max(abs(speed), self.min_speed)


@dataclass(frozen=True)
class PathToReceiver:
    """The path the operator would drive from here: straight (``straight``), then arc ``r_c``."""

    r_c: float  # m, radius of the arc that would be driven (inf/nan when there is none)
    straight: float  # m, straight part first (the paper's rule while L_d < 0)
    length: float  # m, whole remaining path; inf when there is no such path
    exists: bool


def path_to_receiver(
    x: float, z: float, theta: float, b: float, turning_back: bool = False
) -> PathToReceiver:
    """Eq. 8-11 from ``(x, z, theta)`` to the line x = b, straight first while L_d < 0
    (``turning_back``: see :func:`operator_ecu.geometry.straight_first_path`)."""
    path = geometry.straight_first_path(x, z, theta, b, turning_back)
    if path is None:
        return PathToReceiver(math.nan, 0.0, math.inf, False)
    s, r_c, length = path
    return PathToReceiver(r_c, s, length, True)


@dataclass(frozen=True)
class LiftEstimate:
    """One evaluation of the estimation routine."""

    path: PathToReceiver
    achievable: bool  # the arc is within the articulation limit (else phase 2a)
    ratio: float | None  # m of lift per m travelled
    remaining_height: float  # m still to lift to dump height
    lift_distance: float  # m of travel the lift needs at the current ratio
    ready: bool  # reverse now (enter phase 3)
    r_min: float = math.nan  # m, the tightest arc judged achievable
    theta: float = math.nan  # rad, the heading judged from


def estimate(
    x: float,
    z: float,
    theta: float,
    b: float,
    *,
    r_min: float,
    ratio: float | None,
    height: float,
    dump_height: float,
    margin: float,
    straight_after: float = 0.0,
    turning_back: bool = False,
) -> LiftEstimate:
    """Evaluate the routine at one pose.

    ``r_min`` is the smallest radius the operator believes achievable; ``z`` is measured
    to the line where the loader is to stop. ``ready`` needs an achievable path and a
    remaining path of at least ``margin * lift_distance``; ``straight_after`` is driven
    straight after the path (it counts in the path's length, not for the turn);
    ``turning_back``: a machine turned past square may come back along an arc the other
    way (:func:`operator_ecu.geometry.straight_first_path`).
    """
    path = path_to_receiver(x, z, theta, b, turning_back)
    if straight_after:
        path = PathToReceiver(path.r_c, path.straight, path.length + straight_after, path.exists)
    achievable = path.exists and abs(path.r_c) >= r_min  # r_c < 0: turning back
    remaining = dump_height - height
    if remaining <= 0.0:
        lift_distance = 0.0
    elif ratio is None or ratio <= 0.0:
        lift_distance = math.inf
    else:
        lift_distance = remaining / ratio
    ready = achievable and path.length >= margin * lift_distance
    return LiftEstimate(path, achievable, ratio, remaining, lift_distance, ready, r_min, theta)
