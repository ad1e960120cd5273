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
    """Bucket height gained per metre travelled, over the last ``window`` seconds.

    Fed with samples ``(t, height, travelled)`` where ``travelled`` is the integrated
    absolute speed; time is passed in.
    """

    def __init__(self, window: float, min_travel: float = 0.2) -> None:
        self.window = window
        self.min_travel = min_travel
        self._samples: deque[tuple[float, float, float]] = deque()

    def clear(self) -> None:
        self._samples.clear()

    def update(self, t: float, height: float, travelled: float) -> None:
        self._samples.append((t, height, travelled))
        while len(self._samples) > 2 and t - self._samples[1][0] >= self.window:
            self._samples.popleft()

    def ratio(self) -> float | None:
        """dh/ds over the window, or None with too little travel to tell."""
        if len(self._samples) < 2:
            return None
        _, h0, s0 = self._samples[0]
        _, h1, s1 = self._samples[-1]
        if s1 - s0 < self.min_travel:
            return None
        return (h1 - h0) / (s1 - s0)


@dataclass(frozen=True)
class PathToReceiver:
    """The path the operator would drive from here: straight (``straight``), then arc ``r_c``."""

    r_c: float  # m, radius of the arc that would be driven (inf/nan when there is none)
    straight: float  # m, straight part first (the paper's rule while L_d < 0)
    length: float  # m, whole remaining path; inf when there is no such path
    exists: bool


def path_to_receiver(x: float, z: float, theta: float, b: float) -> PathToReceiver:
    """Eq. 8-11 from ``(x, z, theta)`` to the line x = b, straight first while L_d < 0."""
    path = geometry.straight_first_path(x, z, theta, b)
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
) -> LiftEstimate:
    """Evaluate the routine at one pose.

    ``r_min`` is the smallest radius the operator believes achievable; ``z`` is measured
    to the line where the loader is to stop. ``ready`` needs an achievable path and a
    remaining path of at least ``margin * lift_distance``; ``straight_after`` is driven
    straight after the path (it counts in the path's length, not for the turn).
    """
    path = path_to_receiver(x, z, theta, b)
    if straight_after:
        path = PathToReceiver(path.r_c, path.straight, path.length + straight_after, path.exists)
    achievable = path.exists and path.r_c >= r_min
    remaining = dump_height - height
    if remaining <= 0.0:
        lift_distance = 0.0
    elif ratio is None or ratio <= 0.0:
        lift_distance = math.inf
    else:
        lift_distance = remaining / ratio
    ready = achievable and path.length >= margin * lift_distance
    return LiftEstimate(path, achievable, ratio, remaining, lift_distance, ready)
