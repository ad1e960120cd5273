"""The operator's state machine against a scripted fake machine (no physics).

Each test scripts ``MachineState`` values, steps the model every 20 ms and checks that a
transition fires on its event, and only then, and what the operator does in each phase.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import pytest

from dbc.contract import load_database
from dbc.vectors import Controls, MachineState
from dbc.workplace import load_workplace
from operator_ecu import estimation, geometry
from operator_ecu.model import OperatorModel
from operator_ecu.params import load_operator
from operator_ecu.phases import Phase

DT = 0.02


class Script:
    """A scripted machine: a mutable MachineState and a clock."""

    def __init__(self, sets: Sequence[str] = (), wp_sets: Sequence[str] = ()) -> None:
        # the decisions themselves: no reaction time, no dwell of the hands, no shaking
        # of the bucket after emptying (each tested apart)
        self.params = load_operator(
            sets=[
                "style.reaction_time=0.0",
                "style.lever_dwell=0.0",
                "emptying.shakes_rough=0",
                *sets,
            ]
        )
        self.wp = load_workplace(sets=wp_sets)
        self.model = OperatorModel(self.params, self.wp)
        self.t = 0.0
        self.s = MachineState(
            x_m=self.wp.start_x,
            z_m=self.wp.a,
            theta_deg=0.0,
            bucket_height_m=0.3,
            bucket_angle_deg=0.0,
            bucket_payload_kg=7800.0,
            engine_speed_rpm=800.0,
        )
        self.last = Controls()

    def set(self, **fields: float | str) -> None:
        self.s = dataclasses.replace(self.s, **fields)  # type: ignore[arg-type]

    def step(self, n: int = 1, seen: bool = True) -> Controls:
        for _ in range(n):
            self.last = self.model.step(self.t, self.s if seen else None)
            self.t = round(self.t + DT, 9)
        return self.last

    def stays(self, phase: Phase, n: int = 25) -> None:
        """The phase holds for n steps (no event)."""
        for _ in range(n):
            self.step()
            assert self.model.phase is phase

    @property
    def phase(self) -> Phase:
        return self.model.phase

    # -- drive the model to a phase through the real transitions -------------------

    def to_tilt_back(self) -> None:
        p0 = self.params["phase0"]
        self.set(
            bucket_height_m=p0["bucket_height"],
            bucket_angle_deg=p0["bucket_angle"],
            engine_speed_rpm=1500.0,
        )
        self.step()
        assert self.phase is Phase.P1A_TILT_BACK

    def to_leaving_bank(self) -> None:
        self.to_tilt_back()
        self.set(bucket_angle_deg=self.params["knowledge"]["rollback_angle"])
        self.step()
        assert self.phase is Phase.P2_LEAVING_BANK

    def to_retardation(self) -> None:
        self.to_leaving_bank()
        b = self.model.leg.b
        self.set(x_m=b + 8.0, z_m=16.0, theta_deg=45.0, speed_mps=-3.0)
        self.set(bucket_height_m=self.model.dump_height + 0.2)
        self.step()
        assert self.phase is Phase.P3_RETARDATION

    def to_towards_receiver(self) -> None:
        self.to_retardation()
        self.set(speed_mps=-0.2)
        self.step()
        assert self.phase is Phase.P4_REVERSING
        self.set(speed_mps=0.5)
        self.step()
        assert self.phase is Phase.P5_TOWARDS_RECEIVER

    def to_emptying(self) -> None:
        self.to_towards_receiver()
        b = self.model.leg.b
        stop = self.params["approach"]["stop_distance"]
        self.set(x_m=b, z_m=stop + 0.05, theta_deg=90.0, speed_mps=0.3)
        c = self.step()
        # at the line still rolling faster than approach.arrival_speed: brake first
        assert self.phase is Phase.P5_TOWARDS_RECEIVER and c.brake == 1.0
        self.set(speed_mps=0.5 * self.params["approach"]["arrival_speed"])
        self.step()
        assert self.phase is Phase.P6_BUCKET_EMPTYING

    def to_leaving_receiver(self) -> None:
        self.to_emptying()
        self.set(bucket_payload_kg=0.0, bucket_angle_deg=self.params["knowledge"]["dump_angle"])
        self.step()
        assert self.phase is Phase.P7_LEAVING_RECEIVER


def test_phase_names_are_the_dbc_value_table() -> None:
    sig = load_database().get_message_by_name("OPERATOR_STATUS").get_signal_by_name("Phase")
    names = {str(v) for v in sig.choices.values()}
    assert {p.value for p in Phase} <= names
    assert names - {p.value for p in Phase} == {"NOT_AVAILABLE"}


def test_initialisation_holds_until_pose_and_engine_speed() -> None:
    sc = Script()
    c = sc.step()
    assert sc.phase is Phase.P0_INITIALISATION
    assert (c.brake, c.direction) == (1.0, 0)
    assert c.lift == 1.0 and c.tilt == 1.0  # bucket below and tilted less than the start pose
    p0 = sc.params["phase0"]
    sc.set(bucket_height_m=p0["bucket_height"], bucket_angle_deg=p0["bucket_angle"])
    sc.stays(Phase.P0_INITIALISATION)  # engine still at low idle
    assert sc.last.lift == 0.0 and sc.last.tilt == 0.0
    sc.set(engine_speed_rpm=p0["engine_speed"] + 10.0)
    sc.step()
    assert sc.phase is Phase.P1A_TILT_BACK  # the bucket is full: the paper's start


def test_initialisation_with_empty_bucket_goes_filling() -> None:
    """An empty bucket (a real session's start, facing the pile) is brought to the
    digging pose, then the operator fills it."""
    sc = Script()
    sc.set(bucket_payload_kg=0.0)
    r = sc.params["return"]
    sc.set(bucket_height_m=r["dig_height"], bucket_angle_deg=r["dig_angle"])
    sc.set(engine_speed_rpm=1500.0)
    sc.step()
    assert sc.phase is Phase.P1_BUCKET_FILLING
    c = sc.step()
    assert c.kickdown and c.direction == 1 and c.throttle > 0


def test_filling_until_bucket_full_and_never_beyond_the_bucket() -> None:
    sc = Script()
    r = sc.params["return"]
    sc.set(bucket_payload_kg=0.0, bucket_height_m=r["dig_height"], bucket_angle_deg=20.0)
    sc.set(engine_speed_rpm=1500.0, bucket_angle_deg=5.0)
    sc.set(bucket_angle_deg=r["dig_angle"])
    sc.step()
    assert sc.phase is Phase.P1_BUCKET_FILLING
    k = sc.params["knowledge"]
    limit = k["bucket_reach"] - sc.params["filling"]["penetration"]
    sc.set(x_m=limit - 0.01, bucket_angle_deg=10.0, speed_mps=0.0)
    sc.stays(Phase.P1_BUCKET_FILLING, n=10)
    # the machine itself stays out of the pile: no traction, held; throttle for the pump
    assert (sc.last.direction, sc.last.brake) == (0, 1.0)
    assert sc.last.tilt > 0  # curls instead
    sc.set(bucket_payload_kg=0.9 * k["rated_payload"])
    sc.step()
    assert sc.phase is Phase.P1A_TILT_BACK


def test_tilt_back_until_fully_tilted_or_at_its_end_stop() -> None:
    sc = Script()
    sc.to_tilt_back()
    c = sc.step()
    assert c.tilt == 1.0 and c.direction == 0
    # rolling back: angle rising faster than the stall rate keeps phase 1a
    for i in range(20):
        sc.set(bucket_angle_deg=21.0 + i * 0.5)
        sc.step()
        assert sc.phase is Phase.P1A_TILT_BACK
    # the bucket stops short of the believed rollback angle (end stop): 0.3 s later go
    stall = sc.params["tilt_back"]["stall_time"]
    steps = 0
    while sc.phase is Phase.P1A_TILT_BACK:
        sc.step()
        steps += 1
        assert steps < 100
    assert sc.phase is Phase.P2_LEAVING_BANK
    assert steps * DT == pytest.approx(stall + DT, abs=DT)


def test_leaving_bank_reverses_lifts_and_steers_onto_the_vs_forward_arc() -> None:
    sc = Script()
    sc.to_leaving_bank()
    c = sc.step()
    assert (c.direction, c.lift) == (-1, 1.0)
    assert c.throttle == 1.0  # rough style
    assert c.steering == -1.0  # reversing: negative articulation turns theta up
    leg = sc.model.leg
    r_a = leg.r_reverse  # Eq. 5 for the bank line above where the V ends
    assert r_a == pytest.approx(geometry.aim_at_origin(sc.wp.a - leg.line, leg.b)[0])
    k = sc.params["knowledge"]
    lf, lr = k["hinge_to_front_axle"], k["hinge_to_rear_axle"]
    gamma_a = math.degrees(geometry.articulation_for_radius(r_a, lf, lr))

    def on_arc_a(phi_deg: float, heading_deg: float) -> None:
        """The hinge on the planned reversing arc, turned ``phi_deg`` along it; the front
        frame at ``heading_deg``, articulated to the Eq. 5 arc."""
        phi, th = math.radians(phi_deg), math.radians(heading_deg)
        xh, zh = r_a * math.sin(phi), sc.wp.a + r_a * (1.0 - math.cos(phi))
        sc.set(
            x_m=xh - lf * math.cos(th),
            z_m=zh - lf * math.sin(th),
            theta_deg=heading_deg,
            articulation_deg=-gamma_a,
            speed_mps=-2.0,
        )

    # on the planned arc, the arc planned again from there is the Eq. 5 arc: held
    on_arc_a(10.0, 10.0)
    assert sc.step().steering == 0.0
    # lagging behind it (the heading 5 deg flatter), it must turn tighter to still end
    # tangent to the forward arc; the paper's bearing line from there would only lag on
    on_arc_a(10.0, 5.0)
    assert sc.step().steering == -1.0
    assert sc.phase is Phase.P2_LEAVING_BANK


def test_estimation_only_after_passing_the_receiver() -> None:
    sc = Script()
    sc.to_leaving_bank()
    b = sc.model.leg.b
    # bucket already at dump height, but not yet past the receiver: keep reversing
    sc.set(bucket_height_m=sc.model.dump_height + 0.5, speed_mps=-3.0)
    sc.set(x_m=b - 0.5, z_m=12.0, theta_deg=40.0)
    sc.stays(Phase.P2_LEAVING_BANK)
    # just past it the required r_c is below the articulation limit: phase 2a
    sc.set(x_m=b + 0.3)
    r_c = geometry.remaining_path(b + 0.3, 12.0 - 1.5, math.radians(40.0), b)[0]
    assert r_c < sc.model.r_min
    sc.step()
    assert sc.phase is Phase.P2A_TURN_LIMITED
    sc.stays(Phase.P2A_TURN_LIMITED)
    c = sc.last
    assert (c.direction, c.lift) == (-1, 0.0)  # still phase-2 actions; lift held at height
    # achievable now: 2a is left, and with the bucket high the estimate says reverse
    sc.set(x_m=b + 8.0, z_m=16.0, theta_deg=45.0)
    sc.step()
    assert [t.target for t in sc.model.transitions[-2:]] == [
        Phase.P2_LEAVING_BANK,
        Phase.P3_RETARDATION,
    ]


def test_retardation_waits_for_the_lift_lifting_drive_ratio() -> None:
    """Phase 3 fires when the remaining path suffices for the lift at the current ratio."""
    sc = Script()
    sc.to_tilt_back()
    b = sc.model.dump_position(0)
    h, x, z, v = 1.0, b + 4.0, 14.0, 3.0
    ratio = 0.05  # m of lift per m driven: a slow lift
    th = math.radians(50.0)
    rollback = sc.params["knowledge"]["rollback_angle"]
    sc.set(x_m=x, z_m=z, theta_deg=50.0, speed_mps=-v, bucket_height_m=h, bucket_angle_deg=rollback)
    sc.step()
    assert sc.phase is Phase.P2_LEAVING_BANK
    fired = None
    for _ in range(600):
        # reverse along a straight line, lifting at the scripted ratio
        h += ratio * v * DT
        x += v * DT * math.cos(th)
        z += v * DT * math.sin(th)
        sc.set(x_m=x, z_m=z, bucket_height_m=h)
        sc.step()
        est = sc.model.last_estimate
        assert est is not None
        if sc.phase is Phase.P3_RETARDATION:
            fired = est
            break
        if est.achievable and est.ratio is not None:
            assert est.path.length < est.lift_distance  # not yet: no transition
    assert fired is not None
    assert fired.ratio == pytest.approx(ratio, rel=1e-6)
    assert fired.path.length >= fired.lift_distance
    assert fired.lift_distance == pytest.approx(fired.remaining_height / ratio, rel=1e-6)
    # a slower lift (half the ratio) reverses later, further from the receiver
    assert fired.path.length > 0


def test_estimate_directions_of_fig16_and_fig17() -> None:
    """The same pose: a slower lift needs more path, a higher bucket less (Fig. 16, 17)."""
    kw = {"r_min": 5.0, "dump_height": 3.6, "margin": 1.0}
    base = estimation.estimate(20.0, 14.0, math.radians(50), 10.0, ratio=0.1, height=1.5, **kw)
    slow = estimation.estimate(20.0, 14.0, math.radians(50), 10.0, ratio=0.05, height=1.5, **kw)
    high = estimation.estimate(20.0, 14.0, math.radians(50), 10.0, ratio=0.1, height=2.5, **kw)
    assert slow.lift_distance == pytest.approx(2 * base.lift_distance)
    assert high.lift_distance < base.lift_distance
    assert base.path.length == slow.path.length == high.path.length
    done = estimation.estimate(20.0, 14.0, math.radians(50), 10.0, ratio=None, height=3.7, **kw)
    assert done.lift_distance == 0.0 and done.ready


def test_retardation_then_reversing_then_forward() -> None:
    sc = Script()
    sc.to_retardation()
    c = sc.step()
    assert c.throttle == 0.0 and c.brake > 0 and c.direction == -1
    sc.set(articulation_deg=-10.0)
    assert sc.step().steering == 1.0  # articulation back to zero
    sc.set(speed_mps=-2.0)
    sc.stays(Phase.P3_RETARDATION)
    sc.set(speed_mps=-sc.params["retardation"]["shift_speed"] + 0.01)
    sc.step()
    assert sc.phase is Phase.P4_REVERSING
    c = sc.step()
    assert (c.direction, c.brake, c.lift) == (1, 0.0, 0.0) and c.throttle > 0
    sc.set(speed_mps=-0.3)
    sc.stays(Phase.P4_REVERSING)
    sc.set(speed_mps=0.2)
    sc.step()
    assert sc.phase is Phase.P5_TOWARDS_RECEIVER


def _square_point_pose(
    sc: Script, x: float, z: float, theta_deg: float, stop: float
) -> tuple[float, float, float]:
    """The pose the outbound approach plans from: the hinge's x, its z to where it is to be
    square (``final_straight`` before the stop line), the whole machine's heading (rad;
    articulation zero here)."""
    lf = sc.params["knowledge"]["hinge_to_front_axle"]
    th = math.radians(theta_deg)
    line = stop + lf + sc.params["approach"]["final_straight"]
    return x + lf * math.cos(th), z + lf * math.sin(th) - line, th


def test_towards_receiver_lifts_once_speed_builds_and_steers_by_eq8() -> None:
    sc = Script()
    sc.to_towards_receiver()
    b = sc.model.leg.b
    sc.set(bucket_height_m=2.0, x_m=b + 1.0, z_m=14.0, theta_deg=50.0, speed_mps=0.5)
    c = sc.step()
    assert c.lift == 0.0 and c.direction == 1  # lifting stopped until speed builds
    sc.set(speed_mps=1.5)
    c = sc.step()
    assert c.lift == 1.0
    sc.set(speed_mps=0.8)
    assert sc.step().lift == 1.0  # once resumed, lifting stays on
    # L_d > 0 here: steer positive to the Eq. 8 radius
    stop = sc.params["approach"]["safe_distance"]
    _, _, L_d, _ = geometry.remaining_path(*_square_point_pose(sc, b + 1.0, 14.0, 50.0, stop), b)
    assert L_d > 0
    assert sc.step().steering == 1.0
    # L_d < 0 (well before the steer lead): straight on
    sc.set(x_m=b + 8.0, z_m=11.5, theta_deg=30.0, articulation_deg=0.0)
    pose = _square_point_pose(sc, b + 8.0, 11.5, 30.0, stop)
    _, _, L_d, _ = geometry.remaining_path(*pose, b)
    assert L_d < -1.0
    assert geometry.straight_first_path(*pose, b)
    assert sc.step().steering == 0.0
    assert sc.phase is Phase.P5_TOWARDS_RECEIVER


def test_arrival_with_low_bucket_lifts_at_receiver_first() -> None:
    sc = Script()
    sc.to_towards_receiver()
    ap = sc.params["approach"]
    b = sc.model.leg.b
    sc.set(bucket_height_m=2.5, x_m=b, theta_deg=90.0, speed_mps=0.5)
    sc.set(z_m=ap["safe_distance"] + 1.0)
    sc.stays(Phase.P5_TOWARDS_RECEIVER, n=5)
    # the bucket is low, so the operator stops at the safe line, not the dump line
    sc.set(z_m=ap["safe_distance"] + 0.05)
    c = sc.step()
    assert sc.phase is Phase.P5_TOWARDS_RECEIVER and c.brake == 1.0  # stops first
    sc.set(speed_mps=0.5 * ap["arrival_speed"])
    sc.step()
    assert sc.phase is Phase.P5A_LIFT_AT_RECEIVER
    c = sc.step()
    assert c.lift == 1.0 and c.brake == 1.0 and c.throttle > 0
    sc.set(bucket_height_m=sc.model.dump_height - 0.01)
    sc.stays(Phase.P5A_LIFT_AT_RECEIVER)
    sc.set(bucket_height_m=sc.model.dump_height)
    sc.step()
    assert sc.phase is Phase.P6_BUCKET_EMPTYING


def test_emptying_then_cycle_counted_and_leaving_receiver() -> None:
    sc = Script()
    sc.to_emptying()
    c = sc.step()
    assert c.tilt == -1.0 and c.lift > 0
    assert sc.model.cycle_count == 0
    sc.set(bucket_payload_kg=3000.0, bucket_angle_deg=-45.0)
    sc.stays(Phase.P6_BUCKET_EMPTYING)
    sc.set(bucket_payload_kg=100.0)
    sc.step()
    assert sc.phase is Phase.P7_LEAVING_RECEIVER
    assert sc.model.cycle_count == 1
    assert sc.model.status.cycle_count == 1
    assert sc.model.status.phase == "P7_LEAVING_RECEIVER"


def test_a_pass_stopped_short_of_the_line_dumps_from_there() -> None:
    """Stopped within approach.arrival_window short of the stop line (a tight turn in is
    driven slowly: a = 4.81 m, b = 7.45 m stopped 0.4 m short, found with
    bench/envelope.py --random 40 --seeds 1-2 --cycles 6): the pass has arrived, and
    phase 6 empties from there, the machine held, brake on and out of gear. Creeping on
    to the line in gear at idle ran the engine down to 690 rpm; it had to rev up again
    before the dump, and emptying took 5.6 s (point 4: 2-5 s)."""
    sc = Script()
    sc.to_towards_receiver()
    ap = sc.params["approach"]
    short = ap["stop_distance"] + 0.7 * ap["arrival_window"]
    sc.set(x_m=sc.model.leg.b, z_m=short, theta_deg=90.0, speed_mps=0.0)
    sc.set(bucket_height_m=sc.model.dump_height + 0.1)
    c = sc.step()
    assert sc.phase is Phase.P6_BUCKET_EMPTYING  # arrived where it stopped
    assert c.brake == 1.0 and c.direction == 0
    sc.set(bucket_payload_kg=3000.0, bucket_angle_deg=-45.0)
    for _ in range(50):
        c = sc.step()
        assert sc.phase is Phase.P6_BUCKET_EMPTYING
        assert c.direction == 0 and c.brake == 1.0, c  # no creeping on to the line


def test_tilted_out_the_rough_style_shakes_the_bucket_before_leaving() -> None:
    sc = Script(sets=["emptying.shakes_rough=2"])
    shake_time = sc.params["emptying"]["shake_time"]
    sc.to_emptying()
    assert sc.step().tilt == -1.0
    # at the dump stop, the loose material gone: roll back, dump again, twice
    stop = sc.params["knowledge"]["dump_angle"]
    sc.set(bucket_payload_kg=100.0, bucket_angle_deg=stop)
    for _ in range(2):
        c = sc.step()
        assert c.tilt == 1.0 and sc.phase is Phase.P6_BUCKET_EMPTYING
        sc.set(bucket_angle_deg=stop + 8.0)
        n = 0
        while sc.step().tilt == 1.0:
            n += 1
            assert n * DT < shake_time + 2 * DT
        assert sc.last.tilt == -1.0 and n * DT >= shake_time - DT
        assert sc.phase is Phase.P6_BUCKET_EMPTYING
        sc.stays(Phase.P6_BUCKET_EMPTYING, 5)  # on the way back to the stop
        assert sc.last.tilt == -1.0
        sc.set(bucket_angle_deg=stop)
    sc.step()
    assert sc.phase is Phase.P7_LEAVING_RECEIVER
    assert sc.model.cycle_count == 1


def test_cycles_target_finishes_after_emptying() -> None:
    sc = Script(sets=["session.cycles=1"])
    sc.to_emptying()
    sc.set(bucket_payload_kg=0.0, bucket_angle_deg=-45.0)
    sc.step()
    assert sc.model.finished and sc.model.status.phase == "FINISHED"
    c = sc.step(10)
    assert (c.throttle, c.brake, c.direction, c.lift, c.tilt) == (0.0, 1.0, 0, 0.0, 0.0)


def test_return_leg_phases_7_to_10_and_back_to_filling() -> None:
    sc = Script()
    sc.to_leaving_receiver()
    ap = sc.params["approach"]
    c = sc.step()
    assert c.direction == -1
    assert c.lift == 0.0  # the bucket is still over the receiver: no lowering yet
    assert c.steering == 1.0  # reversing mirrored: positive articulation turns theta down
    sc.set(z_m=ap["safe_distance"] + 0.5, bucket_height_m=3.8)
    assert sc.step().lift == -1.0  # clear of the receiver: lower to carry height
    # reverse outwards along the mirrored aim-at-origin line, bucket lowered: P8 fires once
    # past the bank line z = a with an achievable straight-first path to the bank, not before
    b, a = sc.model.b_k, sc.wp.a
    leg = sc.model.leg
    r_a2, _, alpha2 = geometry.aim_at_origin(b - leg.line, a)  # the V ends on the bank line
    assert leg.mirrored and leg.r_reverse == pytest.approx(r_a2)
    zc, xc = geometry.cusp(b - leg.line, a, r_a2, alpha2)
    xc += leg.line
    sc.set(bucket_height_m=sc.params["return"]["carry_height"])
    fired = False
    for i in range(400):
        f = 0.5 + 0.005 * i
        sc.set(x_m=xc * f, z_m=zc * f, theta_deg=90.0 - math.degrees(alpha2), speed_mps=-3.0)
        xl, zl, tl = leg.pose(sc.s)
        # judged where the machine will stand once braked (return.stop_decel)
        d = 3.0**2 / (2.0 * sc.params["return"]["stop_decel"])
        xl, zl = xl + d * math.cos(tl), zl + d * math.sin(tl)
        path = estimation.path_to_receiver(xl, zl - leg.stop, tl, leg.b)
        offset = sc.params["estimation"]["pass_offset"]
        event = xl > leg.b + offset and path.exists and path.r_c >= sc.model.r_min
        sc.step()
        assert (sc.phase is Phase.P8_RETARDATION_AND_REVERSING) == event
        if event:
            fired = True
            assert sc.s.z_m > a
            break
    assert fired
    c = sc.step()
    assert c.throttle == 0.0 and c.brake > 0 and c.direction == -1
    sc.set(speed_mps=-0.5)
    c = sc.step()
    assert c.direction == 1 and c.brake == 0.0
    sc.stays(Phase.P8_RETARDATION_AND_REVERSING)
    sc.set(speed_mps=0.3)
    sc.step()
    assert sc.phase is Phase.P9_TOWARDS_BANK
    c = sc.step()
    assert c.direction == 1 and c.lift == -1.0  # down to the digging pose
    stop = sc.params["knowledge"]["bucket_reach"] + sc.params["return"]["retard_distance"]
    sc.set(x_m=stop + 1.0, z_m=a, theta_deg=0.0, speed_mps=3.0)
    sc.stays(Phase.P9_TOWARDS_BANK)
    sc.set(x_m=stop - 0.01)
    sc.step()
    assert sc.phase is Phase.P10_RETARDATION_AT_BANK
    c = sc.step()
    assert c.throttle == 0.0 and c.brake > 0  # 3 m/s is above the pile entry speed
    sc.set(x_m=sc.params["knowledge"]["bucket_reach"] + 0.2, speed_mps=1.0)
    sc.stays(Phase.P10_RETARDATION_AT_BANK, n=5)
    sc.set(x_m=sc.params["knowledge"]["bucket_reach"])
    sc.step()
    assert sc.phase is Phase.P1_BUCKET_FILLING


def _to_retardation_at_bank(sc: Script, theta_deg: float) -> None:
    """From emptying through the return to phase 10, entered on the bank line with the
    (straight) machine at ``theta_deg`` to square."""
    sc.to_leaving_receiver()
    leg = sc.model.leg
    sc.set(bucket_height_m=sc.params["return"]["carry_height"], speed_mps=-3.0)
    for i in range(400):  # reverse out until the operator stops (phase 8)
        sc.set(z_m=1.5 + 0.05 * i, x_m=leg.b + 0.02 * i, theta_deg=90.0 - 0.15 * i)
        sc.step()
        if sc.phase is Phase.P8_RETARDATION_AND_REVERSING:
            break
    assert sc.phase is Phase.P8_RETARDATION_AND_REVERSING
    sc.set(speed_mps=0.3)
    sc.step()
    assert sc.phase is Phase.P9_TOWARDS_BANK
    stop = sc.params["knowledge"]["bucket_reach"] + sc.params["return"]["retard_distance"]
    sc.set(x_m=stop - 0.01, z_m=sc.wp.a, theta_deg=theta_deg, articulation_deg=0.0)
    sc.set(speed_mps=1.0)
    sc.step()
    assert sc.phase is Phase.P10_RETARDATION_AT_BANK


def test_coming_in_off_square_the_operator_backs_off_and_comes_in_again() -> None:
    sc = Script()
    _to_retardation_at_bank(sc, theta_deg=10.0)  # more than return.shunt_heading off
    c = sc.step()
    assert c.direction == 1 and c.brake > 0 and c.throttle == 0.0  # stop first
    sc.set(speed_mps=0.0)
    c = sc.step()
    assert c.direction == -1 and c.throttle > 0  # back off, straight
    dt = 0.02
    backed = 0.0
    x = sc.s.x_m
    while sc.step().direction == -1:
        assert sc.phase is Phase.P10_RETARDATION_AT_BANK
        sc.set(speed_mps=-1.0, x_m=x + backed)
        backed += 1.0 * dt
        assert backed < sc.params["return"]["shunt_distance"] + 0.5
        assert sc.last.steering == 0.0
    assert backed >= sc.params["return"]["shunt_distance"] - 0.1
    # in again, braking the reverse motion first, then forward towards the pile
    assert sc.last.direction == 1 and sc.last.brake > 0
    sc.set(speed_mps=0.5)
    assert sc.step().direction == 1
    assert sc.phase is Phase.P10_RETARDATION_AT_BANK
    sc.set(x_m=sc.params["knowledge"]["bucket_reach"], theta_deg=0.0)
    sc.step()
    assert sc.phase is Phase.P1_BUCKET_FILLING


def _backs_off(sc: Script) -> None:
    """One back-off in phase 10: stopped, it reverses straight return.shunt_distance."""
    sc.set(speed_mps=0.0)
    c = sc.step()
    assert c.direction == -1 and c.steering == 0.0
    x, backed = sc.s.x_m, 0.0
    while sc.step().direction == -1:
        sc.set(speed_mps=-1.0, x_m=x + backed)
        backed += 0.02
        assert backed < sc.params["return"]["shunt_distance"] + 0.5
    assert sc.phase is Phase.P10_RETARDATION_AT_BANK


def test_still_off_square_back_at_its_line_it_backs_off_again_up_to_return_shunts() -> None:
    sc = Script()
    assert sc.params["return"]["shunts"] == 2
    _to_retardation_at_bank(sc, theta_deg=10.0)
    stop = sc.params["knowledge"]["bucket_reach"] + sc.params["return"]["retard_distance"]
    for _ in range(2):
        sc.step()  # rolling in: it stops first
        _backs_off(sc)
        sc.set(speed_mps=1.0)
        assert sc.step().direction == 1  # in again, still 10 deg off ...
        sc.set(x_m=stop - 0.01)  # ... back at phase 10's line
        c = sc.step()
    # two back-offs done: it rolls in as it is
    assert c.direction == 1
    sc.set(speed_mps=0.0)
    for _ in range(25):
        assert sc.step().direction == 1


def test_coming_in_square_the_operator_rolls_straight_into_the_pile() -> None:
    sc = Script()
    _to_retardation_at_bank(sc, theta_deg=2.0)  # within return.shunt_heading
    for _ in range(50):
        c = sc.step()
        assert c.direction == 1 and sc.phase is Phase.P10_RETARDATION_AT_BANK


def test_second_cycle_dumps_further_along_the_receiver() -> None:
    sc = Script()
    b0 = sc.model.dump_position(0)
    sc.to_leaving_bank()
    assert sc.model.leg.b == b0
    wp = sc.wp
    w = sc.params["knowledge"]["bucket_width"]
    bs = [sc.model.dump_position(k) for k in range(wp.passes)]
    assert bs == sorted(bs) and len(set(bs)) == wp.passes
    m = sc.params["perception"]["placement_margin"]
    assert m > 0.0
    assert bs[0] - w / 2 >= wp.receiver_x_min + m - 1e-9  # a miss of m still lands in
    assert bs[-1] + w / 2 <= wp.receiver_x_max - m + 1e-9
    steps = [q - p for p, q in itertools.pairwise(bs)]
    assert max(steps) == pytest.approx(min(steps))  # evenly spread
    assert sc.model.dump_position(wp.passes) == pytest.approx(bs[0])  # next truck
    assert (bs[0] + bs[-1]) / 2 == pytest.approx(wp.b)  # centred on the receiver


def test_machine_state_missing_waits_braked_then_resumes_interrupted_phase() -> None:
    sc = Script()
    sc.to_retardation()
    c = sc.step(3, seen=False)
    assert sc.model.status.phase == "WAITING_FOR_MACHINE"
    assert (c.throttle, c.brake, c.direction, c.steering, c.lift, c.tilt) == (
        0.0,
        1.0,
        0,
        0.0,
        0.0,
        0.0,
    )
    sc.step(50, seen=False)
    assert sc.phase is Phase.WAITING_FOR_MACHINE
    # back, at standstill (it was braked): re-enter retardation, whose exit fires at once
    sc.set(speed_mps=0.0)
    sc.step()
    assert [t.target for t in sc.model.transitions[-2:]] == [
        Phase.P3_RETARDATION,
        Phase.P4_REVERSING,
    ]


def test_waiting_before_any_state_starts_in_phase_0() -> None:
    sc = Script()
    sc.step(5, seen=False)
    assert sc.phase is Phase.WAITING_FOR_MACHINE
    sc.step()
    assert sc.phase is Phase.P0_INITIALISATION


def test_reaction_time_delays_the_transition() -> None:
    sc = Script(sets=["style.reaction_time=0.2"])
    p0 = sc.params["phase0"]
    sc.set(bucket_height_m=p0["bucket_height"], bucket_angle_deg=p0["bucket_angle"])
    sc.set(engine_speed_rpm=1500.0)
    t_event = sc.t
    while sc.phase is Phase.P0_INITIALISATION:
        c = sc.step()
        assert c.brake == 1.0  # phase-0 actions continue meanwhile
        assert sc.t < 1.0
    entered = sc.model.transitions[-1].t_s
    assert entered - t_event == pytest.approx(0.2, abs=1e-9)


def test_styles_rough_on_off_smooth_proportional() -> None:
    rough = Script()
    smooth = Script(sets=["style.mode=smooth"])
    for sc in (rough, smooth):
        sc.set(bucket_height_m=0.7, bucket_angle_deg=15.0)
    # the smooth hand moves the lever at a limited rate: a few steps to get there
    r, s = rough.step(10), smooth.step(10)
    assert r.lift == 1.0 and r.tilt == 1.0
    gain = smooth.params["style"]
    assert s.lift == pytest.approx(gain["lift_gain"] * 0.1)
    assert s.tilt == pytest.approx(gain["tilt_gain"] * 5.0)


def test_deterministic() -> None:
    def run() -> list[Controls]:
        sc = Script(sets=["style.reaction_time=0.2"])
        out = []
        for i in range(300):
            sc.set(
                bucket_height_m=0.3 + 0.01 * i,
                bucket_angle_deg=min(44.0, 0.3 * i),
                engine_speed_rpm=800.0 + 5.0 * i,
                x_m=2.6 + 0.02 * max(0, i - 150),
                speed_mps=-0.5 if i > 150 else 0.0,
            )
            out.append(sc.step())
        return out

    assert run() == run()
