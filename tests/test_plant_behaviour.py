"""Behaviour of the physical wheel loader: coupling, energy, steering, collisions, filling.

Assertions are about physics (what must happen and roughly how much), never echoes of
the code's own numbers.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict

import numpy as np
import pytest

from dbc.diagnostics import Dtc
from dbc.vectors import Controls as C
from dbc.workplace import Workplace, load_workplace
from plant_ecu.kinematics import front_axle_radius
from plant_ecu.loader import WheelLoader
from plant_ecu.machine import MachineParams
from plant_ecu.params import load_machine_params

G = 9.81


@pytest.fixture(scope="module")
def machine() -> MachineParams:
    return load_machine_params()


@pytest.fixture(scope="module")
def site() -> Workplace:
    return load_workplace()


def far(machine: MachineParams, site: Workplace, **pose: float) -> WheelLoader:
    """A loader on open flat ground, facing +x (away from the pile and the receiver)."""
    wl = WheelLoader(machine, site)
    wl.place(x=300.0, z=300.0, theta_deg=180.0, articulation_deg=0.0, **pose)
    return wl


# ---------------------------------------------------------------- coupling


def test_driving_into_the_pile_pulls_the_engine_down_and_slows_the_lift(
    machine: MachineParams, site: Workplace
) -> None:
    def run(drive: bool) -> tuple[float, float]:
        wl = WheelLoader(machine, site)
        # the bucket's edge 0.4 m in the pile (the paper's start x; a session's own start
        # is 1 m short of the face)
        wl.place(x=2.6, pin_height=0.6, bucket_angle_deg=3.0, payload_kg=0.0)
        wl.step(C(throttle=1.0), 2.0)
        d = 1 if drive else 0
        wl.step(C(throttle=1.0, direction=d, kickdown=True), 1.0)
        wl.step(C(throttle=1.0, direction=d, kickdown=True, lift=1.0), 1.0)
        i = wl.internals()
        if drive:
            assert i["dig_depth_m"] > 0.3 and i["penetration_force_n"] > 50e3
        return wl.state().engine_speed_rpm, i["lift_cylinder_speed_mps"]

    n_pile, lift_pile = run(True)
    n_stand, lift_stand = run(False)
    assert n_pile < n_stand - 300.0
    assert lift_pile < 0.85 * lift_stand


def test_fuel_rate_rises_with_hydraulic_load(machine: MachineParams, site: Workplace) -> None:
    rates = []
    for lift in (0.0, 0.5, 1.0):
        wl = far(machine, site, pin_height=0.6, payload_kg=1e9)
        wl.step(C(throttle=1.0), 2.0)
        wl.step(C(throttle=1.0, lift=lift), 1.0)
        rates.append(wl.state().fuel_rate_lph)
    assert rates[0] < rates[1] < rates[2]
    assert rates[2] > 1.5 * rates[0]


# ---------------------------------------------------------------- energy


def test_coasting_decelerates_at_the_rolling_resistance(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site, pin_height=0.8, bucket_angle_deg=40.0, payload_kg=0.0)
    wl.step(C(throttle=1.0, direction=1, gear_request=3), 25.0)
    speeds = [wl.v]
    for _ in range(5):
        wl.step(C(), 1.0)
        speeds.append(wl.v)
    assert speeds[0] > 5.0
    assert all(b < a for a, b in itertools.pairwise(speeds))
    decel = (speeds[0] - speeds[-1]) / 5.0
    crr = machine.driveline.rolling_resistance
    # rolling resistance alone (plus the wheels' inertia): a = crr g m / (m + J/r^2)
    assert 0.8 * crr * G < decel < 1.05 * crr * G


def test_braking_from_top_speed_takes_a_plausible_distance(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site, pin_height=0.8, bucket_angle_deg=40.0, payload_kg=0.0)
    wl.step(C(throttle=1.0, direction=1), 60.0)
    v0 = wl.v
    assert v0 * 3.6 > 35.0
    x0 = wl.x
    wl.step(C(brake=1.0), 10.0)
    dist = wl.x - x0
    mu = machine.driveline.traction_coefficient
    crr = machine.driveline.rolling_resistance
    assert wl.v == pytest.approx(0.0, abs=1e-6)
    # not better than tyre friction plus rolling resistance allow, and within what a
    # 25 t loader needs (~10 m from 40 km/h)
    assert v0 * v0 / (2 * (mu + crr) * G) <= dist <= 20.0


def test_no_motion_without_power(machine: MachineParams, site: Workplace) -> None:
    # engine running at high idle but the transmission in neutral
    wl = far(machine, site)
    wl.step(C(throttle=1.0), 10.0)
    assert wl.v == 0.0 and wl.x == 300.0 and wl.z == 300.0
    # in gear at idle with the brakes applied: the brakes hold the converter's creep
    wl = far(machine, site)
    wl.step(C(direction=1, brake=1.0), 10.0)
    assert wl.v == 0.0 and wl.x == 300.0
    # the same without brakes creeps: the converter transmits torque at idle
    wl = far(machine, site)
    wl.step(C(direction=1), 10.0)
    assert wl.v > 0.1


def test_reversing_while_rolling_costs_more_fuel_than_braking_first(
    machine: MachineParams, site: Workplace
) -> None:
    """Paper phase 4: forward while rolling backwards forces the turbine backwards."""

    def run(brake_first: bool) -> tuple[float, float, float]:
        wl = far(machine, site, pin_height=1.5, bucket_angle_deg=40.0, payload_kg=7000.0)
        wl.step(C(throttle=1.0, direction=-1), 8.0)
        assert wl.v < -4.0
        fuel0 = wl.internals()["fuel_used_kg"]
        min_sr, max_imp = math.inf, 0.0
        if brake_first:
            while wl.v < -1e-3:
                wl.step(C(brake=1.0), 0.02)
        while wl.v < 1.0:
            wl.step(C(throttle=1.0, direction=1), 0.02)
            i = wl.internals()
            min_sr = min(min_sr, i["speed_ratio"])
            max_imp = max(max_imp, i["impeller_torque_nm"])
        return wl.internals()["fuel_used_kg"] - fuel0, min_sr, max_imp

    fuel_shift, sr_shift, imp_shift = run(False)
    fuel_brake, sr_brake, imp_brake = run(True)
    assert sr_shift < -0.2  # turbine driven backwards
    assert sr_brake > -0.05
    assert imp_shift > 1.1 * imp_brake  # the converter loads the engine beyond stall
    assert fuel_shift > 1.5 * fuel_brake


# ---------------------------------------------------------------- steering


def test_turning_radius_at_full_articulation_matches_the_geometry(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site, pin_height=0.8, bucket_angle_deg=40.0, payload_kg=0.0)
    amax = machine.chassis.articulation_max
    wl.step(C(throttle=0.0, steering=1.0), 5.0)  # steer standing to the end stop
    assert math.degrees(wl.gamma) == pytest.approx(amax, abs=1e-9)
    c = C(throttle=0.4, direction=1, gear_request=1, steering=1.0)
    wl.step(c, 5.0)
    pts = []
    for _ in range(40):
        wl.step(c, 0.5)
        pts.append((wl.x, wl.z))
    # least-squares circle (Kasa fit): x^2 + z^2 + a x + b z + c = 0
    xs = np.array([p[0] for p in pts])
    zs = np.array([p[1] for p in pts])
    sol = np.linalg.lstsq(np.c_[xs, zs, np.ones_like(xs)], -(xs**2 + zs**2), rcond=None)[0]
    cx, cz = -sol[0] / 2.0, -sol[1] / 2.0
    radii = [math.dist(p, (cx, cz)) for p in pts]
    ch = machine.chassis
    expect = front_axle_radius(math.radians(amax), ch.front_to_hinge, ch.hinge_to_rear)
    assert max(radii) - min(radii) < 0.01 * expect
    assert sum(radii) / len(radii) == pytest.approx(expect, rel=0.03)


def test_position_integrates_on_a_circle(machine: MachineParams, site: Workplace) -> None:
    """A full turn at constant articulation returns to the start point and heading."""
    wl = far(machine, site, pin_height=0.8, bucket_angle_deg=40.0, payload_kg=0.0)
    wl.place(articulation_deg=20.0)
    c = C(throttle=0.3, direction=1, gear_request=1)
    wl.step(c, 8.0)  # steady speed
    x0, z0, th0 = wl.x, wl.z, wl.theta
    d0 = wl.internals()["distance_m"]
    while wl.theta < th0 + 2.0 * math.pi:
        wl.step(c, wl.dt)
    circumference = wl.internals()["distance_m"] - d0
    ch = machine.chassis
    r = front_axle_radius(math.radians(20.0), ch.front_to_hinge, ch.hinge_to_rear)
    assert circumference == pytest.approx(2 * math.pi * r, rel=0.01)
    assert math.dist((wl.x, wl.z), (x0, z0)) < 0.01 * circumference


def test_positive_articulation_turns_theta_up_when_driving_forward(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site)
    wl.place(articulation_deg=15.0)
    th0 = wl.theta
    wl.step(C(throttle=0.3, direction=1), 4.0)
    assert wl.v > 0.0 and wl.theta > th0
    # theta = 180 deg faces +x: forward motion increases x
    assert wl.x > 300.0


def test_steering_rate_depends_on_engine_speed(machine: MachineParams, site: Workplace) -> None:
    rates = []
    for throttle in (0.0, 1.0):
        wl = far(machine, site)
        wl.step(C(throttle=throttle), 3.0)
        wl.step(C(throttle=throttle, steering=1.0), 0.5)
        rates.append(wl.internals()["articulation_rate_degps"])
    assert 0.0 < rates[0] < 0.8 * rates[1]


# ---------------------------------------------------------------- implement


def test_bucket_angle_changes_a_little_while_raising(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site, pin_height=0.6, bucket_angle_deg=40.0, payload_kg=0.0)
    wl.step(C(throttle=1.0), 1.0)
    beta0 = wl.state().bucket_angle_deg
    angles, heights = [], []
    for _ in range(70):
        wl.step(C(throttle=1.0, lift=1.0), 0.1)
        s = wl.state()
        angles.append(s.bucket_angle_deg)
        heights.append(s.bucket_height_m)
    assert heights[-1] > 4.0
    change = max(abs(a - beta0) for a in angles)
    assert 0.5 < change < 10.0


def test_lowering_is_by_gravity_and_takes_no_pump_flow(
    machine: MachineParams, site: Workplace
) -> None:
    wl = far(machine, site, pin_height=4.0, bucket_angle_deg=10.0, payload_kg=0.0)
    wl.step(C(), 1.0)
    h0 = wl.state().bucket_height_m
    wl.step(C(lift=-1.0), 0.5)
    i = wl.internals()
    assert wl.state().bucket_height_m < h0 - 0.3
    assert i["pump_flow_lpm"] < 10.0


def test_axle_loads_shift_with_payload_and_outreach(
    machine: MachineParams, site: Workplace
) -> None:
    def loads(pin: float, payload: float) -> tuple[float, float]:
        wl = far(machine, site, pin_height=pin, bucket_angle_deg=30.0, payload_kg=payload)
        wl.step(C(), 0.01)
        i = wl.internals()
        return i["front_axle_load_n"], i["rear_axle_load_n"]

    f_empty, r_empty = loads(2.2, 0.0)
    f_full, r_full = loads(2.2, 6000.0)
    assert f_full - f_empty > 6000.0 * G  # load ahead of the front axle: more than its weight
    assert r_full < r_empty
    f_low, _ = loads(0.6, 6000.0)
    assert f_full > f_low  # arms level reach further out than arms down


# ---------------------------------------------------------------- environment


def _approach_receiver(machine: MachineParams, site: Workplace, pin_height: float) -> WheelLoader:
    wl = WheelLoader(machine, site)
    # on the approach line x = b, facing the receiver (theta = 90 deg faces -z)
    wl.place(
        x=site.b,
        z=9.0,
        theta_deg=90.0,
        articulation_deg=0.0,
        pin_height=pin_height,
        bucket_angle_deg=40.0,
        payload_kg=0.0,
    )
    return wl


def test_collision_with_the_receiver_is_detected_and_stopped(
    machine: MachineParams, site: Workplace
) -> None:
    wl = _approach_receiver(machine, site, pin_height=1.0)
    min_edge_z = math.inf
    for _ in range(600):
        wl.step(C(throttle=0.5, direction=1, gear_request=1), 0.02)
        min_edge_z = min(min_edge_z, wl.internals()["edge_z_m"])
        if wl.state().collision != "NONE":
            break
    s = wl.state()
    assert s.collision == "RECEIVER"
    assert s.faults["VEHICLE"][0].spn == int(Dtc.RECEIVER_COLLISION)
    # keep pushing: it stays stopped at the side board, never passes through
    wl.step(C(throttle=1.0, direction=1, gear_request=1), 3.0)
    assert wl.v == 0.0 and wl.state().collision == "RECEIVER"
    assert wl.internals()["edge_z_m"] >= -1e-9 and min_edge_z >= -1e-9
    # backing away clears it after the hold time
    wl.step(C(throttle=0.5, direction=-1), 3.0)
    assert wl.state().collision == "NONE" and not wl.state().faults


def test_a_raised_bucket_reaches_over_the_receiver(machine: MachineParams, site: Workplace) -> None:
    wl = _approach_receiver(machine, site, pin_height=4.2)
    for _ in range(600):
        wl.step(C(throttle=0.5, direction=1, gear_request=1), 0.02)
        if wl.state().collision != "NONE":
            break
    i = wl.internals()
    # the body (tyres) stops at the side board, the bucket edge is over the receiver
    assert wl.state().collision == "RECEIVER"
    assert i["edge_z_m"] < -0.5 and i["edge_height_m"] > site.receiver_height


def test_emptying_over_the_receiver_loads_it_elsewhere_spills(
    machine: MachineParams, site: Workplace
) -> None:
    wl = _approach_receiver(machine, site, pin_height=4.2)
    wl.place(payload_kg=6000.0)
    for _ in range(600):
        wl.step(C(throttle=0.5, direction=1, gear_request=1), 0.02)
        if wl.state().collision != "NONE":
            break
    wl.step(C(throttle=1.0, tilt=-1.0), 4.0)
    s = wl.state()
    spilled = wl.internals()["spilled_kg"]
    assert s.bucket_payload_kg < 0.05 * 6000.0
    assert s.receiver_payload_kg > 0.95 * 6000.0 and spilled < 1.0
    assert s.bucket_payload_kg + s.receiver_payload_kg + spilled == pytest.approx(6000.0)
    far_away = far(machine, site, pin_height=4.2, bucket_angle_deg=40.0, payload_kg=6000.0)
    far_away.step(C(throttle=1.0, tilt=-1.0), 4.0)
    assert far_away.state().receiver_payload_kg == 0.0
    assert far_away.internals()["spilled_kg"] > 0.95 * 6000.0


def test_bucket_fills_in_the_pile(machine: MachineParams) -> None:
    site = load_workplace(sets=["start.bucket_full=false"])
    wl = WheelLoader(machine, site)
    wl.place(pin_height=0.6, bucket_angle_deg=3.0)
    assert wl.state().bucket_payload_kg == 0.0
    wl.step(C(throttle=1.0), 1.0)
    wl.step(C(throttle=1.0, direction=1, kickdown=True), 2.0)
    assert wl.internals()["penetration_force_n"] > 0.0
    wl.step(C(throttle=1.0, direction=1, kickdown=True, lift=0.5, tilt=0.6), 4.0)
    s = wl.state()
    capacity = machine.bucket.heaped_capacity * site.pile_density
    assert 0.5 * capacity < s.bucket_payload_kg <= capacity
    assert s.current_gear == 1  # kick-down


def test_driving_the_body_into_the_pile_is_a_collision(
    machine: MachineParams, site: Workplace
) -> None:
    wl = WheelLoader(machine, site)
    wl.place(x=6.0, pin_height=3.5, bucket_angle_deg=40.0, payload_kg=0.0)  # bucket high
    for _ in range(800):
        wl.step(C(throttle=1.0, direction=1, kickdown=True), 0.02)
        if wl.state().collision != "NONE":
            break
    s = wl.state()
    assert s.collision == "PILE"
    assert s.faults["VEHICLE"][0].spn == int(Dtc.MACHINE_IN_PILE)
    # a step that would enter is undone: the machine creeps in by less than one step's
    # travel (a few mm over a few ticks at a 5 ms step), then stands, full throttle or not
    x_hit = s.x_m
    for _ in range(5):
        wl.step(C(throttle=1.0, direction=1, kickdown=True), 0.02)
    at_rest = wl.state()
    assert abs(at_rest.x_m - x_hit) < 0.02
    for _ in range(25):
        wl.step(C(throttle=1.0, direction=1, kickdown=True), 0.02)
        s = wl.state()
        assert s.collision == "PILE"
        assert s.speed_mps == 0.0 and s.x_m == at_rest.x_m


# ---------------------------------------------------------------- numerics


def _run_script(machine: MachineParams, site: Workplace) -> list[dict]:
    wl = WheelLoader(machine, site)
    script = [
        C(throttle=0.6, direction=-1, lift=1.0, tilt=0.3, steering=0.5),
        C(throttle=1.0, direction=-1, lift=1.0, steering=-0.4),
        C(throttle=0.0, brake=0.6, direction=0, lift=0.8),
        C(throttle=1.0, direction=1, lift=0.0, steering=0.2),
        C(throttle=1.0, direction=1, lift=1.0, tilt=-1.0),
    ]
    out = []
    for c in script:
        for _ in range(50):
            wl.step(c, 0.02)
        out.append({"state": asdict(wl.state()), "internals": wl.internals()})
    return out


def test_two_runs_are_bit_identical(machine: MachineParams, site: Workplace) -> None:
    a = _run_script(machine, site)
    b = _run_script(machine, site)
    assert a == b
    assert a[-1]["state"]["x_m"] != a[0]["state"]["x_m"]  # and something happened


def test_time_advances_in_whole_steps(machine: MachineParams, site: Workplace) -> None:
    wl = WheelLoader(machine, site)
    for _ in range(50):
        wl.step(C(), 0.02)
    assert wl.time_s == pytest.approx(1.0, abs=1e-12)
    assert wl.dt == machine.numerics.dt


def test_state_reports_engine_and_transmission(machine: MachineParams, site: Workplace) -> None:
    wl = far(machine, site)
    wl.step(C(throttle=1.0, direction=1, brake=1.0), 3.0)
    s = wl.state()
    assert 1500.0 < s.engine_speed_rpm < machine.engine.high_idle
    assert s.selected_gear == 2 and s.current_gear == 2  # automatic starts in 2nd
    assert s.gear_ratio == machine.transmission.forward_ratios[1]
    assert s.brake_pressed and 0.0 < s.engine_torque_pct <= 125.0
    assert s.fuel_rate_lph > 5.0
