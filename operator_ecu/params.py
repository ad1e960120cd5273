"""Operator parameters: ``operator.toml`` (every value ``{ value, unit, source }``).

What the operator knows of the machine (articulation limit, frame geometry, bucket reach,
rated payload, ...) is operator knowledge in this file, never read from the plant.
Section names are distinct from the workplace's (``layout``, ``receiver``, ``pile``,
``start``) and the plant's, so one scenario can hold all three.

Two forms: :func:`load_operator` gives the plain values (what sessions, scenarios and
logs carry); :func:`operator_params` builds from them the typed, validated
:class:`OperatorParams` (frozen dataclasses, one per table, each field's unit in its
metadata) that the model reads: ``p.style.reaction_time``. The ``[return]`` table is the
field ``return_`` (``return`` is a Python keyword); :func:`field_document` renames it.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from dbc import parameters
from dbc.parameters import Section, param

#: Operating styles ``style.mode`` may name.
STYLES = ("rough", "smooth")

#: Tables of ``operator.toml`` whose names are Python keywords: table -> field.
KEYWORD_TABLES = {"return": "return_"}


@dataclass(frozen=True)
class SessionParams(Section):
    cycles: int = param("1", doc="completed cycles after which the operator stops; 0 = none")
    stall_time: float = param("s", doc="no phase change for this long: the operator gives up")
    min_room: float = param("1", doc="receiver full when less room than this share of rated")


@dataclass(frozen=True)
class StyleParams(Section):
    mode: Literal["rough", "smooth"] = param(
        "", doc="rough (on/off, the paper's) or smooth (proportional)"
    )
    reaction_time: float = param("s")
    steering_deadband: float = param("deg")
    steering_gain: float = param("1/deg")
    lift_deadband: float = param("m")
    lift_gain: float = param("1/m")
    tilt_deadband: float = param("deg")
    tilt_gain: float = param("1/deg")
    speed_band: float = param("m/s")
    throttle_rough: float = param("1")
    brake_rough: float = param("1")
    throttle_gain: float = param("s/m")
    throttle_smooth: float = param("1")
    brake_gain: float = param("s/m")
    lever_dwell: float = param("s")
    release_ratio: float = param("1")
    lever_rate: float = param("1/s")

    @property
    def rough(self) -> bool:
        return self.mode == "rough"


@dataclass(frozen=True)
class KnowledgeParams(Section):
    """What the operator believes of the machine (spec sheet, experience)."""

    max_articulation: float = param("deg")
    hinge_to_front_axle: float = param("m")
    hinge_to_rear_axle: float = param("m")
    rated_payload: float = param("kg")
    dump_clearance: float = param("m")
    carry_clearance: float = param("m")
    bucket_width: float = param("m")
    bucket_reach: float = param("m")
    rollback_angle: float = param("deg")
    dump_angle: float = param("deg")
    edge_forward_of_pin: float = param("m")
    edge_below_pin: float = param("m")
    articulation_rate: float = param("deg/s")
    dump_rate: float = param("deg/s")
    max_bucket_height: float = param("m")


@dataclass(frozen=True)
class PerceptionParams(Section):
    radius_margin: float = param("1")
    limit_margin: float = param("1")
    aim_tolerance: float = param("deg")
    bearing_gain: float = param("deg/deg")
    aim_learning: float = param("1")
    aim_learning_limit: float = param("m")
    placement_margin: float = param("m")
    engine_stopped_speed: float = param("rpm")
    hydraulics_engine_speed: float = param("rpm")


@dataclass(frozen=True)
class EndStopParams(Section):
    hold_time: float = param("s")
    lift_motion: float = param("m")
    tilt_motion: float = param("deg")


@dataclass(frozen=True)
class InitialisationParams(Section):
    bucket_height: float = param("m")
    bucket_angle: float = param("deg")
    engine_speed: float = param("rpm")
    throttle: float = param("1")
    height_tolerance: float = param("m")
    angle_tolerance: float = param("deg")


@dataclass(frozen=True)
class FillingParams(Section):
    full_fraction: float = param("1")
    penetration: float = param("m")
    in_pile_payload: float = param("kg")
    lift_speed: float = param("m/s")
    curl_exponent: float = param("1")
    throttle: float = param("1")
    lift: float = param("1")
    max_height: float = param("m")
    stall_speed: float = param("m/s")
    tilt: float = param("1")
    max_time: float = param("s")
    angle_tolerance: float = param("deg")
    retry_time: float = param("s")
    entry_speed: float = param("m/s")


@dataclass(frozen=True)
class TiltBackParams(Section):
    angle_tolerance: float = param("deg")
    stall_rate: float = param("deg/s")
    stall_time: float = param("s")


@dataclass(frozen=True)
class LeavingBankParams(Section):
    max_speed: float = param("m/s")


@dataclass(frozen=True)
class EstimationParams(Section):
    window: float = param("s")
    min_speed: float = param("m/s")
    min_travel: float = param("m")
    min_lever: float = param("1")
    margin: float = param("1")
    harmony_margin: float = param("1")
    closing_offset: float = param("m")
    closing_wait: float = param("s")
    reverse_limit: float = param("1")
    pass_offset: float = param("m")


@dataclass(frozen=True)
class RetardationParams(Section):
    brake: float = param("1")
    shift_speed: float = param("m/s")
    stop_decel: float = param("m/s^2")
    stop_decel_max: float = param("m/s^2")


@dataclass(frozen=True)
class ReversingParams(Section):
    forward_speed: float = param("m/s")
    lift_speed: float = param("m/s")


@dataclass(frozen=True)
class ApproachParams(Section):
    stop_distance: float = param("m")
    safe_distance: float = param("m")
    heading_gain: float = param("deg/deg")
    terminal_band: float = param("deg")
    square_tolerance: float = param("deg")
    squaring_hold: float = param("1")
    line_tolerance: float = param("m")
    look_ahead: float = param("m")
    look_ahead_time: float = param("s")
    final_straight: float = param("m")
    steer_lead: float = param("m")
    turn_in_share: float = param("1")
    decel: float = param("m/s^2")
    creep_speed: float = param("m/s")
    max_speed: float = param("m/s")
    arrival_tolerance: float = param("m")
    stop_speed: float = param("m/s")
    arrival_window: float = param("m")
    arrival_speed: float = param("m/s")
    centre_articulation: float = param("deg")
    lift_overshoot: float = param("m")


@dataclass(frozen=True)
class EmptyingParams(Section):
    lift: float = param("1")
    tilt: float = param("1")
    empty_fraction: float = param("1")
    edge_clearance: float = param("m")
    shakes_rough: int = param("1", doc="shake pulses after tilting out, rough style")
    shakes_smooth: int = param("1", doc="shake pulses after tilting out, smooth style")
    shake_time: float = param("s")
    extra_shakes: int = param("1", doc="shakes more when the bucket will not empty")
    stream_window: float = param("s")
    stream_end: float = param("1/s")
    shake_fraction: float = param("1")
    carry_fraction: float = param("1")


@dataclass(frozen=True)
class ReturnParams(Section):
    retard_distance: float = param("m")
    final_straight: float = param("m")
    pursuit_band: float = param("deg")
    look_ahead: float = param("m")
    look_ahead_time: float = param("s")
    closing_margin: float = param("m")
    dig_angle: float = param("deg")
    carry_height: float = param("m")
    dig_height: float = param("m")
    max_speed: float = param("m/s")
    stop_decel: float = param("m/s^2")
    shunt_heading: float = param("deg")
    shunt_speed: float = param("m/s")
    shunt_distance: float = param("m")
    shunts: int = param("1", doc="back-offs at most before the pile, per return")


@dataclass(frozen=True)
class PathControlParams(Section):
    enabled: bool = param("1")
    kp: float = param("deg/m")
    ki: float = param("deg/(m s)")
    heading_gain: float = param("deg/deg")
    limit: float = param("deg")


@dataclass(frozen=True)
class SupervisionParams(Section):
    """What the operator ECU believes of its peer: the machine cannot move faster than
    ``max_speed``; a pose that jumps further (plus ``position_margin``), or simulated time
    that runs back, is a machine that was restarted (or is not the one it was)."""

    max_speed: float = param("m/s")
    position_margin: float = param("m")
    restart_hold: float = param("s")
    foreign_hold: float = param("s")
    push_time: float = param("s", doc="full throttle in gear at standstill this long: stuck")
    push_throttle: float = param("1", doc="throttle that counts as full for push_time")
    push_speed: float = param("m/s", doc="below this the machine counts as standing")


@dataclass(frozen=True)
class OperatorParams(Section):
    """Every table of ``operator.toml``, typed (build with :func:`operator_params`)."""

    session: SessionParams
    style: StyleParams
    knowledge: KnowledgeParams
    perception: PerceptionParams
    end_stops: EndStopParams
    phase0: InitialisationParams
    filling: FillingParams
    tilt_back: TiltBackParams
    leaving_bank: LeavingBankParams
    estimation: EstimationParams
    retardation: RetardationParams
    reversing: ReversingParams
    approach: ApproachParams
    emptying: EmptyingParams
    return_: ReturnParams
    path_control: PathControlParams
    supervision: SupervisionParams


def default_document() -> dict[str, Any]:
    """The packaged ``operator.toml`` as a parameter document."""
    text = resources.files("operator_ecu").joinpath("operator.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def load_operator(path: str | Path | None = None, sets: Sequence[str] = ()) -> dict[str, Any]:
    """Plain operator values from the packaged file (or ``path``) with ``--set`` overrides.

    ``sets`` items are ``section.key=value`` (``style.mode=smooth``); unknown keys, a style
    that is not one of :data:`STYLES` and a value of the wrong type raise
    :class:`dbc.parameters.ConfigError`.
    """
    doc = default_document() if path is None else parameters.read_toml(path)
    values = parameters.apply_overrides(parameters.load_parameters(doc), sets)
    operator_params(values)  # every check, once, before anything runs on them
    return values


def operator_meta(path: str | Path | None = None) -> dict[str, tuple[str, str]]:
    """``{"section.key": (unit, source)}`` of every operator parameter."""
    doc = default_document() if path is None else parameters.read_toml(path)
    return parameters.parameter_meta(doc)


def field_document(doc: Mapping[str, Any]) -> dict[str, Any]:
    """``doc`` (plain values or a parameter document) with its tables under the field names
    of :class:`OperatorParams` (``return`` -> ``return_``)."""
    return {KEYWORD_TABLES.get(key, key): sub for key, sub in doc.items()}


def plain_values(p: OperatorParams) -> dict[str, Any]:
    """The plain values of typed parameters (the inverse of :func:`operator_params`)."""
    tables = {field: table for table, field in KEYWORD_TABLES.items()}
    return {tables.get(k, k): v for k, v in dataclasses.asdict(p).items()}


def operator_params(values: Mapping[str, Any]) -> OperatorParams:
    """The typed operator parameters from plain values (:func:`load_operator`), checked:
    :func:`validate`, then every type (numbers finite); a :class:`ConfigError` names the
    parameter."""
    parameters.check_ranges(values, operator_ranges(), "operator")
    validate(values)
    try:
        typed = OperatorParams.from_values(field_document(values))
    except parameters.ConfigError as e:
        message = str(e)
        for table, field in KEYWORD_TABLES.items():
            message = message.replace(f"{field}.", f"{table}.")
        raise parameters.ConfigError(f"operator: {message}") from e
    return typed


@functools.cache
def operator_ranges() -> dict[str, tuple[float, float, str]]:
    """The allowed range of every numeric operator parameter, from the packaged file."""
    return parameters.parameter_ranges(default_document())


def validate(values: Mapping[str, Any]) -> None:
    """Checks beyond types: the style name, positive geometry, a sane reaction time."""
    try:
        mode = values["style"]["mode"]
        k = values["knowledge"]
        reaction = values["style"]["reaction_time"]
    except KeyError as e:
        raise parameters.ConfigError(f"operator: missing parameter {e}") from e
    if mode not in STYLES:
        raise parameters.ConfigError(f"operator: style.mode {mode!r} is not one of {STYLES}")
    for key in ("max_articulation", "hinge_to_front_axle", "hinge_to_rear_axle"):
        if not float(k[key]) > 0.0:
            raise parameters.ConfigError(f"operator: knowledge.{key} must be > 0")
    if not 0.0 <= float(reaction) <= 2.0:
        raise parameters.ConfigError("operator: style.reaction_time must be within 0..2 s")
