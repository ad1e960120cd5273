"""The vectors both ECUs work in, in engineering units: controls, machine state, status.

Plant side: :class:`Controls` in, :class:`MachineState` out. Operator side:
:class:`MachineState` in (what a human perceives or a real machine reports),
:class:`Controls` and :class:`OperatorStatus` out. Which DBC signal carries each field is
declared once, in :mod:`dbc.signals`.

Sign conventions (see the DBC comments):
- ``steering`` > 0 articulates the front frame counter-clockwise seen from above, so that
  theta increases when driving forward;
- ``lift`` > 0 raises the lift arms (BJM1 Y axis back), < 0 lowers them;
- ``tilt`` > 0 rolls the bucket back / curls (BJM1 X axis left), < 0 dumps;
- ``direction``: +1 forward, 0 neutral, -1 reverse; ``speed_mps`` < 0 when reversing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.diagnostics import Fault


@dataclass
class Controls:
    """What the operator's hands and feet command (MACHINE_CONTROLS and BJM1)."""

    throttle: float = 0.0  # 0..1 accelerator pedal, 0 = low idle, 1 = high idle
    brake: float = 0.0  # 0..1 service brake pedal
    steering: float = 0.0  # -1..1 steering lever (flow command), + = counter-clockwise
    direction: int = 0  # -1 reverse, 0 neutral, +1 forward
    gear_request: int = 0  # 0 = automatic, 1..4 = highest gear held
    kickdown: bool = False
    lift: float = 0.0  # -1..1 lift lever, + = raise
    tilt: float = 0.0  # -1..1 tilt lever, + = roll back (curl), - = dump


@dataclass
class MachineState:
    """What the machine reports on the bus (its state frames), in engineering units."""

    x_m: float = 0.0  # front axle centre, paper frame
    z_m: float = 0.0
    theta_deg: float = 0.0  # front frame heading, 0 = facing the bank (-x), +90 = facing -z
    speed_mps: float = 0.0  # signed, + forward
    articulation_deg: float = 0.0  # + = counter-clockwise
    collision: str = "NONE"  # "NONE" | "RECEIVER" | "PILE"
    bucket_height_m: float = 0.0  # hinge pin over ground
    bucket_angle_deg: float = 0.0  # bucket floor to ground, + = tilted back
    lift_pressure_bar: float = 0.0
    tilt_pressure_bar: float = 0.0
    bucket_payload_kg: float = 0.0
    receiver_payload_kg: float = 0.0
    engine_speed_rpm: float = 0.0
    engine_torque_pct: float = 0.0  # actual, % of reference torque
    demand_torque_pct: float = 0.0  # driver's demand, % of reference torque
    fuel_rate_lph: float = 0.0
    selected_gear: int = 0  # - reverse, 0 neutral, + forward
    current_gear: int = 0
    gear_ratio: float = 0.0
    brake_pressed: bool = False
    faults: dict[str, list[Fault]] = field(default_factory=dict)  # by DBC node name


@dataclass
class OperatorStatus:
    """OPERATOR_STATUS: the operator model's phase (a Phase value name) and cycle count."""

    phase: str = "P0_INITIALISATION"
    cycle_count: int = 0
    aim_x_m: float = 0.0  # the present pass's aim point b_k along the receiver
