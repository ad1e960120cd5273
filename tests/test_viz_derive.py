"""Derived quantities (loaderbus.viz.derive) on a synthetic but physically coherent V-cycle.

The synthetic log follows the paper's theoretical path for a = b = 10 m (paper-notes,
checked values of Eq. 5-7: r_a = r_b = 24.1421 m, alpha = 45 deg, cusp at (17.07, 17.07)):
reverse along arc a from (0, a), cusp, forward along arc b to the receiver. Raw enum values
are looked up by name in the DBC's value tables, the sample period is the lock-step tick and
the slower messages are sampled at their DBC cycle times. Other viz tests import
:func:`synthetic_log` from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

import dbc
from dbc import contract
from loaderbus import analysis
from loaderbus.viz import derive

A = B = 10.0
R = 24.1421  # r_a = r_b for a = b = 10 (paper-notes, Eq. 5-7)
ALPHA = math.radians(45.0)
DB = contract.load_database()
T = contract.tick_period_s(DB)  # s, the lock-step tick: one sample of the fast frames each


def raw(message: str, signal: str, name: str) -> int:
    """The raw value of a DBC value name (``VAL_``)."""
    return analysis.raw_of(DB, message, signal, name)


def phase_raw(name: str) -> int:
    return raw("OPERATOR_STATUS", "Phase", name)


def every(message: str) -> int:
    """A message's cycle time in ticks (DBC)."""
    cycle_ms = DB.get_message_by_name(message).cycle_time
    assert cycle_ms is not None
    return round(cycle_ms / 1000.0 / T)


P0, P1A, P2, P3, P4, P5, P5A, P6, P7 = (
    phase_raw(n)
    for n in (
        "P0_INITIALISATION",
        "P1A_TILT_BACK",
        "P2_LEAVING_BANK",
        "P3_RETARDATION",
        "P4_REVERSING",
        "P5_TOWARDS_RECEIVER",
        "P5A_LIFT_AT_RECEIVER",
        "P6_BUCKET_EMPTYING",
        "P7_LEAVING_RECEIVER",
    )
)
V_MAX = 2.5  # m/s
Z_STOP = 3.0  # m, front axle stops this far from the receiver line


@dataclass
class Series:
    t_s: np.ndarray
    signals: dict[str, np.ndarray]


@dataclass
class Log:
    dbc_text: str
    config: dict[str, Any]
    messages: dict[str, Series] = field(default_factory=dict)


def _travel(length: float, duration: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s(t) = L (1 - cos(pi t / D)) / 2 and its speed: starts and ends at rest."""
    s = length * (1 - np.cos(math.pi * t / duration)) / 2
    v = length * math.pi / (2 * duration) * np.sin(math.pi * t / duration)
    return s, v


def synthetic_log(a: float = A, start_height: float = 1.0, t_emptying: float = 3.0) -> Log:
    """One V-cycle on the theoretical path: phases 0, 1a, 2, 3, 4, 5, 6, 7."""
    r = R * a / A
    l_a = r * ALPHA  # arc a length
    psi_stop = math.asin(Z_STOP / r)
    l_b = r * (ALPHA - psi_stop)  # arc b from the cusp to z = Z_STOP
    d_a = l_a / (V_MAX * 2 / math.pi)  # durations such that the peak speed is V_MAX
    d_b = l_b / (V_MAX * 2 / math.pi)
    t0, t1 = 3.0, 4.0  # end of phase 0 and of phase 1a
    t2 = t1 + d_a  # cusp
    t_cusp_end = t2 + 0.5  # standing at the cusp (phase 4)
    t3 = t_cusp_end + d_b  # arrival
    t4 = t3 + t_emptying
    t_end = t4 + 2.0
    t = np.round(np.arange(0.0, t_end, T), 9)
    n = t.size
    x = np.full(n, 2.6)
    z = np.full(n, a)
    theta = np.zeros(n)
    v = np.zeros(n)
    art = np.zeros(n)
    phase = np.full(n, P0, dtype=np.int64)
    phase[t >= t0] = P1A
    rev = (t >= t1) & (t < t2)
    s, sp = _travel(l_a, d_a, t[rev] - t1)
    phi = s / r
    x[rev], z[rev], theta[rev] = r * np.sin(phi), a + r - r * np.cos(phi), np.degrees(phi)
    v[rev] = -sp
    art[rev] = -30.0
    phase[rev] = P2
    phase[rev & (t >= t2 - 1.5)] = P3
    cx, cz, cth = r * math.sin(ALPHA), a + r - r * math.cos(ALPHA), 45.0
    cusp = (t >= t2) & (t < t_cusp_end)
    x[cusp], z[cusp], theta[cusp] = cx, cz, cth
    phase[cusp] = P4
    fwd = (t >= t_cusp_end) & (t < t3)
    s, sp = _travel(l_b, d_b, t[fwd] - t_cusp_end)
    psi = ALPHA - s / r
    x[fwd], z[fwd], theta[fwd] = a + r - r * np.cos(psi), r * np.sin(psi), 90.0 - np.degrees(psi)
    v[fwd] = sp
    art[fwd] = 30.0
    phase[fwd] = P5
    stop = t >= t3
    x[stop], z[stop], theta[stop] = (
        a + r - r * math.cos(psi_stop),
        Z_STOP,
        90.0 - math.degrees(psi_stop),
    )
    phase[(t >= t3) & (t < t4)] = P6
    phase[t >= t4] = P7
    # bucket: lifted at rest in phase 0 (the harmony diagram's vertical line), then
    # linearly in travelled distance from start_height to 4.0 m at the receiver
    dist = derive.travelled_distance(t, v)
    d_arr = dist[np.searchsorted(t, t3)]
    height = np.where(t < t0, 0.3 + (start_height - 0.3) * t / t0, start_height)
    moving = t >= t1
    height[moving] = start_height + (4.0 - start_height) * np.clip(dist[moving] / d_arr, 0, 1)
    angle = np.where(t < t0, 0.0, np.where(t < t1, 45.0 * (t - t0) / (t1 - t0), 45.0))
    emptying = (t >= t3) & (t < t4)
    angle[emptying] = 45.0 - 90.0 * (t[emptying] - t3) / t_emptying
    angle[t >= t4] = -45.0
    payload = np.where(t < t3, 9000.0, np.where(t < t4, 9000.0 * (1 - (t - t3) / t_emptying), 0.0))
    payload = np.clip(payload, 0.0, 9000.0)
    # controls, enums as the DBC's raw values of their names
    c = "MACHINE_CONTROLS"
    direction = np.full(n, raw(c, "Direction", "NEUTRAL"))
    direction[np.isin(phase, [P2, P3])] = raw(c, "Direction", "REVERSE")
    direction[np.isin(phase, [P4, P5, P6, P7])] = raw(c, "Direction", "FORWARD")
    throttle = np.where(np.isin(phase, [P2, P5, P6]), 100.0, 0.0)
    brake = np.where(phase == P3, 80.0, 0.0)
    steering = np.where(phase == P2, -100.0, np.where(phase == P5, 60.0, 0.0))
    lift = np.where(np.isin(phase, [P0, P2, P3, P4, P5]), 100.0, 0.0)  # + raise
    tilt = np.where(phase == P1A, 100.0, np.where(phase == P6, -100.0, 0.0))  # + roll back
    engine = np.where(throttle > 0, 1800.0, 800.0)
    slow = np.arange(0, n, every("LFE1"))
    assert every("PAYLOAD") == every("LFE1")
    t_dm = t[:: every("DM1_ENGINE")]

    def status(on: np.ndarray, message: str, signal: str, yes: str, no: str) -> np.ndarray:
        return np.where(on, raw(message, signal, yes), raw(message, signal, no))

    side = ("ON_NEGATIVE_SIDE", "NOT_ON_NEGATIVE_SIDE")
    positive = ("ON_POSITIVE_SIDE", "NOT_ON_POSITIVE_SIDE")
    neutral = ("IN_NEUTRAL", "NOT_IN_NEUTRAL")
    msgs = {
        "VEHICLE_POSE": Series(t, {"PositionX": x, "PositionZ": z, "Orientation": theta}),
        "VEHICLE_MOTION": Series(
            t, {"Speed": v, "ArticulationAngle": art, "Collision": np.zeros(n, dtype=np.int64)}
        ),
        "IMPLEMENT_STATE": Series(t, {"BucketHeight": height, "BucketAngle": angle}),
        "EEC1": Series(t, {"EngineSpeed": engine}),
        "LFE1": Series(t[slow], {"EngineFuelRate": 10.0 + 0.02 * engine[slow]}),
        "PAYLOAD": Series(t[slow], {"BucketPayload": payload[slow]}),
        "MACHINE_CONTROLS": Series(
            t,
            {
                "ThrottleRequest": throttle,
                "ServiceBrake": brake,
                "SteeringLever": steering,
                "Direction": direction,
                "GearRequest": np.full(n, raw(c, "GearRequest", "AUTO")),
                "KickDown": status(phase == P1A, c, "KickDown", "ON", "OFF"),  # tilting back
            },
        ),
        "BJM1": Series(
            t,
            {
                # BJM1: Y back (its negative side) raises; X left (negative) rolls back
                "Y_AxisPosition": np.abs(lift),
                "Y_AxisBackStatus": status(lift > 0, "BJM1", "Y_AxisBackStatus", *side),
                "Y_AxisForwardStatus": status(lift < 0, "BJM1", "Y_AxisForwardStatus", *positive),
                "Y_AxisNeutralStatus": status(lift == 0, "BJM1", "Y_AxisNeutralStatus", *neutral),
                "X_AxisPosition": np.abs(tilt),
                "X_AxisLeftStatus": status(tilt > 0, "BJM1", "X_AxisLeftStatus", *side),
                "X_AxisRightStatus": status(tilt < 0, "BJM1", "X_AxisRightStatus", *positive),
                "X_AxisNeutralStatus": status(tilt == 0, "BJM1", "X_AxisNeutralStatus", *neutral),
            },
        ),
        "OPERATOR_STATUS": Series(t, {"Phase": phase, "CycleCount": (t >= t4).astype(np.int64)}),
        "DM1_ENGINE": Series(
            t_dm,
            {
                "AmberWarningLampStatus": np.zeros(t_dm.size, dtype=np.int64),
                "DTC1_SPN_Low": np.zeros(t_dm.size, dtype=np.int64),
                "DTC1_SPN_High": np.zeros(t_dm.size, dtype=np.int64),
                "DTC1_FMI": np.zeros(t_dm.size, dtype=np.int64),
            },
        ),
    }
    # one DM1 fault on the engine from t = 10 s: SPN 110 (coolant temperature), FMI 16
    dm1 = msgs["DM1_ENGINE"].signals
    on = msgs["DM1_ENGINE"].t_s >= 10.0
    dm1["AmberWarningLampStatus"][on] = raw("DM1_ENGINE", "AmberWarningLampStatus", "ON")
    dm1["DTC1_SPN_Low"][on] = 110
    dm1["DTC1_FMI"][on] = 16
    config = {"plant": {}, "operator": {}, "workplace": {"layout": {"a": a, "b": B}}}
    return Log(dbc.dbc_text(), config, msgs)


def test_travelled_distance_is_integral_of_absolute_speed() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    v = np.where(t < 5.0, -2.0, 3.0)  # 5 s reversing at 2 m/s, then 5 s forward at 3 m/s
    d = derive.travelled_distance(t, v)
    assert d[0] == 0.0
    assert np.all(np.diff(d) >= 0.0)
    assert d[-1] == pytest.approx(10.0 + 15.0, abs=0.01)


def test_reversing_points_find_the_cusp_and_ignore_standstill_jitter() -> None:
    t = np.arange(0.0, 10.0, 0.02)
    v = -np.sin(math.pi * t / 5.0)  # reverse 0..5 s, forward 5..10 s
    v[(t > 1.0) & (t < 1.2)] = 0.01  # tiny jitter around standstill is no reversal
    pts = derive.reversing_points(t, v)
    assert len(pts) == 1
    assert pts[0].to_forward
    assert pts[0].t_s == pytest.approx(5.0, abs=0.03)


def test_phase_spans_carry_the_dbc_names() -> None:
    t = np.arange(6) * 1.0
    values = np.array([P0, P0, P1A, P2, P2, P5A])
    spans = derive.phase_spans(t, values)
    assert [(s.raw, s.start_s, s.end_s) for s in spans] == [
        (P0, 0.0, 2.0),
        (P1A, 2.0, 3.0),
        (P2, 3.0, 5.0),
        (P5A, 5.0, 5.0),
    ]
    assert [s.name for s in spans] == [
        "P0_INITIALISATION",
        "P1A_TILT_BACK",
        "P2_LEAVING_BANK",
        "P5A_LIFT_AT_RECEIVER",
    ]
    assert [s.label for s in spans] == ["0", "1a", "2", "5a"]


def test_hold_is_zero_order_and_nan_before_first_sample() -> None:
    out = derive.hold(np.array([1.0, 2.0]), np.array([10.0, 20.0]), np.array([0.5, 1.0, 1.5, 3.0]))
    assert np.isnan(out[0])
    assert list(out[1:]) == [10.0, 10.0, 20.0]


def test_cycle_series_of_a_v_cycle() -> None:
    log = synthetic_log()
    cs = derive.cycle_series(log)
    assert len(cs) == log.messages["VEHICLE_POSE"].t_s.size
    # the cusp of the a = b = 10 path lies at (17.07, 17.07) (paper-notes, Eq. 8-11 row 1)
    (rp,) = cs.reversing()
    assert rp.to_forward
    assert cs.x[rp.index] == pytest.approx(17.0711, abs=0.05)
    assert cs.z[rp.index] == pytest.approx(17.0711, abs=0.05)
    # travelled distance = both arcs: r * 45 deg + r * (45 deg - asin(3 / r))
    expected = R * ALPHA + R * (ALPHA - math.asin(Z_STOP / R))
    assert cs.distance[-1] == pytest.approx(expected, rel=0.01)
    # signed controls: lift raises while reversing, tilt dumps while emptying
    assert np.all(cs.lift[cs.phase_raw == P2] == 100.0)
    assert np.all(cs.tilt[cs.phase_raw == P6] == -100.0)
    assert np.all(cs.tilt[cs.phase_raw == P1A] == 100.0)
    assert np.all(cs.direction[cs.phase_raw == P2] == -1.0)
    assert np.all(cs.direction[cs.phase_raw == P5] == 1.0)
    # slower messages are held between their samples
    assert not np.any(np.isnan(cs.fuel_rate))
    assert [s.raw for s in cs.spans()] == [P0, P1A, P2, P3, P4, P5, P6, P7]


def test_frame_outlines_follow_heading_and_articulation() -> None:
    geo = derive.DEFAULT_FRAME
    straight = derive.frame_outlines(10.0, 5.0, 90.0, 0.0, geo)  # facing -z
    front, rear = straight["front"], straight["rear"]
    # facing -z: the front frame reaches to lower z than the rear frame, both centred on x
    assert front[:, 1].min() < rear[:, 1].min()
    assert rear[:, 1].max() == pytest.approx(
        5.0 + geo.hinge_to_front_axle + geo.hinge_to_rear_axle + geo.rear_overhang
    )
    assert np.mean(front[:-1, 0]) == pytest.approx(10.0)
    bent = derive.frame_outlines(10.0, 5.0, 90.0, 30.0, geo)
    # the front frame's pose is unchanged; the rear frame swings about the hinge
    np.testing.assert_allclose(bent["front"], front)
    hinge = np.array([10.0, 5.0 + geo.hinge_to_front_axle])
    rear_centre = np.mean(bent["rear"][:-1], axis=0) - hinge
    assert math.degrees(math.atan2(rear_centre[1], rear_centre[0])) == pytest.approx(90.0 - 30.0)


def test_frame_geometry_from_plant_config_or_stated_default() -> None:
    assert derive.frame_geometry({}) is derive.DEFAULT_FRAME
    from plant_ecu.params import load_machine

    machine = load_machine()
    geo = derive.frame_geometry(machine)
    assert geo.hinge_to_front_axle == machine["chassis"]["front_to_hinge"]
    assert geo.width == machine["chassis"]["width"]
    assert geo.bucket_width == machine["bucket"]["width"]
    assert geo.front_overhang == derive.DEFAULT_FRAME.front_overhang  # not in the plant config
    assert "plant config" in geo.source


def _fill(message: Any, given: dict[str, float]) -> dict[str, float | int]:
    """Every data signal of ``message``: the given ones, else 0 (or the range's low end)."""
    out: dict[str, float | int] = {}
    for sig in message.signals:
        if sig.name in ("Checksum", "Counter"):
            continue
        if sig.name in given:
            out[sig.name] = given[sig.name]
        elif sig.choices:
            out[sig.name] = min(int(c) for c in sig.choices)
        else:
            lo = 0.0 if sig.minimum is None else float(sig.minimum)
            hi = 0.0 if sig.maximum is None else float(sig.maximum)
            out[sig.name] = min(max(0.0, lo), hi)
    return out


def write_synthetic_mcap(path: Any, log: Log | None = None, gap_at_tick: int | None = None) -> Log:
    """Pack ``log`` (default :func:`synthetic_log`) into real frames in lock-step bus order
    (machine frames of tick k, SIM_TICK(k), operator frames, SIM_TICK_ACK(k)) and log them
    with the project's MCAP writer; ``gap_at_tick``: the logger lost the bus for 0.5 s of
    wall time before that tick. Returns the synthetic log."""
    from bus.codec import Packer
    from bus.mcaplog.writer import McapLogWriter
    from bus.schedule import Schedule
    from dbc import contract

    log = log or synthetic_log()
    db = contract.load_database()
    follower = set(db.get_message_by_name(contract.SIM_TICK_ACK).senders)
    machine_nodes = sorted({s for m in db.messages for s in m.senders} - follower)
    machine, ops = Schedule(nodes=machine_nodes), Schedule(nodes=sorted(follower))
    plant, operator = Packer(), Packer()
    t_pose = log.messages["VEHICLE_POSE"].t_s
    writer = McapLogWriter(path, config=log.config, background_flush=False)
    stamp = 1_800_000_000.0

    def send(msg: Any) -> None:
        nonlocal stamp
        stamp += 1e-4
        msg.timestamp = stamp
        writer(msg)

    def values(name: str, t_s: float) -> dict[str, float | int]:
        series = log.messages.get(name)
        given: dict[str, float] = {}
        if series is not None:
            i = int(np.searchsorted(series.t_s, t_s + 1e-9)) - 1
            given = {k: float(v[max(i, 0)]) for k, v in series.signals.items()}
        return _fill(db.get_message_by_name(name), given)

    try:
        for k, t_s in enumerate(t_pose):
            if k == gap_at_tick:
                writer.add_event("lost", stamp + 1e-5, "synthetic")
                stamp += 0.5
                writer.add_event("restored", stamp, "synthetic")
            for name in machine.due(k):
                send(plant.pack(name, values(name, float(t_s))))
            send(plant.pack(contract.SIM_TICK, {"TickNumber": k, "SimTime": float(t_s)}))
            for name in ops.due(k):
                send(operator.pack(name, values(name, float(t_s))))
            send(operator.pack(contract.SIM_TICK_ACK, {"TickNumber": k}))
    finally:
        writer.stop()
    return log


def test_synthetic_log_survives_the_mcap_round_trip(tmp_path: Any) -> None:
    from bus.mcaplog.reader import load_log

    log = write_synthetic_mcap(tmp_path / "v.mcap")
    decoded = load_log(tmp_path / "v.mcap")
    ours, theirs = derive.cycle_series(log), derive.cycle_series(decoded)
    np.testing.assert_allclose(theirs.t, ours.t, atol=1e-9)
    np.testing.assert_allclose(theirs.x, ours.x, atol=0.011)  # PositionX step 0.02 m
    np.testing.assert_allclose(theirs.lift, ours.lift, atol=0.051)
    assert [s.raw for s in theirs.spans()] == [s.raw for s in ours.spans()]
