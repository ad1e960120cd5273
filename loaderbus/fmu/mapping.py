"""The mapping file: which FMU variable feeds which DBC signal, and which signal drives
which FMU input, with unit conversion; checked against the FMU before anything runs.

A mapping file (TOML) for ``plant-ecu --fmu PLANT.fmu --map MAPPING.toml`` or
``operator-ecu --fmu OPERATOR.fmu --map MAPPING.toml``::

    [inputs]      # FMU input  <-  DBC signal (plant: the controls; operator: the state)
    throttle = "MACHINE_CONTROLS.ThrottleRequest"            # % -> the FMU's declared unit
    steer = { signal = "MACHINE_CONTROLS.SteeringLever", unit = "1" }   # % -> 0..1
    lift_cmd = { signal = "BJM1.Y_Axis", unit = "1" }        # a BJM1 axis: signed lever

    [outputs]     # FMU output  ->  DBC signal (plant: the state; operator: the controls)
    x = "VEHICLE_POSE.PositionX"
    psi = { signal = "VEHICLE_POSE.Orientation", unit = "rad" }            # rad -> deg
    h = { signal = "IMPLEMENT_STATE.BucketHeight", scale = 1.0, offset = 0.3 }

    [constants]   # DBC signals no FMU variable provides, in the DBC's unit
    "EEC1.EngineSpeed" = 1500.0

    [parameters]  # FMU parameters set before initialisation
    wheelbase = 3.55

    [fmu]
    steps_per_tick = 1          # doStep calls per DBC tick (each tick / n long)
    state_valid = "state_ok"    # operator: a Boolean input told whether the state is valid

Signal names are the DBC's ``MESSAGE.Signal`` (a BJM1 lever is ``BJM1.X_Axis`` /
``BJM1.Y_Axis``, signed %), exactly the names loaderbus's own FMUs use
(:mod:`loaderbus.fmu.interface`); ``loaderbus fmu check`` prints them. An entry's unit is
the one it states, else the FMU variable's declared unit, else the DBC signal's; or an
explicit ``scale``/``offset`` (DBC value = scale x FMU value + offset). Enumerations carry
numbers: ``Direction`` +1/0/-1, ``Collision`` and ``Phase`` the DBC's raw values,
``KickDown`` and ``BrakeSwitch`` Booleans.

Completeness: a plant must provide every state signal (an output or a constant: the
operator acts on all of them); an operator's unmapped controls stay at their defaults
(released, neutral, automatic). Without a mapping file the FMU's variables are matched by
name, as for loaderbus's own FMUs.

Every problem is a :class:`MappingError` (one line, exit 2) before the run: an unknown
table, signal or FMU variable, an input mapped to an output, a type or unit that does not
fit, a signal fed twice, a state signal fed by nothing.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dbc.errors import BadInput
from dbc.parameters import read_toml
from dbc.vectors import Controls, MachineState, OperatorStatus
from loaderbus.fmu import interface, units
from loaderbus.fmu.importer import Fmu, Variable
from loaderbus.fmu.slave import STATE_VALID, Port
from loaderbus.fmu.units import Linear

ROLES = ("plant", "operator")
TABLES = ("inputs", "outputs", "constants", "parameters", "fmu")
ENTRY_KEYS = {"signal", "unit", "scale", "offset"}


class MappingError(BadInput):
    """A mapping file that does not fit the FMU or the DBC."""


@dataclass(frozen=True)
class Link:
    """One FMU variable and the DBC port it carries; ``dbc_of(fmu value)`` is ``convert``."""

    port: Port
    variable: Variable
    convert: Linear  # FMU value -> the DBC signal's value

    def to_field(self, value: Any) -> Any:
        """The vector field of the FMU value."""
        if self.port.type == "Boolean":
            return bool(value)
        dbc_value = self.convert(float(value))
        if self.port.type == "Integer":
            return self.port.from_fmu(round(dbc_value))
        return self.port.from_fmu(dbc_value)

    def to_fmu(self, field_value: Any) -> Any:
        """The FMU value of the vector field."""
        dbc_value = self.port.to_fmu(field_value)
        if self.variable.type == "Boolean":
            return bool(dbc_value)
        fmu_value = self.convert.inverse()(float(dbc_value))
        return fmu_value if self.variable.type == "Real" else round(fmu_value)

    def describe(self, arrow: str) -> str:
        conv = "" if self.convert.identity else f" ({self.port.unit} = {_linear(self.convert)})"
        unit = f" [{self.variable.unit}]" if self.variable.unit else ""
        return f"{self.variable.name}{unit} {arrow} {self.port.name}{conv}"


def _linear(lin: Linear) -> str:
    text = f"{lin.scale:.6g} x"
    return text + (f" + {lin.offset:.6g}" if lin.offset else "")


@dataclass
class Binding:
    """A checked mapping of one FMU in one role."""

    role: str
    inputs: list[Link]  # DBC -> FMU inputs
    outputs: list[Link]  # FMU outputs -> DBC
    constants: dict[str, Any]  # field -> value, per vector: {"state": {...}, ...}
    parameters: dict[str, Any] = field(default_factory=dict)
    steps_per_tick: int = 1
    state_valid: str | None = None  # operator: the FMU's Boolean "state is valid" input

    def inputs_of(self, vector: Any) -> list[Any]:
        """FMU values of the inputs from a vector (Controls or MachineState)."""
        return [link.to_fmu(getattr(vector, link.port.field)) for link in self.inputs]

    def fields_of(self, values: Sequence[Any], vector: str) -> dict[str, Any]:
        """Vector fields from the outputs' FMU values (plus the constants), for one of
        ``state``/``controls``/``status``."""
        out = dict(self.constants.get(vector, {}))
        for link, value in zip(self.outputs, values, strict=True):
            if link.port.vector == vector:
                out[link.port.field] = link.to_field(value)
        return out

    def state(self, values: Sequence[Any]) -> MachineState:
        return MachineState(**self.fields_of(values, "state"))

    def controls(self, values: Sequence[Any]) -> Controls:
        return Controls(**self.fields_of(values, "controls"))

    def status(self, values: Sequence[Any]) -> OperatorStatus:
        fields = {"phase": "NOT_AVAILABLE", **self.fields_of(values, "status")}
        return OperatorStatus(**fields)

    def describe(self) -> list[str]:
        lines = [link.describe("<-") for link in self.inputs]
        lines += [link.describe("->") for link in self.outputs]
        for vector in self.constants.values():
            lines += [f"constant {k} = {v!r}" for k, v in vector.items()]
        lines += [f"parameter {k} = {v!r}" for k, v in self.parameters.items()]
        if self.state_valid:
            lines.append(f"{self.state_valid} <- machine state valid")
        if self.steps_per_tick != 1:
            lines.append(f"{self.steps_per_tick} doStep calls per DBC tick")
        return lines


# --------------------------------------------------------------------------- the file


def load_mapping(path: str | Path | None) -> dict[str, Any] | None:
    """The mapping file's tables (None: no file, match by name); MappingError when it is
    not a readable TOML file with only the known tables."""
    if path is None:
        return None
    try:
        doc = read_toml(path)
    except BadInput as e:
        raise MappingError(str(e)) from e
    unknown = sorted(set(doc) - set(TABLES))
    if unknown:
        raise MappingError(
            f"{path}: unknown table(s) {', '.join(unknown)} (known: {', '.join(TABLES)})"
        )
    for name, table in doc.items():
        if not isinstance(table, dict):
            raise MappingError(f"{path}: [{name}] must be a table")
    return {"path": str(path), **doc}


def _flatten_entries(node: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """FMU variable name -> entry; a bare dotted key (``body.x = ...``) is a nested table
    in TOML: joined back into the name."""
    out: dict[str, Any] = {}
    for key, value in node.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and "signal" not in value:
            out.update(_flatten_entries(value, f"{name}."))
        else:
            out[name] = value
    return out


def _flatten_values(node: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flatten_values(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


# --------------------------------------------------------------------------- checking


def _sides(role: str) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """(ports the FMU's inputs may take, ports its outputs may give) in ``role``."""
    if role == "plant":
        return interface.control_ports(), interface.state_ports()
    if role == "operator":
        return interface.state_ports(), (*interface.control_ports(), *interface.status_ports())
    raise MappingError(f"unknown role {role!r}: one of {', '.join(ROLES)}")


def _suggest(name: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(choices), n=3, cutoff=0.5)
    return f" (did you mean {', '.join(close)}?)" if close else ""


class _Checker:
    def __init__(self, fmu: Fmu, role: str, where: str) -> None:
        self.fmu = fmu
        self.role = role
        self.where = where
        self.in_ports, self.out_ports = _sides(role)
        self.extra_units: dict[str, units.Unit] = {}
        for u in fmu.md.unitDefinitions:
            base = u.baseUnit
            if u.name and base is not None:
                exps = tuple(int(getattr(base, b)) for b in units.BASE)
                self.extra_units[str(u.name)] = units.Unit(
                    exps, float(base.factor), float(base.offset)
                )

    def fail(self, message: str) -> MappingError:
        return MappingError(f"{self.where}: {message}")

    def port(self, signal: Any, ports: Sequence[Port], table: str) -> Port:
        by_name = {p.name: p for p in ports}
        if not isinstance(signal, str):
            raise self.fail(f"[{table}]: a DBC signal name is a string, got {signal!r}")
        if signal not in by_name:
            other = interface.port_by_name()
            if signal in other:
                what = "an input" if table == "outputs" else "an output"
                raise self.fail(
                    f"[{table}] {signal} is not something a {self.role} FMU's {table[:-1]} "
                    f"can carry (it would be {what} of a {self.role})"
                )
            raise self.fail(f"[{table}]: no DBC signal {signal!r}{_suggest(signal, by_name)}")
        return by_name[signal]

    def variable(self, name: str, causality: str, table: str) -> Variable:
        v = self.fmu.variables.get(name)
        if v is None:
            hint = _suggest(name, self.fmu.variables)
            raise self.fail(f"[{table}] {self.fmu.name} has no variable {name!r}{hint}")
        if v.causality != causality:
            raise self.fail(
                f"[{table}] {name} is an {v.causality} of {self.fmu.name}, not an {causality}"
            )
        return v

    def types_fit(self, port: Port, v: Variable, table: str) -> None:
        allowed = {
            "Real": ("Real", "Integer", "Enumeration"),
            "Integer": ("Integer", "Enumeration", "Real"),
            "Boolean": ("Boolean", "Integer"),
        }[port.type]
        if v.type not in allowed:
            raise self.fail(
                f"[{table}] {v.name} is {v.type}; {port.name} needs one of {', '.join(allowed)}"
            )

    def conversion(self, port: Port, v: Variable, entry: Mapping[str, Any], table: str) -> Linear:
        has_linear = "scale" in entry or "offset" in entry
        if has_linear and "unit" in entry:
            raise self.fail(f"[{table}] {v.name}: give unit or scale/offset, not both")
        if has_linear:
            scale, offset = entry.get("scale", 1.0), entry.get("offset", 0.0)
            if not all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in (scale, offset)
            ):
                raise self.fail(f"[{table}] {v.name}: scale and offset must be numbers")
            if scale == 0:
                raise self.fail(f"[{table}] {v.name}: scale must not be 0")
            return Linear(float(scale), float(offset))
        if not port.unit:
            if "unit" in entry:
                raise self.fail(f"[{table}] {v.name}: {port.name} has no unit to convert to")
            return Linear()
        unit = str(entry.get("unit", v.unit or port.unit))
        try:
            return units.convert(unit, port.unit, self.extra_units)
        except units.UnitError as e:
            raise self.fail(f"[{table}] {v.name} -> {port.name}: {e}") from None

    def link(self, name: str, entry: Any, table: str) -> Link:
        if isinstance(entry, str):
            entry = {"signal": entry}
        if not isinstance(entry, dict):
            raise self.fail(f"[{table}] {name}: expected a signal name or a table, got {entry!r}")
        unknown = sorted(set(entry) - ENTRY_KEYS)
        if unknown:
            raise self.fail(f"[{table}] {name}: unknown key(s) {', '.join(unknown)}")
        if "signal" not in entry:
            raise self.fail(f"[{table}] {name}: no signal")
        ports = self.in_ports if table == "inputs" else self.out_ports
        port = self.port(entry["signal"], ports, table)
        v = self.variable(name, table[:-1], table)
        self.types_fit(port, v, table)
        return Link(port, v, self.conversion(port, v, entry, table))

    def constant(self, signal: str, value: Any) -> tuple[Port, Any]:
        port = self.port(signal, self.out_ports, "constants")
        if port.kind == "name" and isinstance(value, str):
            if value not in {n for _, n in port.names}:
                raise self.fail(f"[constants] {signal} = {value!r}: not one of its value names")
            return port, value
        if port.type == "Boolean" and not isinstance(value, bool):
            raise self.fail(f"[constants] {signal}: expected true or false, got {value!r}")
        if port.type != "Boolean" and (
            isinstance(value, bool) or not isinstance(value, int | float)
        ):
            raise self.fail(f"[constants] {signal}: expected a number, got {value!r}")
        return port, port.from_fmu(value)

    def parameter(self, name: str, value: Any) -> Any:
        v = self.fmu.variables.get(name)
        if v is None:
            hint = _suggest(name, self.fmu.variables)
            raise self.fail(f"[parameters] {self.fmu.name} has no variable {name!r}{hint}")
        if v.causality != "parameter":
            raise self.fail(f"[parameters] {name} is an {v.causality}, not a parameter")
        ok = {
            "Real": isinstance(value, int | float) and not isinstance(value, bool),
            "Integer": isinstance(value, int) and not isinstance(value, bool),
            "Enumeration": isinstance(value, int) and not isinstance(value, bool),
            "Boolean": isinstance(value, bool),
            "String": isinstance(value, str),
        }.get(v.type, False)
        if not ok:
            raise self.fail(f"[parameters] {name} is {v.type}; got {value!r}")
        return value


def _by_name(fmu: Fmu, role: str) -> dict[str, Any]:
    """The mapping that matches variables by name (loaderbus's own FMUs)."""
    in_ports, out_ports = _sides(role)
    ins = {p.name for p in in_ports}
    outs = {p.name for p in out_ports}
    mapping: dict[str, Any] = {"inputs": {}, "outputs": {}, "fmu": {}}
    for v in fmu.variables.values():
        if v.causality == "input" and v.name in ins:
            mapping["inputs"][v.name] = v.name
        elif v.causality == "output" and v.name in outs:
            mapping["outputs"][v.name] = v.name
    state_valid = fmu.variables.get(STATE_VALID)
    if role == "operator" and state_valid is not None and state_valid.causality == "input":
        mapping["fmu"]["state_valid"] = STATE_VALID
    return mapping


def _fmu_table(checker: _Checker, table: Mapping[str, Any], binding: Binding) -> None:
    unknown = sorted(set(table) - {"steps_per_tick", "state_valid"})
    if unknown:
        raise checker.fail(f"[fmu]: unknown key(s) {', '.join(unknown)}")
    steps = table.get("steps_per_tick", 1)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise checker.fail(f"[fmu] steps_per_tick = {steps!r}: must be an integer >= 1")
    binding.steps_per_tick = steps
    valid = table.get("state_valid")
    if valid is not None:
        if checker.role != "operator":
            raise checker.fail("[fmu] state_valid is for an operator FMU")
        v = checker.variable(str(valid), "input", "fmu")
        if v.type != "Boolean":
            raise checker.fail(f"[fmu] state_valid: {valid} is {v.type}, not Boolean")
        binding.state_valid = str(valid)


def bind(fmu: Fmu, role: str, mapping: Mapping[str, Any] | None) -> Binding:
    """Check ``mapping`` (:func:`load_mapping`; None: by name) against ``fmu`` in ``role``
    and the DBC; the :class:`Binding`, or a :class:`MappingError` naming the problem."""
    where = str(mapping["path"]) if mapping is not None else f"{fmu.name} (matched by name)"
    checker = _Checker(fmu, role, where)
    doc = mapping if mapping is not None else _by_name(fmu, role)
    binding = Binding(role, [], [], {})
    _fmu_table(checker, doc.get("fmu", {}), binding)
    for table in ("inputs", "outputs"):
        for name, entry in _flatten_entries(doc.get(table, {})).items():
            getattr(binding, table).append(checker.link(name, entry, table))
    fed: dict[str, str] = {}
    for link in binding.outputs:
        if link.port.name in fed:
            raise checker.fail(
                f"[outputs] {link.port.name} is fed twice ({fed[link.port.name]}, "
                f"{link.variable.name})"
            )
        fed[link.port.name] = link.variable.name
    for signal, value in _flatten_values(doc.get("constants", {})).items():
        port, field_value = checker.constant(signal, value)
        if port.name in fed:
            raise checker.fail(f"[constants] {signal} is already fed by {fed[port.name]}")
        fed[port.name] = "a constant"
        binding.constants.setdefault(port.vector, {})[port.field] = field_value
    for name, value in _flatten_values(doc.get("parameters", {})).items():
        binding.parameters[name] = checker.parameter(name, value)
    if role == "plant":
        missing = [p.name for p in interface.state_ports() if p.name not in fed]
        if missing:
            how = "output or constant" if mapping is not None else "output of that name"
            raise checker.fail(
                f"no {how} for the state signal(s) {', '.join(missing)}"
                + ("" if mapping is not None else "; give a mapping file (--map)")
            )
    if role == "operator" and not any(link.port.vector == "controls" for link in binding.outputs):
        raise checker.fail("no FMU output drives any control signal")
    return binding
