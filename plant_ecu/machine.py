"""The machine's parameters, typed: ``machine.toml`` as frozen dataclasses, one per table.

Built once from the plain values (:func:`plant_ecu.params.machine_params`), which checks
types, finiteness and ranges; the model then reads attributes
(``params.engine.inertia``), never ``float(m["engine"]["inertia"])``. Each field states
the unit the model reads it in; :func:`dbc.parameters.check_units` compares them with a
machine file's. Field order follows the file.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.parameters import Section, param


@dataclass(frozen=True)
class NumericsParams(Section):
    dt: float = param("s")
    coulomb_speed_band: float = param("m/s")


@dataclass(frozen=True)
class EngineParams(Section):
    low_idle: float = param("rpm")
    high_idle: float = param("rpm")
    governor_droop: float = param("rpm")
    torque_lag: float = param("s")
    torque_curve_rpm: tuple[float, ...] = param("rpm")
    torque_curve_nm: tuple[float, ...] = param("N*m")
    torque_scale: float = param("1")
    friction_rpm: tuple[float, ...] = param("rpm")
    friction_nm: tuple[float, ...] = param("N*m")
    reference_torque: float = param("N*m")
    inertia: float = param("kg*m^2")
    bsfc_rpm: tuple[float, ...] = param("rpm")
    bsfc_torque_fraction: tuple[float, ...] = param("1")
    bsfc_g_per_kwh: tuple[tuple[float, ...], ...] = param("g/kWh")
    zero_torque_fuel_rpm: tuple[float, ...] = param("rpm")
    zero_torque_fuel_g_per_h: tuple[float, ...] = param("g/h")
    fuel_density: float = param("kg/l")
    fan_power_rated: float = param("kW")
    fan_rated_speed: float = param("rpm")
    alternator_power: float = param("kW")
    alternator_min_speed: float = param("rad/s")
    stall_speed: float = param("rpm")
    firing_speed: float = param("rpm")
    starter_torque: float = param("N*m")
    restart_hold: float = param("s")


@dataclass(frozen=True)
class ConverterParams(Section):
    speed_ratio: tuple[float, ...] = param("1")
    capacity: tuple[float, ...] = param("N*m/(1000 rpm)^2")
    torque_ratio: tuple[float, ...] = param("1")
    turbine_inertia: float = param("kg*m^2")


@dataclass(frozen=True)
class TransmissionParams(Section):
    forward_ratios: tuple[float, ...] = param("1")
    reverse_ratios: tuple[float, ...] = param("1")
    efficiency: float = param("1")
    shift_time: float = param("s")
    upshift_speed: tuple[float, ...] = param("km/h")
    downshift_hysteresis: float = param("km/h")
    auto_lowest_gear: int = param("1")
    kickdown_max_speed: float = param("km/h")


@dataclass(frozen=True)
class DrivelineParams(Section):
    axle_ratio: float = param("1")
    axle_efficiency: float = param("1")
    wheel_radius: float = param("m")
    wheel_inertia: float = param("kg*m^2")
    rolling_resistance: float = param("1")
    brake_torque_max: float = param("N*m")
    traction_coefficient: float = param("1")
    slip_speed_full_traction: float = param("m/s")
    brake_pressed_threshold: float = param("1")


@dataclass(frozen=True)
class ChassisParams(Section):
    operating_mass: float = param("kg")
    front_to_hinge: float = param("m")
    hinge_to_rear: float = param("m")
    front_frame_mass: float = param("kg")
    front_frame_cg: float = param("m")
    rear_frame_cg: float = param("m")
    cg_height: float = param("m")
    track: float = param("m")
    tyre_width: float = param("m")
    width: float = param("m")
    rear_overhang: float = param("m")
    body_point_height: float = param("m")
    articulation_max: float = param("deg")


@dataclass(frozen=True)
class SteeringParams(Section):
    pump_displacement: float = param("cm^3/rev")
    pump_volumetric_efficiency: float = param("1")
    pump_total_efficiency: float = param("1")
    valve_max_flow: float = param("l/min")
    volume_per_radian: float = param("m^3/rad")
    standstill_moment: float = param("N*m")
    rolling_moment_speed: float = param("m/s")
    relief_pressure: float = param("bar")
    standby_pressure: float = param("bar")
    leakage_fraction: float = param("1")


@dataclass(frozen=True)
class HydraulicsParams(Section):
    pump_displacement: float = param("cm^3/rev")
    pump_volumetric_efficiency: float = param("1")
    pump_total_efficiency: float = param("1")
    ls_margin: float = param("bar")
    standby_pressure: float = param("bar")
    standby_flow: float = param("l/min")
    relief_pressure: float = param("bar")
    lift_valve_max_flow: float = param("l/min")
    lift_lower_max_flow: float = param("l/min")
    tilt_valve_max_flow: float = param("l/min")
    lift_cylinder_count: int = param("1")
    lift_bore: float = param("m")
    tilt_bore: float = param("m")
    tilt_rod: float = param("m")
    tilt_stroke: float = param("m")
    torque_limit: float = param("N*m")
    antistall_speed_full: float = param("rpm")
    antistall_speed_zero: float = param("rpm")


@dataclass(frozen=True)
class LiftControlParams(Section):
    scale: float = param("1")


@dataclass(frozen=True)
class LinkageParams(Section):
    arm_pivot_d: float = param("m")
    arm_pivot_y: float = param("m")
    arm_length: float = param("m")
    arm_angle_min: float = param("deg")
    arm_angle_max: float = param("deg")
    cylinder_frame_arm: float = param("m")
    cylinder_arm_arm: float = param("m")
    cylinder_frame_angle: float = param("deg")
    arm_mass: float = param("kg")
    parallel_error_linear: float = param("deg/deg")
    parallel_error_quadratic: float = param("1/deg")
    parallel_reference_angle: float = param("deg")
    tilt_angle_min: float = param("deg")
    tilt_angle_max: float = param("deg")


@dataclass(frozen=True)
class BucketParams(Section):
    heaped_capacity: float = param("m^3")
    width: float = param("m")
    mass: float = param("kg")
    edge_d: float = param("m")
    edge_y: float = param("m")
    heel_d: float = param("m")
    heel_y: float = param("m")
    cg_d: float = param("m")
    cg_y: float = param("m")
    payload_cg_d: float = param("m")
    payload_cg_y: float = param("m")


@dataclass(frozen=True)
class DiggingParams(Section):
    passive_pressure_factor: float = param("1")
    fill_resistance_gain: float = param("1")
    lift_resistance_factor: float = param("1")
    fill_efficiency: float = param("1")
    curl_fill_gain: float = param("1")
    lift_fill_gain: float = param("1")
    body_in_pile_depth: float = param("m")


@dataclass(frozen=True)
class EmptyingParams(Section):
    start_angle: float = param("deg")
    full_rate_angle: float = param("deg")
    residual_mass: float = param("kg")
    full_rate: float = param("1/s")
    tail_fraction: float = param("1")
    release_acceleration: float = param("rad/s^2")
    release_speed_change: float = param("rad/s")


@dataclass(frozen=True)
class CollisionParams(Section):
    hold_time: float = param("s")


@dataclass(frozen=True)
class InitialStateParams(Section):
    pin_height: float = param("m")
    bucket_angle: float = param("deg")
    engine_speed: float = param("rpm")


@dataclass(frozen=True)
class SpecParams(Section):
    """What ``plant-ecu bench`` compares with (:mod:`plant_ecu.bench`); tolerances relative."""

    raise_time: float = param("s")
    raise_time_tol: float = param("1")
    dump_time: float = param("s")
    dump_time_tol: float = param("1")
    lower_time: float = param("s")
    lower_time_tol: float = param("1")
    forward_speeds: tuple[float, ...] = param("km/h")
    reverse_speeds: tuple[float, ...] = param("km/h")
    speed_tol: float = param("1")
    turning_radius_outer_tyre: float = param("m")
    turning_radius_tol: float = param("1")
    tipping_load_full_turn: float = param("kg")
    tipping_load_tol: float = param("1")
    hinge_pin_height: float = param("m")
    hinge_pin_height_tol: float = param("1")
    tractive_force: float = param("kN")
    tractive_force_tol: float = param("1")
    lock_to_lock_time: float = param("s")
    lock_to_lock_tol: float = param("1")


@dataclass(frozen=True)
class EcuParams(Section):
    """The plant ECU's controls watchdog (:mod:`plant_ecu.ecu`)."""

    watchdog_timeout: float = param("s")
    fresh_frames: int = param("1")
    safe_brake: float = param("1")
    lever_check_ticks: int = param("1")


@dataclass(frozen=True)
class MachineParams(Section):
    """The whole machine file, one field per table."""

    numerics: NumericsParams
    engine: EngineParams
    torque_converter: ConverterParams
    transmission: TransmissionParams
    driveline: DrivelineParams
    chassis: ChassisParams
    steering: SteeringParams
    working_hydraulics: HydraulicsParams
    lift_control: LiftControlParams
    linkage: LinkageParams
    bucket: BucketParams
    digging: DiggingParams
    emptying: EmptyingParams
    collision: CollisionParams
    initial_state: InitialStateParams
    spec: SpecParams
    ecu: EcuParams
