"""Anticipating steering: where will the heading end up if the operator acts now?

A skilled operator of an articulated machine does not steer to the Eq. 8 arc as if the
articulation could jump to the arc's value: the steering moves at a known rate
(``knowledge.articulation_rate``), the operator reacts a reaction time late, and the
machine keeps turning while the articulation is taken out. This module is that
anticipation, in a leg's own frame (see :mod:`operator_ecu.model`): the whole machine's
heading ``theta`` (front and rear frame weighted by their lengths, which articulating
alone does not change), the hinge position ``(x, z)`` moving along it, and the
articulation ``gamma`` (positive turns ``theta`` up, towards the approach line x = b,
square at ``theta = 90 deg``). Angles in radians, lengths in metres, times in seconds.

- :func:`square_up` (releasing in time): the articulation from which the operator,
  starting to straighten out a reaction time from now and then at the steering's rate,
  turns the machine just the heading left: ``psi = v (g tau + g^2 / (2 w)) / L``. Held as
  the target, it comes down at the steering's rate and reaches zero as the machine comes
  square: the lever is released when the *predicted* final heading reaches the target,
  not when the heading does.
- :func:`predict_turn`: the pose where a turn begun now ends square with the machine
  straight: after the reaction time the articulation moves towards ``gamma_hold`` at the
  steering's rate, is held, and is taken out by :func:`square_up`.
- :func:`turn_articulation` (re-planned from the current pose at every step): the
  articulation to hold so that the predicted turn ends on the approach line; straight on
  while even that turn would end past the square point (the paper's "straight on while
  L_d < 0"); the tightest turn when even that one overshoots the line.

Time is passed in; no clock, no randomness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

HALF_PI = math.pi / 2.0


@dataclass(frozen=True)
class Steering:
    """What the operator knows of the steering and of their own response."""

    l_front: float  # hinge to front axle, m
    l_rear: float  # hinge to rear axle, m
    rate: float  # articulation rate, rad/s
    delay: float  # reaction time before the articulation starts to change, s
    gamma_max: float  # largest articulation the operator plans a turn on, rad
    square_tolerance: float  # heading error that counts as square, rad
    step: float  # prediction time step, s
    iterations: int  # bisection steps for the articulation to hold
    begun: float  # articulation (rad) from which a turn counts as begun
    margin: float  # m, a turn is begun once it would end square this far before the point
    slack: float  # m, past the square point a late turn may still end (the final straight)

    @property
    def wheelbase(self) -> float:
        return self.l_front + self.l_rear

    def curvature(self, gamma: float) -> float:
        """Heading change per metre driven at articulation ``gamma`` (steady state)."""
        return math.sin(gamma) / (self.l_front * math.cos(gamma) + self.l_rear)


def square_up(psi: float, speed: float, k: Steering) -> float:
    """The articulation (signed like ``psi``) from which straightening out, a reaction
    time from now and then at the steering's rate, turns the machine by ``psi`` (less
    the square tolerance): ``g`` solves ``psi L / v = g tau + g^2 / (2 w)``."""
    left = max(0.0, abs(psi) - k.square_tolerance)
    if left == 0.0:
        return 0.0
    w, tau = k.rate, k.delay
    g = w * (math.sqrt(tau * tau + 2.0 * left * k.wheelbase / (speed * w)) - tau)
    return math.copysign(min(g, k.gamma_max), psi)


def predict_turn(
    x: float,
    z: float,
    theta: float,
    gamma: float,
    speed: float,
    gamma_hold: float,
    k: Steering,
    x_min: float = -math.inf,
) -> tuple[float, float, float]:
    """``(x, z, theta)`` where a turn begun now (see the module docstring) has brought
    the machine square and straight, driving at ``speed`` (the articulation held for
    the reaction time first, then moved at the steering's rate); the pose where the
    turn crosses ``x_min`` instead, when it does so before it is square."""
    h = k.step
    ds = speed * h
    move = k.rate * h
    t = 0.0
    for _ in range(400):
        psi = HALF_PI - theta
        target = min(gamma_hold, square_up(psi, speed, k)) if psi > 0.0 else 0.0
        if t >= k.delay - 1e-9:
            if target > gamma + move:
                gamma += move
            elif target < gamma - move:
                gamma -= move
            else:
                gamma = target
        if psi <= 0.0 or x < x_min or (gamma <= 1e-3 and target <= 1e-3 and t >= k.delay):
            break
        dth = ds * k.curvature(gamma)
        mid = theta + 0.5 * dth
        x -= ds * math.cos(mid)
        z -= ds * math.sin(mid)
        theta += dth
        t += h
    return x, z, theta


def _solve(f: object, lo: float, hi: float, iterations: int) -> float:
    """Smallest articulation in ``[lo, hi]`` (to within the bisection) where the
    increasing predicate ``f`` holds; ``f(hi)`` is taken to hold."""
    assert callable(f)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if f(mid):
            hi = mid
        else:
            lo = mid
    return hi


def turn_articulation(
    x: float,
    z: float,
    theta: float,
    gamma: float,
    speed: float,
    b: float,
    k: Steering,
    turn_speed: float | None = None,
) -> float:
    """The articulation to steer now (rad) for a turn onto the line x = b, square at
    z = 0 (see the module docstring), driving at ``speed`` now and the turn at
    ``turn_speed`` (default ``speed``); never more than :func:`square_up` allows.

    Of the turns that end square in time (z >= 0), the one that ends on the line. Before
    the turn has begun (``gamma`` within ``k.begun``): straight on while that turn would
    not end ``k.margin`` before the square point (the paper's "straight on while
    L_d < 0", begun with a margin). Once turning, when the turn onto the line would end
    past the square point: the widest turn that still ends square in time (square and
    straight matter more on arrival than the last metre to the line).
    """
    psi = HALF_PI - theta
    square = square_up(psi, speed, k)
    if psi <= k.square_tolerance or x <= b:
        return square
    v = speed if turn_speed is None else turn_speed

    def end(g: float) -> tuple[float, float, float]:
        return predict_turn(x, z, theta, gamma, v, g, k, x_min=b)

    hi = k.gamma_max
    x_end, z_end, _th = end(hi)
    if x_end <= b or z_end < -k.slack:  # even the tightest turn is late: turn hard
        return min(hi, square)
    g_line = _solve(lambda g: end(g)[0] > b, k.begun, hi, k.iterations)
    z_line = end(g_line)[1]
    if gamma <= k.begun:
        # not turning yet: the paper's "straight on while L_d < 0", with a margin
        return 0.0 if z_line < k.margin else min(g_line, square)
    if z_line >= -k.slack:
        return min(g_line, square)
    return min(_solve(lambda g: end(g)[1] >= -k.slack, g_line, hi, k.iterations), square)


def turn_fits(x: float, z: float, theta: float, speed: float, b: float, k: Steering) -> bool:
    """True when, from a straight machine at this pose, driving straight on and then
    the tightest turn the operator plans on (at ``speed``) ends on the line x = b
    square before the square point (within ``k.slack``): where reversing may stop.
    Driving straight on shifts the turn's end along the heading, so the straight that
    puts it on the line is ``(x_end - b) / cos theta``."""
    x_end, z_end, _th = predict_turn(x, z, theta, 0.0, speed, k.gamma_max, k, x_min=b)
    if x_end <= b:
        return False
    return z_end - (x_end - b) * math.tan(theta) >= -k.slack
