"""Path geometry (paper Eq. 1-11): checked values from paper-notes.md and invariants."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from operator_ecu import geometry as g

D = math.radians

# paper-notes.md "Checked values, Eq. 1-2"
EQ12 = [
    (10, 10, 30, 37.3205, 17.3205),
    (10, 10, 45, 24.1421, 24.1421),
    (10, 15, 45, 32.6777, 27.6777),
    (20, 8, 60, 18.2487, 58.2487),
]
# "Checked values, Eq. 5-7"
EQ57 = [
    (10, 10, 24.1421, 24.1421, 45.000),
    (10, 15, 40.0000, 22.5000, 36.870),
    (20, 8, 17.0076, 63.5189, 62.641),
    (5, 12, 37.5000, 10.6667, 28.072),
]
# "Checked values, Eq. 8-11 (b = 10)"
EQ811 = [
    (17.0711, 17.0711, 45, 24.1421, 18.9613, 0.0000, 18.9613),
    (20, 12, 30, 20.0000, 20.9440, -5.3205, 15.6235),
    (14, 6, 60, 29.8564, 15.6328, -8.9282, 6.7046),
]

lengths = st.floats(min_value=1.0, max_value=60.0, allow_nan=False)


@pytest.mark.parametrize(("a", "b", "alpha", "r_a", "r_b"), EQ12)
def test_arc_radii_checked_values(a: float, b: float, alpha: float, r_a: float, r_b: float) -> None:
    got = g.arc_radii(a, b, D(alpha))
    assert got == pytest.approx((r_a, r_b), abs=1e-4)


@pytest.mark.parametrize(("a", "b", "alpha", "r_a", "r_b"), [r for r in EQ12 if r[2] == 45])
def test_arc_radii_45_checked_values(
    a: float, b: float, alpha: float, r_a: float, r_b: float
) -> None:
    assert g.arc_radii_45(a, b) == pytest.approx((r_a, r_b), abs=1e-4)


@given(lengths, lengths)
def test_eq3_4_are_eq1_2_at_45_degrees(a: float, b: float) -> None:
    assert g.arc_radii_45(a, b) == pytest.approx(g.arc_radii(a, b, D(45)), rel=1e-9)


@pytest.mark.parametrize(("a", "b", "r_a", "r_b", "alpha"), EQ57)
def test_aim_at_origin_checked_values(
    a: float, b: float, r_a: float, r_b: float, alpha: float
) -> None:
    got_a, got_b, got_alpha = g.aim_at_origin(a, b)
    assert (got_a, got_b) == pytest.approx((r_a, r_b), abs=1e-4)
    assert math.degrees(got_alpha) == pytest.approx(alpha, abs=1e-3)


@pytest.mark.parametrize(("x", "z", "theta", "r_c", "L_c", "L_d", "L"), EQ811)
def test_remaining_path_checked_values(
    x: float, z: float, theta: float, r_c: float, L_c: float, L_d: float, L: float
) -> None:
    assert g.remaining_path(x, z, D(theta), 10.0) == pytest.approx((r_c, L_c, L_d, L), abs=2e-4)


def test_cusp_of_equidistant_layout_is_first_eq8_row() -> None:
    r_a, _, alpha = g.aim_at_origin(10.0, 10.0)
    assert g.cusp(10.0, 10.0, r_a, alpha) == pytest.approx((17.0711, 17.0711), abs=1e-4)


def _arc_point(centre: tuple[float, float], r: float, p: tuple[float, float]) -> float:
    return math.hypot(p[0] - centre[0], p[1] - centre[1]) - r


@given(lengths, lengths)
def test_aim_at_origin_arcs_tangent_to_each_other_lines_and_through_origin(
    a: float, b: float
) -> None:
    r_a, r_b, alpha = g.aim_at_origin(a, b)
    assert 0.0 < alpha < math.pi / 2
    c_a = (0.0, a + r_a)  # arc a tangent to z = a at (0, a): centre straight above
    c_b = (b + r_b, 0.0)  # arc b tangent to x = b at (b, 0)
    # arcs tangent to each other (externally): centre distance r_a + r_b
    assert math.dist(c_a, c_b) == pytest.approx(r_a + r_b, rel=1e-9)
    p = g.cusp(a, b, r_a, alpha)
    assert _arc_point(c_a, r_a, p) == pytest.approx(0.0, abs=1e-7 * (r_a + r_b))
    assert _arc_point(c_b, r_b, p) == pytest.approx(0.0, abs=1e-7 * (r_a + r_b))
    # the shared tangent at the cusp (perpendicular to the line of centres) passes O
    tx, tz = c_b[1] - c_a[1], c_a[0] - c_b[0]
    cross = p[0] * tz - p[1] * tx
    assert cross == pytest.approx(0.0, abs=1e-7 * (a + b) ** 2)
    # and its angle is alpha, measured like theta; so the cusp aims at O
    assert g.aims_at_origin(p[0], p[1], alpha, 1e-7)
    # the two identities of paper-notes (tangent through O, arcs tangent)
    assert r_a * r_b == pytest.approx(a * a + 2 * a * r_a, rel=1e-9)
    assert r_a * r_b == pytest.approx(b * b + 2 * b * r_b, rel=1e-9)


@given(lengths, lengths, st.floats(min_value=5.0, max_value=85.0))
def test_eq1_2_arcs_tangent_for_any_alpha(a: float, b: float, alpha_deg: float) -> None:
    alpha = D(alpha_deg)
    r_a, r_b = g.arc_radii(a, b, alpha)
    assume(r_a > 0 and r_b > 0)
    c_a = (0.0, a + r_a)
    c_b = (b + r_b, 0.0)
    assert math.dist(c_a, c_b) == pytest.approx(r_a + r_b, rel=1e-9)
    # the line of centres is perpendicular to the tangent of angle alpha
    assert math.atan2(c_a[1] - c_b[1], c_b[0] - c_a[0]) == pytest.approx(math.pi / 2 - alpha)


def _drive_arc(x: float, z: float, theta: float, r: float, length: float, n: int = 4000):
    """Integrate a point driving forward on a circle of radius r (exact per step)."""
    ds = length / n
    for _ in range(n):
        # midpoint heading: exact chord of a circular arc up to O(ds^3)
        mid = theta + ds / (2 * r)
        fx, fz = g.heading(mid)
        chord = 2 * r * math.sin(ds / (2 * r))
        x, z = x + chord * fx, z + chord * fz
        theta += ds / r
    return x, z, theta


@settings(max_examples=60)
@given(
    st.floats(min_value=0.5, max_value=40.0),
    st.floats(min_value=0.0, max_value=60.0),
    st.floats(min_value=0.0, max_value=75.0),
    st.floats(min_value=2.0, max_value=30.0),
)
def test_remaining_path_consistent_with_simulated_drive(
    d: float, z: float, theta_deg: float, b: float
) -> None:
    theta = D(theta_deg)
    x = b + d
    r_c, L_c, L_d, L = g.remaining_path(x, z, theta, b)
    xe, ze, te = _drive_arc(x, z, theta, r_c, L_c)
    assert te == pytest.approx(math.pi / 2, abs=1e-9)
    assert xe == pytest.approx(b, abs=1e-6 * (1 + r_c))
    # then the straight along x = b, facing -z, reaches z = 0 after L_d
    assert ze - L_d == pytest.approx(0.0, abs=1e-6 * (1 + r_c))
    assert pytest.approx(L_c + L_d) == L


@given(
    st.floats(min_value=0.5, max_value=40.0),
    st.floats(min_value=0.0, max_value=60.0),
    st.floats(min_value=1.0, max_value=75.0),
)
def test_straight_first_reaches_line_with_no_straight_left(
    d: float, z: float, theta_deg: float
) -> None:
    theta = D(theta_deg)
    b = 10.0
    path = g.straight_first_path(b + d, z, theta, b)
    _, _, L_d, L = g.remaining_path(b + d, z, theta, b)
    if path is None:
        return
    s, r_c, length = path
    assert s == pytest.approx(max(0.0, -L_d))
    fx, fz = g.heading(theta)
    xs, zs = b + d + s * fx, z + s * fz
    r2, L_c2, L_d2, _ = g.remaining_path(xs, zs, theta, b)
    assert r2 == pytest.approx(r_c)
    assert L_d2 == pytest.approx(max(0.0, L_d), abs=1e-7 * (1 + abs(L_d) + z))
    assert length == pytest.approx(s + L_c2 + L_d2)
    if L_d >= 0:
        assert length == pytest.approx(L)


@given(
    st.floats(min_value=0.5, max_value=40.0),
    st.floats(min_value=1.0, max_value=85.0),
    st.floats(min_value=2.0, max_value=20.0),
)
def test_driven_straight_by_that_much_the_arc_from_there_has_the_radius(
    d: float, theta_deg: float, radius: float
) -> None:
    """After driving the straight ``straight_to_radius`` gives (forward, or back where it
    is negative), the Eq. 8 arc from the new pose has the radius asked for."""
    theta = D(theta_deg)
    b = 10.0
    s = g.straight_to_radius(b + d, theta, b, radius)
    fx, _fz = g.heading(theta)
    r_c, _, _, _ = g.remaining_path(b + d + s * fx, 5.0, theta, b)
    assert r_c == pytest.approx(radius, rel=1e-9, abs=1e-9)
    # an arc wider than asked for has straight left to drive; a tighter one, none
    r_now = g.remaining_path(b + d, 5.0, theta, b)[0]
    assume(abs(r_now - radius) > 1e-6)
    assert (s > 0.0) == (r_now > radius)


@settings(max_examples=60)
@given(
    st.floats(min_value=0.2, max_value=5.0),
    st.floats(min_value=-3.0, max_value=30.0),
    st.floats(min_value=91.0, max_value=130.0),
)
def test_turned_past_square_short_of_the_line_the_arc_turns_back(
    d: float, extra: float, theta_deg: float
) -> None:
    theta, b = D(theta_deg), 10.0
    # z: the arc's own depth, and ``extra`` (< 0: a straight first, on which the arc
    # comes nearer, and fits)
    z = d * -math.cos(theta) / (1.0 - math.sin(theta)) + max(extra, 0.0)
    if extra < 0.0:
        d += extra * math.cos(theta)  # where the straight first would start
        z -= extra * math.sin(theta)
    assert g.straight_first_path(b - d, z, theta, b) is None  # unless asked to
    path = g.straight_first_path(b - d, z, theta, b, turning_back=True)
    assert path is not None
    s, r_c, length = path
    assert r_c < 0.0  # clockwise
    fx, fz = g.heading(theta)
    xs, zs = b - d + s * fx, z + s * fz
    # driven forward, the arc takes the heading back to square on the line x = b
    xe, ze, te = _drive_arc(xs, zs, theta, r_c, abs(r_c) * (theta - math.pi / 2))
    assert te == pytest.approx(math.pi / 2, abs=1e-9)
    assert xe == pytest.approx(b, abs=1e-6 * (1 + abs(r_c)))
    assert ze >= -1e-6 * (1 + abs(r_c)) and length >= s


def test_theta_90_degenerate_cases() -> None:
    assert g.remaining_path(10.0, 5.0, D(90), 10.0) == (math.inf, 0.0, 5.0, 5.0)
    r_c, L_c, _, L = g.remaining_path(12.0, 5.0, D(90), 10.0)
    assert (r_c, L_c, L) == (math.inf, math.inf, math.inf)


def test_bearing_measured_like_theta() -> None:
    assert g.bearing(10.0, 0.0) == pytest.approx(0.0)  # O straight towards -x
    assert g.bearing(0.0, 10.0) == pytest.approx(math.pi / 2)  # O straight towards -z
    assert g.bearing(5.0, 5.0) == pytest.approx(math.pi / 4)
    # a loader facing its bearing moves straight towards O
    x, z = 7.0, 3.0
    fx, fz = g.heading(g.bearing(x, z))
    assert (x + math.hypot(x, z) * fx, z + math.hypot(x, z) * fz) == pytest.approx(
        (0.0, 0.0), abs=1e-12
    )
    assert g.aims_at_origin(x, z, g.bearing(x, z) + D(0.5), D(1.0))
    assert not g.aims_at_origin(x, z, g.bearing(x, z) + D(2.0), D(1.0))


@given(st.floats(min_value=0.5, max_value=40.0), st.floats(0.8, 2.5), st.floats(0.8, 2.5))
def test_articulation_radius_round_trip(gamma_deg: float, lf: float, lr: float) -> None:
    r = g.radius_for_articulation(D(gamma_deg), lf, lr)
    assert r > 0
    assert math.degrees(g.articulation_for_radius(r, lf, lr)) == pytest.approx(gamma_deg)
    assert g.articulation_for_radius(-r, lf, lr) == pytest.approx(-D(gamma_deg))


def test_articulated_radius_geometry() -> None:
    # equal half-wheelbase l: R = l / tan(gamma / 2)
    assert g.radius_for_articulation(D(40), 1.7, 1.7) == pytest.approx(1.7 / math.tan(D(20)))
    assert g.articulation_for_radius(math.inf, 1.7, 1.7) == 0.0


@pytest.mark.parametrize(("a", "b"), [(10, 10), (10, 15), (20, 8), (5, 12)])
def test_theoretical_path(a: float, b: float) -> None:
    pts = g.theoretical_path(a, b, n=200)
    assert len(pts) == 200
    r_a, r_b, alpha = g.aim_at_origin(a, b)
    assert (0.0, a) in pts and (b, 0.0) in [(round(x, 12), round(z, 12)) for x, z in pts]
    cusp = g.cusp(a, b, r_a, alpha)
    assert min(math.dist(p, cusp) for p in pts) == pytest.approx(0.0, abs=1e-9)
    assert pts[0] == pytest.approx((-min(a, b) / 4, a))
    assert pts[-1] == pytest.approx((b, -min(a, b) / 4))
    # every arc point lies on its arc, inside the quadrant
    for x, z in pts:
        if x > 1e-9 and z > 1e-9:
            on_a = abs(math.hypot(x, z - a - r_a) - r_a) < 1e-9
            on_b = abs(math.hypot(x - b - r_b, z) - r_b) < 1e-9
            assert on_a or on_b
    # points advance monotonically along the path (no jumps)
    steps = [math.dist(p, q) for p, q in itertools.pairwise(pts)]
    assert max(steps) < 3 * sum(steps) / len(steps)


@given(
    st.floats(min_value=-1.0, max_value=12.0),
    st.floats(min_value=3.0, max_value=16.0),
    st.floats(min_value=4.0, max_value=9.0),
    st.floats(min_value=1.0, max_value=1.5),
)
def test_limited_alpha_range_bounds_both_arcs(a: float, b: float, r: float, k: float) -> None:
    lo, hi = g.limited_alpha_range(a, b, r, k * r)
    assume(1e-2 < lo < hi - 1e-3 and hi < math.pi / 2 - 1e-2)
    # at lo the forward arc is at the limit, at hi the reversing arc (Eq. 1-2)
    assert g.arc_radii(a, b, lo)[1] == pytest.approx(r, rel=1e-6)
    assert g.arc_radii(a, b, hi)[0] == pytest.approx(k * r, rel=1e-6)
    # and in between both are wider than their limits
    r_a, r_b = g.arc_radii(a, b, 0.5 * (lo + hi))
    assert r_a > k * r and r_b > r


def test_a_v_too_close_to_the_receiver_line_is_drivable_only_without_part_of_its_straight() -> None:
    # a = 4.43 m, b = 7.30 m (bench/envelope.py --random 40 --seed 1): the hinge leaves the
    # bank 2.3 m out, the square line 4.275 m from the receiver's side (1 m of it the
    # final straight); turning limit 6.66 m, the reversing arc 1.2 times wider
    a, b, r, rr = 4.43 - 4.275, 7.30 - 2.295, 6.655, 1.2 * 6.655
    lo, hi = g.limited_alpha_range(a, b, r, rr)
    assert lo > hi  # no such V from the bank pose as planned
    drop = g.drivable_drop(a, b, r, rr, 1.0)
    assert 0.0 < drop < 1.0
    lo, hi = g.limited_alpha_range(a + drop, b, r, rr)
    assert lo == pytest.approx(hi, abs=1e-6)
    r_a, r_b = g.arc_radii(a + drop, b, lo)
    assert r_a == pytest.approx(rr, rel=1e-5) and r_b == pytest.approx(r, rel=1e-6)
    lo, hi = g.limited_alpha_range(a + drop - 0.01, b, r, rr)
    assert lo > hi
    # a V that exists as planned keeps its straight; one that cannot be had gives it all
    assert g.drivable_drop(a + 1.0, b + 5.0, r, rr, 1.0) == 0.0
    assert g.drivable_drop(a, 1.0, r, rr, 1.0) == 1.0


def test_an_aim_too_close_to_where_the_v_begins_moves_out_until_the_v_is_drivable() -> None:
    # a = 4.26 m (the square line 3.28 m from the receiver's side, the whole final
    # straight given up), the hinge 3.4 m out of the bank, an aim at 6.4 m: turning limit
    # 6.70 m, the reversing arc to be 1.2 times wider
    a, b, r, rr = 4.26 - 3.28, 6.42 - 3.4, 6.70, 1.2 * 6.70
    lo, hi = g.limited_alpha_range(a, b, r, rr)
    assert lo > hi  # no such V to that aim
    reach = g.drivable_reach(a, b, r, rr, 5.0)
    assert 0.0 < reach < 5.0
    lo, hi = g.limited_alpha_range(a, b + reach, r, rr)
    assert lo == pytest.approx(hi, abs=1e-6)
    r_a, r_b = g.arc_radii(a, b + reach, lo)
    assert r_a == pytest.approx(rr, rel=1e-5) and r_b == pytest.approx(r, rel=1e-6)
    lo, hi = g.limited_alpha_range(a, b + reach - 0.01, r, rr)
    assert lo > hi
    # an aim that can be had stays; one beyond what may be moved moves all of it
    assert g.drivable_reach(a, b + 5.0, r, rr, 5.0) == 0.0
    assert g.drivable_reach(a, b, r, rr, 0.5) == 0.5


@settings(max_examples=200, deadline=None)
@given(st.floats(0.01, 30.0), st.floats(2.0, 15.0))
def test_the_s_curve_ends_its_offset_aside_square_after_its_run(d: float, r: float) -> None:
    """Driven out, the two opposite arcs of ``s_curve_length`` (and, beyond 2 r, the
    straight across between two quarter circles) end ``d`` beside the start, square
    again, after its run."""
    run = g.s_curve_length(d, r)
    phi = math.acos(max(-1.0, 1.0 - min(d, 2.0 * r) / (2.0 * r)))
    # first arc: centre at (r, 0) to the side; the second mirrors it about its end
    x1, z1 = r * (1.0 - math.cos(phi)), r * math.sin(phi)
    lateral = 2.0 * x1 + max(0.0, d - 2.0 * r)
    assert lateral == pytest.approx(d, abs=1e-9)
    assert run == pytest.approx(2.0 * z1, abs=1e-9)  # the straight across adds no run
    assert run >= min(d, 2.0 * r) - 1e-9 and g.s_curve_length(-d, r) == run
    assert g.s_curve_length(0.0, r) == 0.0


@settings(max_examples=100, deadline=None)
@given(st.floats(0.05, 8.0), st.floats(3.0, 12.0), st.floats(-0.6, 0.6))
def test_an_s_curve_from_a_heading_onto_the_line_ends_on_it_square(
    d: float, r: float, toward: float
) -> None:
    """Driven out step by step, an arc of ``r`` turning on towards the line and one back,
    split where ``s_curve_run`` puts them, end ``d`` beside the start and square after
    its run; heading away from the line it takes longer than from square, heading onto
    it less."""
    run = g.s_curve_run(d, r, toward)
    c = (1.0 + math.cos(toward) - d / r) / 2.0
    assume(0.01 < c < 0.99 and math.acos(c) > toward)  # two arcs, no straight across
    phi = math.acos(c)
    n = 4000
    lateral = along = 0.0
    psi = toward  # heading from the line's direction, positive onto the line
    for turn in (phi - toward, -phi):  # the first arc on to phi, the second back to 0
        ds = r * abs(turn) / n
        for _ in range(n):
            mid = psi + 0.5 * math.copysign(ds / r, turn)
            lateral += ds * math.sin(mid)
            along += ds * math.cos(mid)
            psi += math.copysign(ds / r, turn)
    assert psi == pytest.approx(0.0, abs=1e-9)
    assert lateral == pytest.approx(d, rel=1e-4, abs=1e-5)
    assert along == pytest.approx(run, rel=1e-4, abs=1e-5)
    assert g.s_curve_run(d, r, 0.0) == pytest.approx(g.s_curve_length(d, r))
    if toward > 1e-3:
        assert run < g.s_curve_length(d, r)
    elif toward < -1e-3:
        assert run > g.s_curve_length(d, r)
