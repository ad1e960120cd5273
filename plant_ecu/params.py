"""The machine's parameters: ``plant_ecu/machine.toml`` (or another file) plus overrides.

:func:`load_machine` returns the plain values (``m["engine"]["high_idle"] == 2150.0``), as
sessions, scenario files and logs carry them; units and sources stay in the file
(:func:`machine_meta`). :func:`machine_params` turns plain values into the typed
:class:`~plant_ecu.machine.MachineParams` the model reads (:func:`load_machine_params`
does both). Values are checked here, once, so that the model can trust them: types and
finiteness by the typed sections, ranges by :func:`validate` (the relations between
parameters, and each value's ``range`` in the packaged ``machine.toml``); a bad value is a
:class:`dbc.parameters.ConfigError` with one line naming the parameter and the reason.
"""

from __future__ import annotations

import functools
import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from dbc import parameters
from dbc.parameters import ConfigError
from plant_ecu.machine import MachineParams

#: Parameters that must be > 0.
_POSITIVE = {
    "numerics": ["dt", "coulomb_speed_band"],
    "engine": [
        "low_idle",
        "high_idle",
        "governor_droop",
        "torque_lag",
        "reference_torque",
        "inertia",
        "fuel_density",
        "fan_rated_speed",
        "alternator_min_speed",
    ],
    "torque_converter": ["turbine_inertia"],
    "transmission": ["efficiency", "shift_time"],
    "driveline": [
        "axle_ratio",
        "axle_efficiency",
        "wheel_radius",
        "wheel_inertia",
        "traction_coefficient",
        "slip_speed_full_traction",
    ],
    "chassis": [
        "operating_mass",
        "front_to_hinge",
        "hinge_to_rear",
        "front_frame_mass",
        "track",
        "tyre_width",
        "width",
        "articulation_max",
    ],
    "steering": [
        "pump_displacement",
        "pump_volumetric_efficiency",
        "pump_total_efficiency",
        "valve_max_flow",
        "volume_per_radian",
        "relief_pressure",
        "rolling_moment_speed",
    ],
    "working_hydraulics": [
        "pump_displacement",
        "pump_volumetric_efficiency",
        "pump_total_efficiency",
        "relief_pressure",
        "lift_valve_max_flow",
        "lift_lower_max_flow",
        "tilt_valve_max_flow",
        "lift_cylinder_count",
        "lift_bore",
        "tilt_bore",
        "tilt_stroke",
    ],
    "linkage": ["arm_length", "cylinder_frame_arm", "cylinder_arm_arm", "arm_mass"],
    "bucket": ["heaped_capacity", "width", "mass"],
    "emptying": ["full_rate"],
    "spec": ["raise_time", "dump_time", "lower_time"],
}

#: Parameters that must lie in [0, 1].
_FRACTION = {
    "engine": [],
    "transmission": ["efficiency"],
    "driveline": ["axle_efficiency", "rolling_resistance", "brake_pressed_threshold"],
    "steering": ["pump_volumetric_efficiency", "pump_total_efficiency", "leakage_fraction"],
    "working_hydraulics": ["pump_volumetric_efficiency", "pump_total_efficiency"],
}

#: Curves: (section, x key, y key) with strictly increasing x and equal lengths.
_CURVES = [
    ("engine", "torque_curve_rpm", "torque_curve_nm"),
    ("engine", "friction_rpm", "friction_nm"),
    ("engine", "zero_torque_fuel_rpm", "zero_torque_fuel_g_per_h"),
    ("torque_converter", "speed_ratio", "capacity"),
    ("torque_converter", "speed_ratio", "torque_ratio"),
]


def default_document() -> dict[str, Any]:
    """The packaged ``machine.toml`` as a TOML document (with units and sources)."""
    text = resources.files("plant_ecu").joinpath("machine.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def machine_document(path: str | Path | None = None) -> dict[str, Any]:
    return default_document() if path is None else parameters.read_toml(path)


def machine_meta(path: str | Path | None = None) -> dict[str, tuple[str, str]]:
    """``{"section.key": (unit, source)}`` of the machine file."""
    return parameters.parameter_meta(machine_document(path))


def load_machine(path: str | Path | None = None, sets: Sequence[str] = ()) -> dict[str, Any]:
    """Plain machine values: the packaged file (or ``path``) with ``--set`` overrides applied
    (``sets`` items are ``section.key=value``), checked; ConfigError if anything is wrong."""
    values = parameters.apply_overrides(parameters.load_parameters(machine_document(path)), sets)
    machine_params(values)  # every check, once
    return values


def machine_params(values: Mapping[str, Any]) -> MachineParams:
    """The typed parameters of plain machine values, checked (ConfigError if invalid)."""
    validate(values)
    try:
        typed = MachineParams.from_values(values)
    except ConfigError as e:
        raise ConfigError(f"machine: {e}") from None
    return typed


def load_machine_params(path: str | Path | None = None, sets: Sequence[str] = ()) -> MachineParams:
    """:func:`load_machine`, typed."""
    return machine_params(
        parameters.apply_overrides(parameters.load_parameters(machine_document(path)), sets)
    )


def _get(values: Mapping[str, Any], section: str, key: str) -> Any:
    try:
        return values[section][key]
    except (KeyError, TypeError):
        raise ConfigError(f"machine: missing parameter {section}.{key}") from None


def _number(values: Mapping[str, Any], section: str, key: str) -> float:
    v = _get(values, section, key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"machine: {section}.{key} must be a finite number (got {v!r})")
    return float(v)


def _numbers(values: Mapping[str, Any], section: str, key: str) -> list[float]:
    v = _get(values, section, key)
    if not isinstance(v, list) or not v:
        raise ConfigError(f"machine: {section}.{key} must be a non-empty array (got {v!r})")
    out = []
    for item in v:
        if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
            raise ConfigError(f"machine: {section}.{key} must hold finite numbers (got {item!r})")
        out.append(float(item))
    return out


def validate(values: Mapping[str, Any]) -> None:
    """Raise ConfigError (one line) on the first invalid machine parameter: a value out of
    the range its file states, then the relations between parameters."""
    parameters.check_ranges(values, machine_ranges(), "machine")
    _check_ranges(values)
    _check_curves(values)
    _check_engine(values)
    _check_transmission(values)
    _check_geometry(values)


@functools.cache
def machine_ranges() -> dict[str, tuple[float, float, str]]:
    """The allowed range of every numeric machine parameter, from the packaged file."""
    return parameters.parameter_ranges(default_document())


def _check_ranges(values: Mapping[str, Any]) -> None:
    for section, keys in _POSITIVE.items():
        for key in keys:
            if not _number(values, section, key) > 0.0:
                raise ConfigError(
                    f"machine: {section}.{key} must be > 0 (got {values[section][key]!r})"
                )
    for section, keys in _FRACTION.items():
        for key in keys:
            if not 0.0 <= _number(values, section, key) <= 1.0:
                raise ConfigError(
                    f"machine: {section}.{key} must be within 0..1 (got {values[section][key]!r})"
                )


def _check_curves(values: Mapping[str, Any]) -> None:
    for section, xk, yk in _CURVES:
        xs, ys = _numbers(values, section, xk), _numbers(values, section, yk)
        if len(xs) != len(ys):
            raise ConfigError(
                f"machine: {section}.{xk} and {section}.{yk} differ in length"
                f" ({len(xs)} vs {len(ys)})"
            )
        if any(not b > a for a, b in itertools.pairwise(xs)):
            raise ConfigError(f"machine: {section}.{xk} must increase strictly")


def _above(values: Mapping[str, Any], high: str, low: str, message: str) -> None:
    """ConfigError ``message`` unless parameter ``high`` (``section.key``) > ``low``."""
    if not _number(values, *high.split(".")) > _number(values, *low.split(".")):
        raise ConfigError(f"machine: {message}")


def _check_engine(values: Mapping[str, Any]) -> None:
    _above(
        values,
        "engine.high_idle",
        "engine.low_idle",
        "engine.high_idle must be above engine.low_idle",
    )
    rpm = _numbers(values, "engine", "bsfc_rpm")
    frac = _numbers(values, "engine", "bsfc_torque_fraction")
    grid = _get(values, "engine", "bsfc_g_per_kwh")
    if (
        not isinstance(grid, list)
        or len(grid) != len(rpm)
        or any(not isinstance(row, list) or len(row) != len(frac) for row in grid)
    ):
        raise ConfigError(
            f"machine: engine.bsfc_g_per_kwh must be {len(rpm)} rows of {len(frac)} values"
        )
    if any(not float(v) > 0.0 for row in values["engine"]["bsfc_g_per_kwh"] for v in row):
        raise ConfigError("machine: engine.bsfc_g_per_kwh values must be > 0")


def _check_transmission(values: Mapping[str, Any]) -> None:
    for key in ("forward_ratios", "reverse_ratios"):
        ratios = _numbers(values, "transmission", key)
        if any(r <= 0.0 for r in ratios):
            raise ConfigError(f"machine: transmission.{key} must be > 0")
    nf = len(values["transmission"]["forward_ratios"])
    if len(_numbers(values, "transmission", "upshift_speed")) != nf - 1:
        raise ConfigError(
            f"machine: transmission.upshift_speed needs {nf - 1} values (one per upshift)"
        )
    lowest = _get(values, "transmission", "auto_lowest_gear")
    if not isinstance(lowest, int) or not 1 <= lowest <= nf:
        raise ConfigError(f"machine: transmission.auto_lowest_gear must be a gear 1..{nf}")


def _check_geometry(values: Mapping[str, Any]) -> None:
    _above(
        values,
        "linkage.arm_angle_max",
        "linkage.arm_angle_min",
        "linkage.arm_angle_max must be above linkage.arm_angle_min",
    )
    _above(
        values,
        "linkage.tilt_angle_max",
        "linkage.tilt_angle_min",
        "linkage.tilt_angle_max must be above linkage.tilt_angle_min",
    )
    _above(
        values,
        "working_hydraulics.tilt_bore",
        "working_hydraulics.tilt_rod",
        "working_hydraulics.tilt_rod must be smaller than tilt_bore",
    )
    if _number(values, "lift_control", "scale") < 0.0:
        raise ConfigError("machine: lift_control.scale must be >= 0")
    if not 0.0 < _number(values, "engine", "torque_scale") <= 1.5:
        raise ConfigError("machine: engine.torque_scale must be within 0..1.5")
    if not 0.0 < _number(values, "chassis", "articulation_max") < 60.0:
        raise ConfigError("machine: chassis.articulation_max must be within 0..60 deg")
    rest = (
        _number(values, "chassis", "operating_mass")
        - _number(values, "chassis", "front_frame_mass")
        - _number(values, "linkage", "arm_mass")
        - _number(values, "bucket", "mass")
    )
    if rest <= 0.0:
        raise ConfigError("machine: chassis.operating_mass must exceed front frame + arms + bucket")
    _above(
        values,
        "emptying.start_angle",
        "emptying.full_rate_angle",
        "emptying.start_angle must be above emptying.full_rate_angle",
    )
