"""Path geometry of the short loading cycle, named after the paper (R. Filla, §4, Eq. 1-11).

Frame (``shared/reference/paper-notes.md``): origin O where the bank face (x = 0, pile at
x < 0) meets the load receiver's side line (z = 0, receiver at z < 0). The orientation
theta is measured from the direction into the bank (-x) counter-clockwise towards the
receiver (-z): a loader with orientation theta faces ``(-cos theta, -sin theta)``.
The bearing beta is the direction from the loader to O, measured the same way.

All angles in this module are in **radians**; lengths in metres.

The theoretical path (Fig. 10a): straight and perpendicular to the bank on z = a, arc a
(centre ``(0, a + r_a)``) driven in reverse from ``(0, a)``, the cusp (reversing point) on
the arcs' shared tangent of angle alpha, arc b (centre ``(b + r_b, 0)``) driven forward to
``(b, 0)``, straight and perpendicular to the receiver on x = b.

Beside the paper, the articulated-frame relation between articulation angle and the
turning radius of the front axle centre (:func:`radius_for_articulation`): what an
operator knows of a machine's turning circle.
"""

from __future__ import annotations

import math
from collections.abc import Callable

HALF_PI = math.pi / 2.0


def heading(theta: float) -> tuple[float, float]:
    """Unit vector the loader faces at orientation ``theta``: ``(-cos theta, -sin theta)``."""
    return (-math.cos(theta), -math.sin(theta))


def arc_radii(a: float, b: float, alpha: float) -> tuple[float, float]:
    """Arc radii ``(r_a, r_b)`` of the theoretical path for a shared tangent angle alpha.

    Paper Eq. 1 and Eq. 2. ``0 < alpha < pi/2``.
    """
    r_a = 0.5 * ((a + b) * (1.0 + math.cos(alpha)) / math.sin(alpha) - (a - b))
    r_b = 0.5 * ((a + b) * math.cos(alpha) / (1.0 - math.sin(alpha)) + (a - b))
    return r_a, r_b


def arc_radii_45(a: float, b: float) -> tuple[float, float]:
    """Arc radii ``(r_a, r_b)`` for alpha = 45 deg, steering equally left and right.

    Paper Eq. 3 and Eq. 4.
    """
    sqrt2 = math.sqrt(2.0)
    r_a = (a + b) / sqrt2 + b
    r_b = (a - b * (1.0 - sqrt2)) / (2.0 - sqrt2)
    return r_a, r_b


def aim_at_origin(a: float, b: float) -> tuple[float, float, float]:
    """``(r_a, r_b, alpha)`` when the shared tangent passes through O (reverse aiming at O).

    Paper Eq. 5, Eq. 6 and Eq. 7; the paper's chosen strategy.
    """
    root = (a + b) * math.sqrt((a + b) ** 2 + 4.0 * a * b)
    r_a = b + (root - (a * a - b * b)) / (4.0 * a)
    r_b = a + (root + (a * a - b * b)) / (4.0 * b)
    alpha = math.acos((a + r_a) / (r_a + r_b))
    return r_a, r_b, alpha


def forward_limited(a: float, b: float, r_min: float) -> tuple[float, float, float]:
    """``(r_a, r_b, alpha)`` of the Eq. 1-2 path whose forward arc is ``r_min``: the
    drivable V when the Eq. 5-7 path is not (its forward arc tighter than the machine
    turns, which happens for a bank close to the receiver line, small ``a``).

    Eq. 2 solved for alpha: ``cos a / (1 - sin a) = tan(pi/4 + a/2) = (2 r_b - (a - b)) /
    (a + b)``; then Eq. 1. ``a`` may be zero or slightly negative (a bank line that is
    nearer the receiver than where the machine is to be square); ``a + b > 0``.
    """
    k = (2.0 * r_min - (a - b)) / (a + b)
    alpha = 2.0 * (math.atan(k) - math.pi / 4.0)
    alpha = min(max(alpha, 1e-3), HALF_PI - 1e-3)
    r_a, r_b = arc_radii(a, b, alpha)
    return r_a, r_b, alpha


def plan_v(
    a: float, b: float, r_min: float, limit_margin: float = 1.0
) -> tuple[float, float, float, float, bool]:
    """The V the operator plans from the bank line ``z = a`` to the square point on
    ``x = b``: ``(r_a, r_b, alpha, aim_x, limited)``.

    The paper's Eq. 5-7 path (aim at O while reversing) when its forward arc ``r_b`` is at
    least ``limit_margin * r_min``; otherwise (``limited``) the Eq. 1-2 path with the
    forward arc at the turning limit (:func:`forward_limited`), whose shared tangent no
    longer passes through O: the operator then aims, while reversing, at the point
    ``(aim_x, 0)`` where that tangent crosses the receiver line (for Eq. 5-7,
    ``aim_x = 0``: O itself). The margin: an Eq. 5-7 V whose forward arc is barely
    drivable leaves almost no room for a reversing turn that lags (its reversing arc is
    driven open-loop, then the bearing line), while the limited V's reversing arc is
    planned again from wherever the machine is.
    """
    limited = a <= 0.0
    if not limited:
        r_a, r_b, alpha = aim_at_origin(a, b)
        limited = r_b < r_min * limit_margin
    if not limited:
        return r_a, r_b, alpha, 0.0, False
    r_a, r_b, alpha = forward_limited(a, b, r_min)
    return r_a, r_b, alpha, tangent_crossing(a, b, r_a, alpha), True


def tangent_crossing(a: float, b: float, r_a: float, alpha: float) -> float:
    """x where the V's shared tangent (through the cusp, angle alpha) crosses z = 0: the
    point a limited V aims at while reversing (O itself for Eq. 5-7)."""
    cx, cz = cusp(a, b, r_a, alpha)
    return cx - cz * math.cos(alpha) / math.sin(alpha)


def limited_alpha_range(
    a: float, b: float, r_forward: float, r_reverse: float
) -> tuple[float, float]:
    """The tangent angles ``(lo, hi)`` (rad) of the Eq. 1-2 V's for (a, b) whose forward
    arc is at least ``r_forward`` and whose reversing arc is at least ``r_reverse``: the
    forward arc (Eq. 2) widens with alpha, the reversing arc (Eq. 1) tightens. ``lo`` is
    :func:`forward_limited`'s; ``hi`` solves Eq. 1 for ``r_a = r_reverse``:
    ``(1 + cos a) / sin a = cot(a / 2) = (2 r_reverse + a - b) / (a + b)``. No such V
    exists when ``lo > hi``."""
    lo = forward_limited(a, b, r_forward)[2]
    hi = 2.0 * math.atan2(a + b, 2.0 * r_reverse + a - b)
    return lo, hi


def drivable_drop(a: float, b: float, r_forward: float, r_reverse: float, most: float) -> float:
    """How far (m, at most ``most``) the line where the V ends must come nearer the
    receiver (``a`` grows by as much) for a V with its forward arc at ``r_forward`` and
    its reversing arc no tighter than ``r_reverse`` to exist
    (:func:`limited_alpha_range`): 0 when one exists as planned, ``most`` when none does
    even then. The range of tangent angles only widens as ``a`` grows."""
    return _least_shift(lambda drop: _v_exists(a + drop, b, r_forward, r_reverse), most)


def drivable_reach(a: float, b: float, r_forward: float, r_reverse: float, most: float) -> float:
    """How far (m, at most ``most``) the approach line must move away from where the V
    begins (``b`` grows by as much) for a V with its forward arc at ``r_forward`` and its
    reversing arc no tighter than ``r_reverse`` to exist (:func:`limited_alpha_range`): 0
    when one exists as planned, ``most`` when none does even then. The range of tangent
    angles only widens as ``b`` grows."""
    return _least_shift(lambda reach: _v_exists(a, b + reach, r_forward, r_reverse), most)


def _v_exists(a: float, b: float, r_forward: float, r_reverse: float) -> bool:
    lo, hi = limited_alpha_range(a, b, r_forward, r_reverse)
    return lo <= hi


def _least_shift(drivable: Callable[[float], bool], most: float) -> float:
    """The least shift in ``[0, most]`` for which ``drivable`` holds (which, once it holds,
    holds for every larger one): 0 when it holds already, ``most`` when it does not even
    there; bisection otherwise."""
    if most <= 0.0 or drivable(0.0):
        return 0.0
    if not drivable(most):
        return most
    lo, hi = 0.0, most
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if drivable(mid) else (mid, hi)
    return hi


def reversing_radius_to_limit(x: float, z: float, theta: float, b: float, r_b: float) -> float:
    """The reversing arc from ``(x, z, theta)`` that ends tangent to the forward arc of
    radius ``r_b`` which arrives square on ``x = b`` at ``z = 0``: the Eq. 1-2 path at
    the turning limit, planned again from wherever the machine is.

    The forward arc's centre is ``(b + r_b, 0)``; a reversing arc (theta growing) of
    radius r has its centre at ``(x - r sin theta, z + r cos theta)``; the two touch when
    the centres are ``r + r_b`` apart, which is linear in r:
    ``r = (u^2 + z^2 - r_b^2) / (2 (r_b + u sin theta - z cos theta))``, ``u = x - b - r_b``.
    inf when no finite arc does it (drive straight back), negative when only an arc the
    other way would (the caller clamps).
    """
    u = x - b - r_b
    den = 2.0 * (r_b + u * math.sin(theta) - z * math.cos(theta))
    num = u * u + z * z - r_b * r_b
    if abs(den) < 1e-9:
        return math.inf
    return num / den


def cusp(a: float, b: float, r_a: float, alpha: float) -> tuple[float, float]:
    """The reversing point: where arc a (radius ``r_a``) reaches the tangent angle alpha."""
    return (r_a * math.sin(alpha), a + r_a * (1.0 - math.cos(alpha)))


def remaining_path(x: float, z: float, theta: float, b: float) -> tuple[float, float, float, float]:
    """``(r_c, L_c, L_d, L)`` from pose ``(x, z, theta)`` to the receiver on the line x = b.

    Paper Eq. 8-11, with ``d = x - b``: an arc of radius ``r_c`` turning forward
    (counter-clockwise) until theta = 90 deg on x = b, then the straight ``L_d`` to z = 0.
    ``L_d < 0`` means the arc alone overshoots the receiver line (the paper then drives
    straight on first; see :func:`straight_first_path`). At theta = 90 deg the arc
    degenerates: on the approach line ``(inf, 0, z, z)``, off it ``(+-inf, inf, -inf, inf)``.
    """
    d = x - b
    one_minus_sin = 1.0 - math.sin(theta)
    if one_minus_sin <= 1e-12:
        if abs(d) <= 1e-9:
            return math.inf, 0.0, z, z
        return math.copysign(math.inf, d), math.inf, -math.inf, math.inf
    r_c = d / one_minus_sin
    L_c = r_c * (HALF_PI - theta)
    L_d = z - r_c * math.cos(theta)
    return r_c, L_c, L_d, L_c + L_d


def straight_to_radius(x: float, theta: float, b: float, radius: float) -> float:
    """How far (m) the machine at ``(x, theta)`` drives straight on before the Eq. 8 arc
    from there (:func:`remaining_path`, ``r_c = (x - b) / (1 - sin theta)``) is
    ``radius``: driving forward, ``x - b`` shrinks by ``cos theta`` a metre. Negative
    when that arc is already tighter; for 0 < theta < 90 deg."""
    return (x - b - radius * (1.0 - math.sin(theta))) / math.cos(theta)


def straight_first_path(
    x: float, z: float, theta: float, b: float, turning_back: bool = False
) -> tuple[float, float, float] | None:
    """The paper's phase-5 strategy when ``L_d < 0``: ``(s, r_c, L)`` or None.

    Drive straight on by ``s`` until ``L_d`` becomes zero (``L_d`` grows by exactly 1 per
    metre driven straight), then follow the Eq. 8 arc ``r_c`` from there (and its straight
    ``L_d``, zero unless no straight was needed first): ``L = s + L_c + L_d``.
    None when no such path exists (the straight would cross the approach line first,
    or the pose is already past it).

    ``turning_back``: turned past square (theta > 90 deg) short of the line (x < b), the
    arc turns back (clockwise, ``r_c < 0``, of radius ``|r_c|``): going forward such a
    machine closes on the line while it squares up, where reversing on only takes it
    further away. (Past square and past the line, ``r_c > 0`` as without it: the
    formula's arc is then no path, but its radius is wide, and the approach's terminal
    rule squares the machine up a little past the line.)
    """
    back = turning_back and theta > HALF_PI

    def wrong_way(r: float) -> bool:
        return r == 0.0 if back else r <= 0.0

    r_c, _, L_d, L = remaining_path(x, z, theta, b)
    if not math.isfinite(L) or wrong_way(r_c):
        return None
    if L_d >= 0.0:
        return 0.0, r_c, L
    s = -L_d
    xs = x + s * heading(theta)[0]
    zs = z + s * heading(theta)[1]
    r_c2, L_c2, _, _ = remaining_path(xs, zs, theta, b)
    if not math.isfinite(r_c2) or wrong_way(r_c2):
        return None
    return s, r_c2, s + L_c2


def s_curve_length(offset: float, radius: float) -> float:
    """The run (m, along the line) of the S-curve onto a parallel line ``offset`` beside
    the machine's: two opposite arcs of ``radius``, each turning by phi with
    ``offset = 2 r (1 - cos phi)`` (beyond ``2 r``, two quarter circles with the rest
    driven straight across between them: a run of ``2 r``)."""
    d = abs(offset)
    if d >= 2.0 * radius:
        return 2.0 * radius
    phi = math.acos(1.0 - d / (2.0 * radius))
    return 2.0 * radius * math.sin(phi)


def s_curve_run(offset: float, radius: float, toward: float) -> float:
    """The run (m, along the line) of the S-curve onto a line ``offset`` beside the
    machine, which already heads ``toward`` (rad; negative: away from the line) onto it:
    an arc of ``radius`` on to ``phi`` towards the line and one back, with
    ``offset = r (cos toward - cos phi) + r (1 - cos phi)``; run ``r (2 sin phi - sin
    toward)`` (phi at most a quarter turn, the rest driven straight across).
    :func:`s_curve_length` is the case ``toward = 0``."""
    c = (1.0 + math.cos(toward) - abs(offset) / radius) / 2.0
    phi = math.acos(min(1.0, max(0.0, c)))
    return max(0.0, radius * (2.0 * math.sin(phi) - math.sin(toward)))


def bearing(x: float, z: float) -> float:
    """beta, the direction from the loader at ``(x, z)`` to O, measured like theta."""
    return math.atan2(z, x)


def angle_difference(a: float, b: float) -> float:
    """``a - b`` wrapped to ``[-pi, pi)``."""
    return (a - b + math.pi) % (2.0 * math.pi) - math.pi


def aims_at_origin(x: float, z: float, theta: float, tol: float) -> bool:
    """True when the loader's front points at O within ``tol``: beta = theta (Fig. 11)."""
    return abs(angle_difference(bearing(x, z), theta)) <= tol


def radius_for_articulation(gamma: float, l_front: float, l_rear: float) -> float:
    """Turning radius of the front axle centre at articulation ``gamma`` (steady state).

    Articulated frame with the hinge ``l_front`` behind the front axle and ``l_rear`` ahead
    of the rear axle: ``R = (l_front cos gamma + l_rear) / sin gamma`` (the instantaneous
    centre lies where both axle lines meet). Signed like ``gamma``; inf when straight.
    """
    s = math.sin(gamma)
    if s == 0.0:
        return math.inf
    return (l_front * math.cos(gamma) + l_rear) / s


def articulation_for_radius(radius: float, l_front: float, l_rear: float) -> float:
    """Articulation giving the front axle centre a turning radius ``radius`` (signed).

    Inverse of :func:`radius_for_articulation`; 0 for an infinite radius.
    """
    if math.isinf(radius):
        return 0.0
    r = abs(radius)
    hyp = math.hypot(r, l_front)
    gamma = math.atan2(l_front, r) + math.asin(min(1.0, l_rear / hyp))
    return math.copysign(gamma, radius)


def theoretical_path(
    a: float, b: float, n: int = 200, straight: float | None = None
) -> list[tuple[float, float]]:
    """The Eq. 5-7 path as ``n`` points ``(x, z)`` in driving order (Fig. 10a).

    Straight from the bank (``straight`` metres on z = a, x <= 0; default ``min(a, b)/4``),
    arc a driven in reverse from ``(0, a)`` to the cusp, arc b driven forward to
    ``(b, 0)``, straight to the receiver (``straight`` metres on x = b, z <= 0). The
    segment ends, including the cusp, are among the points.
    """
    if n < 5:
        raise ValueError("theoretical_path needs n >= 5")
    s0 = min(a, b) / 4.0 if straight is None else straight
    r_a, r_b, alpha = aim_at_origin(a, b)
    lengths = [s0, r_a * alpha, r_b * (HALF_PI - alpha), s0]
    total = sum(lengths)
    # points per segment (each with both ends; neighbours share an end): sum(counts) - 3 == n
    free = n - 5
    counts = [2 + math.floor(free * seg / total) for seg in lengths]
    counts[1] += n + 3 - sum(counts)
    cx_a, cz_a = 0.0, a + r_a
    cx_b, cz_b = b + r_b, 0.0

    def seg_point(i: int, u: float) -> tuple[float, float]:
        if i == 0:
            return (-s0 * (1.0 - u), a)
        if i == 1:
            phi = u * alpha
            return (cx_a + r_a * math.sin(phi), cz_a - r_a * math.cos(phi))
        if i == 2:
            phi = alpha + u * (HALF_PI - alpha)
            return (cx_b - r_b * math.sin(phi), cz_b + r_b * math.cos(phi))
        return (b, -s0 * u)

    points: list[tuple[float, float]] = []
    for i, count in enumerate(counts):
        start = 0 if i == 0 else 1
        for j in range(start, count):
            points.append(seg_point(i, j / (count - 1)))
    return points
