"""The FMI 2.0 co-simulation slave inside every FMU loaderbus exports (pythonfmu).

This file is copied into the FMU as the top-level module ``loaderbus_slave`` and runs in
the importing tool's own Python, next to copies of ``dbc``, ``operator_ecu`` and
``plant_ecu`` (the FMU's ``resources/``). So it imports only the standard library,
``pythonfmu`` (bundled by pythonfmu itself) and those three packages -- never
``loaderbus`` -- and everything FMU-specific comes from ``resources/interface.json``,
written by :mod:`loaderbus.fmu.export`: which model (``kind``), the variables with their
DBC names, units and descriptions, the parameter values, and the fingerprint of the
bundled sources.

Two kinds:

- ``operator``: inputs are the machine state the operator perceives over the bus (the
  DBC's state signals) and ``machine_state_valid``; outputs the controls, the phase and
  the cycle count. ``doStep(t, h)`` is one decision step on the inputs at ``t``
  (``OperatorModel.step(t, seen)``, or ``seen = None`` while ``machine_state_valid`` is
  false); its outputs hold over the step, as the operator ECU's frames do.
- ``plant``: inputs are the controls, outputs the machine state; ``doStep(t, h)``
  advances the wheel loader by ``h`` with the inputs held (``WheelLoader.step``).

Parameters (``operator.style.reaction_time``, ``workplace.layout.b``,
``machine.engine.high_idle``, ``machine.engine.torque_curve_nm[3]``, ...) are fixed: set
them before ``fmi2ExitInitializationMode``, where the model is built (a bad value fails
there, with the reason in the FMU's log).

A process that already imported other ``dbc``/``operator_ecu``/``plant_ecu`` sources
than the bundled ones (another loaderbus version, or another loaderbus FMU of another
version) cannot run this FMU: Python keeps one module per name. Instantiation checks the
fingerprint and refuses with the reason instead of running foreign code.
"""

from __future__ import annotations

import copy
import hashlib
import json
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import (
    Boolean,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.default_experiment import DefaultExperiment

from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace
from operator_ecu.model import OperatorModel
from plant_ecu.loader import WheelLoader
from plant_ecu.params import machine_params

#: The file in ``resources/`` that describes the FMU (see the module docstring).
INTERFACE_FILE = "interface.json"
#: The first-party packages every loaderbus FMU carries.
BUNDLED = ("dbc", "operator_ecu", "plant_ecu")
#: The files of a package that count for its fingerprint.
SOURCE_SUFFIXES = (".py", ".toml", ".dbc")
#: The operator's input that says whether the machine state is valid (the bus ECU's view).
STATE_VALID = "machine_state_valid"


def tree_digest(root: Path) -> str:
    """SHA-256 over a package's sources (relative path and bytes, sorted by path), or
    over one module's file."""
    h = hashlib.sha256()
    if root.is_file():
        h.update(root.read_bytes())
        return h.hexdigest()
    files = sorted(
        p
        for p in root.rglob("*")
        if p.is_file() and p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts
    )
    for p in files:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


#: The digest of this module's own source (what ``interface.json`` names ``SLAVE``).
SLAVE = "loaderbus_slave"
OWN_DIGEST = tree_digest(Path(__file__))
#: The attribute a checked module is stamped with (its directory may be gone later: the
#: FMU that brought it was freed, its files removed).
STAMP = "_loaderbus_fmu_digest"


def bundle_problem(resources: Path, digests: Mapping[str, str]) -> str | None:
    """Why the modules this process runs are not the ones the FMU bundles, or None (then
    they are stamped as checked)."""
    checked = []
    for name, digest in digests.items():
        if name == SLAVE:
            if digest != OWN_DIGEST:
                return (
                    "this process already runs another version of loaderbus's FMU slave (from "
                    "another loaderbus FMU): run this FMU in a process of its own"
                )
            continue
        module = sys.modules.get(name)
        if module is None or module.__file__ is None:
            continue  # not imported: the bundled copy will be (resources lead sys.path)
        stamped = getattr(module, STAMP, None)
        where = Path(module.__file__).resolve().parent
        found = stamped or (tree_digest(where) if where.is_dir() else None)
        if found != digest:
            return (
                f"this process already imported another version of {name!r} (from {where}); "
                "the FMU bundles its own: run it in a process without that version"
            )
        checked.append(module)
    for module in checked:
        setattr(module, STAMP, digests[module.__name__])
    return None


# --------------------------------------------------------------------------- ports


@dataclass(frozen=True)
class Port:
    """One FMU variable carrying one field of a DBC vector (``Controls``,
    ``MachineState``, ``OperatorStatus``), in the DBC signal's unit.

    ``kind`` is the carrier's (``dbc.signals``) or ``lever`` (a BJM1 axis: signed %).
    FMU value = field x ``scale`` for Real kinds; the DBC raw value of the name for
    ``name`` kinds (``names``: raw -> name); the field as it is otherwise.
    """

    name: str
    field: str
    vector: str  # "state" | "controls" | "status"
    type: str  # "Real" | "Integer" | "Boolean"
    unit: str
    kind: str
    scale: float = 1.0
    names: tuple[tuple[int, str], ...] = ()
    description: str = ""

    def to_fmu(self, value: Any) -> float | int | bool:
        """The FMU value of a field value."""
        if self.type == "Boolean":
            return bool(value)
        if self.kind == "name":
            return next((raw for raw, n in self.names if n == value), 0)
        if self.type == "Integer":
            return int(value)
        if self.kind == "angle":
            return (float(value) + 180.0) % 360.0 - 180.0
        if self.kind == "magnitude":
            return abs(float(value)) * self.scale
        return float(value) * self.scale

    def from_fmu(self, value: Any) -> Any:
        """The field value of an FMU value."""
        if self.type == "Boolean":
            return bool(value)
        if self.kind == "name":
            default = "NONE" if self.vector == "state" else "NOT_AVAILABLE"
            return next((n for raw, n in self.names if raw == int(value)), default)
        if self.type == "Integer":
            return int(value)
        return float(value) / self.scale

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "field": self.field,
            "vector": self.vector,
            "type": self.type,
            "unit": self.unit,
            "kind": self.kind,
            "scale": self.scale,
            "names": [list(n) for n in self.names],
            "description": self.description,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Port:
        return cls(
            name=str(d["name"]),
            field=str(d["field"]),
            vector=str(d["vector"]),
            type=str(d["type"]),
            unit=str(d["unit"]),
            kind=str(d["kind"]),
            scale=float(d["scale"]),
            names=tuple((int(r), str(n)) for r, n in d["names"]),
            description=str(d["description"]),
        )


def state_of(ports: Iterable[Port], values: Mapping[str, Any]) -> MachineState:
    """The machine state from the FMU values of its ports."""
    return MachineState(**{p.field: p.from_fmu(values[p.name]) for p in ports})


def controls_of(ports: Iterable[Port], values: Mapping[str, Any]) -> Controls:
    """The controls from the FMU values of their ports."""
    return Controls(**{p.field: p.from_fmu(values[p.name]) for p in ports})


# --------------------------------------------------------------------------- the slave

_TYPES: dict[str, Callable[..., Any]] = {
    "Real": Real,
    "Integer": Integer,
    "Boolean": Boolean,
    "String": String,
}
_CAUSALITY = {
    "input": Fmi2Causality.input,
    "output": Fmi2Causality.output,
    "parameter": Fmi2Causality.parameter,
}


def _set_path(tree: dict[str, Any], path: list[Any], value: Any) -> None:
    node: Any = tree
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _get_path(tree: Mapping[str, Any], path: list[Any]) -> Any:
    node: Any = tree
    for key in path:
        node = node[key]
    return node


class LoaderbusSlave(Fmi2Slave):
    """An operator or plant FMU of loaderbus (which one: ``interface.json``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        resources = Path(str(self.resources))
        spec = json.loads((resources / INTERFACE_FILE).read_text(encoding="utf-8"))
        problem = bundle_problem(resources, spec["bundle"])
        if problem is not None:
            raise RuntimeError(problem)
        self.kind: str = spec["kind"]
        self.modelName = spec["model_name"]
        self.description = spec["description"]
        self.author = "loaderbus"
        self.version = spec["version"]
        self.license = "MIT"
        self.default_experiment = DefaultExperiment(
            start_time=0.0, stop_time=spec["stop_time"], step_size=spec["tick_s"]
        )
        self.units: dict[str, str] = {}
        self.unit_definitions: dict[str, dict[str, str]] = spec["unit_definitions"]
        self.config: dict[str, Any] = copy.deepcopy(spec["config"])
        self.values: dict[str, Any] = {}
        self.inputs = [Port.from_dict(d) for d in spec["inputs"]]
        self.outputs = [Port.from_dict(d) for d in spec["outputs"]]
        self.operator: OperatorModel | None = None
        self.loader: WheelLoader | None = None
        for p in self.inputs:
            self.values[p.name] = spec["start"][p.name]
            self._register(p.name, p.type, "input", p.unit, p.description)
        if self.kind == "operator":
            self.values[STATE_VALID] = True
            self._register(
                STATE_VALID,
                "Boolean",
                "input",
                "",
                "false: the machine state is missing or invalid (the operator holds the "
                "machine: neutral, brakes on, and re-enters the interrupted phase later)",
            )
        for p in self.outputs:
            self.values[p.name] = spec["start"][p.name]
            self._register(p.name, p.type, "output", p.unit, p.description)
        for par in spec["parameters"]:
            self._register_parameter(par)

    # ------------------------------------------------------------------ variables
    def _register(self, name: str, type_: str, causality: str, unit: str, doc: str) -> None:
        values = self.values
        if unit and type_ == "Real":
            self.units[name] = unit

        def get() -> Any:
            return values[name]

        def put(value: Any) -> None:
            if causality == "output":
                raise TypeError(f"{name} is an output")
            values[name] = value

        var = _TYPES[type_](
            name,
            causality=_CAUSALITY[causality],
            variability=Fmi2Variability.continuous if type_ == "Real" else Fmi2Variability.discrete,
            initial=Fmi2Initial.exact if causality == "output" else None,
            description=doc,
            getter=get,
            setter=put,
        )
        self.register_variable(var, nested=False)

    def _register_parameter(self, par: Mapping[str, Any]) -> None:
        config, path, name = self.config, list(par["path"]), str(par["name"])
        if par.get("unit") and par["type"] == "Real":
            self.units[name] = str(par["unit"])

        def get() -> Any:
            return _get_path(config, path)

        def put(value: Any) -> None:
            _set_path(config, path, value)

        var = _TYPES[par["type"]](
            name,
            causality=Fmi2Causality.parameter,
            variability=Fmi2Variability.fixed,
            initial=Fmi2Initial.exact,
            description=str(par.get("description", "")),
            getter=get,
            setter=put,
        )
        self.register_variable(var, nested=False)

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's model description, with units (``<UnitDefinitions>``, each Real's
        ``unit``) and the outputs' dependencies (none: they change only in doStep)."""
        root = super().to_xml(model_options or {})
        for sv in root.iter("ScalarVariable"):
            unit = self.units.get(str(sv.get("name")))
            real = sv.find("Real")
            if unit and real is not None:
                real.set("unit", unit)
        for unknown in root.iter("Unknown"):
            unknown.set("dependencies", "")
        if self.units:
            position = [c.tag for c in root].index("CoSimulation") + 1
            used = {u: self.unit_definitions.get(u, {}) for u in self.units.values()}
            root.insert(position, unit_definitions_element(used))
        return root

    # ------------------------------------------------------------------ FMI
    def exit_initialization_mode(self) -> None:
        site = Workplace.from_values(self.config["workplace"])
        if self.kind == "operator":
            self.operator = OperatorModel(self.config["operator"], site)
        else:
            self.loader = WheelLoader(machine_params(self.config["machine"]), site)
            self._write_state()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.operator is not None:
            seen = state_of(self.inputs, self.values) if self.values[STATE_VALID] else None
            controls = self.operator.step(current_time, seen)
            status = self.operator.status
            for p in self.outputs:
                source = status if p.vector == "status" else controls
                self.values[p.name] = p.to_fmu(getattr(source, p.field))
        elif self.loader is not None:
            self.loader.step(controls_of(self.inputs, self.values), step_size)
            self._write_state()
        return True

    def _write_state(self) -> None:
        assert self.loader is not None
        state = self.loader.state()
        for p in self.outputs:
            self.values[p.name] = p.to_fmu(getattr(state, p.field))


def unit_definitions_element(units: Mapping[str, Mapping[str, str]]) -> Element:
    """``<UnitDefinitions>``: every unit by name, with its ``<BaseUnit>`` (SI exponents,
    factor, offset) when the export knew it (see :mod:`loaderbus.fmu.units`)."""
    root = Element("UnitDefinitions")
    for name in sorted(units):
        unit = SubElement(root, "Unit", {"name": name})
        if units[name]:
            SubElement(unit, "BaseUnit", dict(units[name]))
    return root
