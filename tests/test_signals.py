"""Mapping of Controls / MachineState / OperatorStatus onto DBC messages, round-tripped
through the real Packer and Parser (quantisation within half a resolution step)."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.codec import Packer, Parser, message_codecs
from dbc import contract, diagnostics
from dbc.diagnostics import Dtc, Fault
from dbc.signals import (
    controls_from_values,
    controls_to_messages,
    machine_nodes,
    state_from_values,
    state_to_messages,
    status_from_values,
    status_to_messages,
    wrap_degrees,
)
from dbc.vectors import Controls, MachineState, OperatorStatus

DB = contract.load_database()
CODECS = message_codecs(DB)


def resolution(message: str, signal: str) -> float:
    return CODECS[message].signals[CODECS[message].index[signal]].resolution()


def through_bus(messages: dict[str, dict[str, Any]]) -> Parser:
    """Pack every message, feed the frames to a parser, check nothing was clipped."""
    packer, parser = Packer(DB), Parser(DB)
    for name, values in messages.items():
        assert parser.update(0, packer.pack(name, values)) == name
    assert packer.stats.total["out_of_range"] == 0, packer.stats.messages
    assert parser.stats.total["accepted"] == len(messages)
    return parser


lever = st.floats(-1.0, 1.0, allow_nan=False)
pedal = st.floats(0.0, 1.0, allow_nan=False)
controls = st.builds(
    Controls,
    throttle=pedal,
    brake=pedal,
    steering=lever,
    direction=st.sampled_from([-1, 0, 1]),
    gear_request=st.integers(0, 4),
    kickdown=st.booleans(),
    lift=lever,
    tilt=lever,
)


@settings(max_examples=150, deadline=None)
@given(controls)
def test_controls_round_trip(c: Controls) -> None:
    parser = through_bus(controls_to_messages(c))
    got = controls_from_values(parser.values)
    half = 0.5 / 100.0  # one step in %, as a fraction of the lever, halved
    assert (
        abs(got.throttle - c.throttle)
        <= resolution("MACHINE_CONTROLS", "ThrottleRequest") * half + 1e-12
    )
    assert abs(got.brake - c.brake) <= resolution("MACHINE_CONTROLS", "ServiceBrake") * half + 1e-12
    assert (
        abs(got.steering - c.steering)
        <= resolution("MACHINE_CONTROLS", "SteeringLever") * half + 1e-12
    )
    assert abs(got.lift - c.lift) <= resolution("BJM1", "Y_AxisPosition") * half + 1e-12
    assert abs(got.tilt - c.tilt) <= resolution("BJM1", "X_AxisPosition") * half + 1e-12
    assert (got.direction, got.gear_request, got.kickdown) == (
        c.direction,
        c.gear_request,
        c.kickdown,
    )


@pytest.mark.parametrize(
    ("lift", "neutral", "back", "forward"),
    [
        (0.6, "NOT_IN_NEUTRAL", "ON_NEGATIVE_SIDE", "NOT_ON_POSITIVE_SIDE"),  # raise = back
        (-0.3, "NOT_IN_NEUTRAL", "NOT_ON_NEGATIVE_SIDE", "ON_POSITIVE_SIDE"),  # lower = fwd
        (0.0, "IN_NEUTRAL", "NOT_ON_NEGATIVE_SIDE", "NOT_ON_POSITIVE_SIDE"),
    ],
)
def test_bjm1_lift_is_y_axis(lift: float, neutral: str, back: str, forward: str) -> None:
    y = controls_to_messages(Controls(lift=lift))["BJM1"]
    assert (y["Y_AxisNeutralStatus"], y["Y_AxisBackStatus"], y["Y_AxisForwardStatus"]) == (
        neutral,
        back,
        forward,
    )
    assert y["Y_AxisPosition"] == pytest.approx(abs(lift) * 100)
    assert y["X_AxisNeutralStatus"] == "IN_NEUTRAL"


@pytest.mark.parametrize(
    ("tilt", "left", "right"),
    [
        (0.8, "ON_NEGATIVE_SIDE", "NOT_ON_POSITIVE_SIDE"),  # roll back = left
        (-1.0, "NOT_ON_NEGATIVE_SIDE", "ON_POSITIVE_SIDE"),  # dump = right
    ],
)
def test_bjm1_tilt_is_x_axis(tilt: float, left: str, right: str) -> None:
    x = controls_to_messages(Controls(tilt=tilt))["BJM1"]
    assert (x["X_AxisLeftStatus"], x["X_AxisRightStatus"]) == (left, right)
    assert x["X_AxisNeutralStatus"] == "NOT_IN_NEUTRAL"
    assert x["X_AxisPosition"] == pytest.approx(abs(tilt) * 100)


def test_implausible_joystick_reads_as_neutral() -> None:
    bjm = controls_to_messages(Controls(lift=0.5))["BJM1"]
    bjm["Y_AxisForwardStatus"] = "ON_POSITIVE_SIDE"  # both sides at once: error
    msgs = {"MACHINE_CONTROLS": controls_to_messages(Controls())["MACHINE_CONTROLS"], "BJM1": bjm}
    assert controls_from_values(through_bus(msgs).values).lift == 0.0


def test_unavailable_direction_and_gear_are_neutral_and_auto() -> None:
    msgs = controls_to_messages(Controls(direction=1, gear_request=2))
    msgs["MACHINE_CONTROLS"].update(Direction="NOT_AVAILABLE", GearRequest="NOT_AVAILABLE")
    got = controls_from_values(through_bus(msgs).values)
    assert (got.direction, got.gear_request) == (0, 0)


def in_range(message: str, signal: str, margin: float = 0.0) -> st.SearchStrategy[float]:
    sc = CODECS[message].signals[CODECS[message].index[signal]]
    assert sc.minimum is not None and sc.maximum is not None
    return st.floats(sc.minimum + margin, sc.maximum - margin, allow_nan=False)


states = st.builds(
    MachineState,
    x_m=in_range("VEHICLE_POSE", "PositionX"),
    z_m=in_range("VEHICLE_POSE", "PositionZ"),
    theta_deg=st.floats(-720.0, 720.0, allow_nan=False),
    speed_mps=in_range("VEHICLE_MOTION", "Speed"),
    articulation_deg=in_range("VEHICLE_MOTION", "ArticulationAngle"),
    collision=st.sampled_from(["NONE", "RECEIVER", "PILE"]),
    bucket_height_m=in_range("IMPLEMENT_STATE", "BucketHeight"),
    bucket_angle_deg=in_range("IMPLEMENT_STATE", "BucketAngle"),
    lift_pressure_bar=in_range("IMPLEMENT_STATE", "LiftCylinderPressure"),
    tilt_pressure_bar=in_range("IMPLEMENT_STATE", "TiltCylinderPressure"),
    bucket_payload_kg=in_range("PAYLOAD", "BucketPayload"),
    receiver_payload_kg=in_range("PAYLOAD", "ReceiverPayload"),
    engine_speed_rpm=st.floats(0.0, 2500.0, allow_nan=False),
    engine_torque_pct=in_range("EEC1", "ActualEnginePercentTorque"),
    demand_torque_pct=in_range("EEC1", "DriversDemandEnginePercentTorque"),
    fuel_rate_lph=st.floats(0.0, 120.0, allow_nan=False),
    selected_gear=st.integers(-4, 4),
    current_gear=st.integers(-4, 4),
    gear_ratio=st.floats(0.0, 20.0, allow_nan=False),
    brake_pressed=st.booleans(),
)

FIELDS = [
    ("x_m", "VEHICLE_POSE", "PositionX"),
    ("z_m", "VEHICLE_POSE", "PositionZ"),
    ("speed_mps", "VEHICLE_MOTION", "Speed"),
    ("articulation_deg", "VEHICLE_MOTION", "ArticulationAngle"),
    ("bucket_height_m", "IMPLEMENT_STATE", "BucketHeight"),
    ("bucket_angle_deg", "IMPLEMENT_STATE", "BucketAngle"),
    ("lift_pressure_bar", "IMPLEMENT_STATE", "LiftCylinderPressure"),
    ("tilt_pressure_bar", "IMPLEMENT_STATE", "TiltCylinderPressure"),
    ("bucket_payload_kg", "PAYLOAD", "BucketPayload"),
    ("receiver_payload_kg", "PAYLOAD", "ReceiverPayload"),
    ("engine_speed_rpm", "EEC1", "EngineSpeed"),
    ("engine_torque_pct", "EEC1", "ActualEnginePercentTorque"),
    ("demand_torque_pct", "EEC1", "DriversDemandEnginePercentTorque"),
    ("fuel_rate_lph", "LFE1", "EngineFuelRate"),
    ("gear_ratio", "ETC2", "TransmissionActualGearRatio"),
]


@settings(max_examples=150, deadline=None)
@given(states)
def test_state_round_trip(s: MachineState) -> None:
    msgs = state_to_messages(s, 1.0)
    parser = through_bus(msgs)
    got = state_from_values(parser.values)
    for attr, message, signal in FIELDS:
        tol = resolution(message, signal) / 2 + 1e-9
        assert abs(getattr(got, attr) - getattr(s, attr)) <= tol, attr
    # heading comes back wrapped into [-180, 180); compare on the circle
    d = wrap_degrees(got.theta_deg - s.theta_deg)
    assert abs(d) <= resolution("VEHICLE_POSE", "Orientation") / 2 + 1e-9
    assert -180.0 <= got.theta_deg <= 180.0
    assert (got.collision, got.brake_pressed) == (s.collision, s.brake_pressed)
    assert (got.selected_gear, got.current_gear) == (s.selected_gear, s.current_gear)
    # J1939 CCVS1 carries the unsigned wheel-based speed in km/h
    kmh = parser.values("CCVS1")["WheelBasedVehicleSpeed"]
    assert abs(kmh - abs(s.speed_mps) * 3.6) <= resolution("CCVS1", "WheelBasedVehicleSpeed") / 2
    assert got.faults == {}


def test_state_messages_are_exactly_the_machine_nodes_messages() -> None:
    sent = {m.name for m in contract.messages_sent_by(*machine_nodes()) if contract.is_cyclic(m)}
    assert set(state_to_messages(MachineState(), 0.0)) == sent
    assert contract.SIM_TICK not in sent


def test_eec1_percent_torque_uses_j1939_offset() -> None:
    s = MachineState(engine_torque_pct=-20.0, demand_torque_pct=87.0, engine_speed_rpm=1500.0)
    packer = Packer(DB)
    frame = packer.pack("EEC1", state_to_messages(s, 0.0)["EEC1"])
    assert frame.data[1] == 87 + 125 and frame.data[2] == -20 + 125  # 1 %/bit, -125 % offset
    assert int.from_bytes(frame.data[3:5], "little") == 1500 * 8  # 0.125 rpm/bit


def test_dm1_carries_first_fault_per_node() -> None:
    first = Dtc.CONTROLS_LOST.fault(occurrences=3)
    s = MachineState(faults={"VEHICLE": [first, Dtc.RECEIVER_COLLISION.fault()]})
    msgs = state_to_messages(s, 0.0)
    assert msgs["DM1_VEHICLE"]["AmberWarningLampStatus"] == "ON"
    for node in ("ENGINE", "TRANSMISSION", "IMPLEMENT"):
        dm1 = msgs[f"DM1_{node}"]
        assert (dm1["DTC1_SPN_Low"], dm1["DTC1_SPN_High"], dm1["DTC1_FMI"]) == (0, 0, 0)
        assert dm1["AmberWarningLampStatus"] == "OFF"
    got = state_from_values(through_bus(msgs).values)
    assert got.faults == {"VEHICLE": [first]}
    assert got.faults["VEHICLE"][0].spn == 520192
    assert got.faults["VEHICLE"][0].fmi == diagnostics.fmi_number("ABNORMAL_UPDATE_RATE") == 9


def test_dm1_spn_split_uses_the_high_bits() -> None:
    s = MachineState(faults={"ENGINE": [Fault(spn=Dtc.MACHINE_IN_PILE, fmi=31)]})
    dm1 = state_to_messages(s, 0.0)["DM1_ENGINE"]
    assert dm1["DTC1_SPN_Low"] + 65536 * dm1["DTC1_SPN_High"] == 520195
    assert dm1["DTC1_SPN_High"] == 7


@settings(max_examples=50, deadline=None)
@given(
    phase=st.sampled_from(
        sorted(
            str(v)
            for v in DB.get_message_by_name("OPERATOR_STATUS")
            .get_signal_by_name("Phase")
            .choices.values()
        )  # type: ignore[union-attr]
    ),
    cycles=st.integers(0, 65535),
    lost=st.booleans(),
)
def test_status_round_trip(phase: str, cycles: int, lost: bool) -> None:
    faults = [Dtc.MACHINE_STATE_LOST.fault(2)] if lost else []
    parser = through_bus(status_to_messages(OperatorStatus(phase, cycles), faults))
    status, got_faults = status_from_values(parser.values)
    assert status == OperatorStatus(phase, cycles)
    assert got_faults == faults


def test_diagnostic_spns_are_proprietary_and_fmis_in_the_dbc() -> None:
    assert len({int(d) for d in Dtc}) == len(Dtc)
    for dtc in Dtc:
        assert diagnostics.is_proprietary(dtc)
        assert diagnostics.fmi_name(dtc.fmi) == dtc.fmi_name
        assert diagnostics.join_spn(*diagnostics.split_spn(dtc)) == dtc
        # reported by a node that has a DM1 message in the DBC, and sends it
        dm1 = DB.get_message_by_name(diagnostics.dm1_message_of(dtc.node))
        assert dm1.senders == [dtc.node]
    assert diagnostics.describe(0) == "no active fault"
    assert diagnostics.dtc_of(520192) is Dtc.CONTROLS_LOST
    assert diagnostics.dtc_of(190) is None
    with pytest.raises(ValueError):
        diagnostics.split_spn(1 << 19)
    with pytest.raises(ValueError):
        diagnostics.fmi_number("NO_SUCH_FMI")


def test_the_table_carries_every_field_once() -> None:
    """ONE declared table: every vector field has exactly one signal it is read back from,
    and every signal of the carrying messages (but E2E's) is written from the table."""
    import dataclasses as dc

    from dbc import signals as sig
    from dbc import vectors

    tables = {
        vectors.Controls: sig.CONTROLS,
        vectors.MachineState: sig.STATE,
        vectors.OperatorStatus: sig.STATUS,
    }
    for cls, table in tables.items():
        primary = [c.field for c in table if getattr(c, "primary", True)]
        fields = [f.name for f in dc.fields(cls) if f.name != "faults"]
        assert sorted(primary) == sorted(fields), cls.__name__
    db = contract.load_database()
    written = {
        **sig.controls_to_messages(vectors.Controls()),
        **sig.state_to_messages(vectors.MachineState()),
        **sig.status_to_messages(vectors.OperatorStatus(), []),
    }
    for name, values in written.items():
        expected = {s.name for s in db.get_message_by_name(name).signals} - {"Checksum", "Counter"}
        assert set(values) == expected, name
