"""``loaderbus fmu export``: the operator or the plant as an FMI 2.0 co-simulation FMU.

The FMU is built by pythonfmu from :mod:`loaderbus.fmu.slave` (copied in as the module
``loaderbus_slave``), with ``resources/`` holding copies of ``dbc``, ``operator_ecu``
and ``plant_ecu``, ``interface.json`` (the variables, the parameter values given at
export as their start values, the fingerprint of those sources) and
``requirements.txt`` (what the importer's Python needs besides the FMU);
``documentation/index.html`` says the same for people.

What runs where (:data:`PLATFORMS`, :data:`PYTHONS`, :data:`REQUIREMENTS`): the FMU
runs inside the importing tool's own CPython (pythonfmu's binaries for linux64 and
win64 load ``libpython``; a tool that is not itself Python must have libpython loaded,
e.g. ``LD_PRELOAD``), which must be 3.11 or newer (the model's sources) and have
cantools installed (the contract's DBC is read with it); nothing else, not loaderbus.
"""

from __future__ import annotations

import html
import json
import shutil
import sys
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from pythonfmu.builder import FmuBuilder

import dbc
import operator_ecu
import plant_ecu
from dbc import contract
from dbc.errors import BadInput
from dbc.parameters import parameter_meta, read_toml
from dbc.vectors import Controls, MachineState, OperatorStatus
from dbc.workplace import Workplace
from dbc.workplace import default_document as workplace_document
from loaderbus.fmu import interface, slave, units
from loaderbus.fmu.slave import SOURCE_SUFFIXES, Port, tree_digest
from operator_ecu.params import default_document as operator_document
from operator_ecu.params import operator_params
from plant_ecu.loader import WheelLoader
from plant_ecu.params import machine_document, machine_params

#: The module name the slave has inside the FMU (``resources/slavemodule.txt``).
SLAVE_MODULE = slave.SLAVE
#: pythonfmu's binaries that the FMU carries.
PLATFORMS = ("linux64", "win64")
#: The importer's Python.
PYTHONS = "CPython 3.11 to 3.13"
#: What the importer's Python must have installed (``resources/requirements.txt``).
REQUIREMENTS = ("cantools>=45.1,<46",)
#: The default experiment's stop time (s): about two short loading cycles.
STOP_TIME_S = 120.0

KINDS = ("operator", "plant")


class ExportError(BadInput):
    """An FMU could not be built as asked."""


@dataclass(frozen=True)
class Exported:
    """What :func:`export` wrote."""

    path: Path
    kind: str
    model_name: str
    inputs: int
    outputs: int
    parameters: int


def _version() -> str:
    try:
        return metadata.version("loaderbus")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _packages() -> dict[str, Path]:
    return {m.__name__: Path(str(m.__file__)).parent for m in (dbc, operator_ecu, plant_ecu)}


def requirements_text() -> str:
    return "".join(f"{r}\n" for r in REQUIREMENTS)


def runs_on() -> str:
    """One sentence: platforms, Python and what the importer needs."""
    return (
        f"Runs inside the importer's own {PYTHONS} on {' and '.join(PLATFORMS)} (pythonfmu "
        "binaries; a tool that is not itself Python must load libpython first, e.g. "
        f"LD_PRELOAD); that Python needs {', '.join(REQUIREMENTS)} (resources/"
        "requirements.txt: pip install -r it, or pythonfmu deploy -f THIS.fmu). The model's "
        "sources are inside; loaderbus need not be installed."
    )


def _values_of(ports: Iterable[Port], vector: Any) -> dict[str, Any]:
    return {p.name: p.to_fmu(getattr(vector, p.field)) for p in ports}


def operator_spec(
    operator: Mapping[str, Any], workplace: Mapping[str, Any], meta: Any
) -> dict[str, Any]:
    """``interface.json`` of an operator FMU (``meta``: (operator, workplace) units and
    sources by ``section.key``)."""
    operator_params(operator)  # every check, before anything is built
    Workplace.from_values(workplace)
    inputs, outputs = interface.operator_ports()
    start = {
        **_values_of(inputs, MachineState()),
        **_values_of((p for p in outputs if p.vector == "controls"), Controls()),
        **_values_of((p for p in outputs if p.vector == "status"), OperatorStatus()),
    }
    parameters = [
        *interface.parameter_entries("operator", operator, meta[0]),
        *interface.parameter_entries("workplace", workplace, meta[1]),
    ]
    return _spec(
        "operator",
        "LoaderbusOperator",
        "R. Filla's event-driven wheel loader operator (loaderbus): machine state in, "
        "controls, phase and cycle count out; one decision per DBC tick.",
        inputs,
        outputs,
        start,
        parameters,
        {"operator": dict(operator), "workplace": dict(workplace)},
    )


def plant_spec(
    machine: Mapping[str, Any], workplace: Mapping[str, Any], meta: Any
) -> dict[str, Any]:
    """``interface.json`` of a plant FMU (``meta``: (machine, workplace) units and
    sources)."""
    site = Workplace.from_values(workplace)
    loader = WheelLoader(machine_params(machine), site)
    inputs, outputs = interface.plant_ports()
    start = {**_values_of(inputs, Controls()), **_values_of(outputs, loader.state())}
    parameters = [
        *interface.parameter_entries("machine", machine, meta[0]),
        *interface.parameter_entries("workplace", workplace, meta[1]),
    ]
    return _spec(
        "plant",
        "LoaderbusPlant",
        "The loaderbus wheel loader (engine, torque converter, transmission, driveline, "
        "articulated frames, working hydraulics, bucket, pile and receiver): controls in, "
        "the machine state its ECUs report on the bus out.",
        inputs,
        outputs,
        start,
        parameters,
        {"machine": dict(machine), "workplace": dict(workplace)},
    )


def _spec(
    kind: str,
    model_name: str,
    summary: str,
    inputs: Iterable[Port],
    outputs: Iterable[Port],
    start: Mapping[str, Any],
    parameters: list[dict[str, Any]],
    config: Mapping[str, Any],
) -> dict[str, Any]:
    inputs, outputs = list(inputs), list(outputs)
    used = {p.unit for p in (*inputs, *outputs) if p.unit and p.type == "Real"}
    used |= {str(e["unit"]) for e in parameters if e["unit"] and e["type"] == "Real"}
    return {
        "kind": kind,
        "model_name": model_name,
        "description": f"{summary} {runs_on()}",
        "version": _version(),
        "tick_s": contract.tick_period_s(),
        "stop_time": STOP_TIME_S,
        "inputs": [p.to_dict() for p in inputs],
        "outputs": [p.to_dict() for p in outputs],
        "start": dict(start),
        "parameters": [{k: v for k, v in e.items() if k != "start"} for e in parameters],
        "config": json.loads(json.dumps(config)),
        "unit_definitions": {u: units.base_unit(u) for u in sorted(used)},
        "bundle": {
            slave.SLAVE: tree_digest(Path(slave.__file__)),
            **{name: tree_digest(path) for name, path in _packages().items()},
        },
    }


def _copy_package(src: Path, dst: Path) -> None:
    for f in src.rglob("*"):
        if f.is_file() and f.suffix in SOURCE_SUFFIXES and "__pycache__" not in f.parts:
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, target)


def documentation_html(spec: Mapping[str, Any]) -> str:
    """``documentation/index.html``: what the FMU is and what it needs."""

    def rows(entries: Iterable[Mapping[str, Any]]) -> str:
        return "".join(
            f"<tr><td><code>{html.escape(e['name'])}</code></td><td>{e['type']}</td>"
            f"<td>{html.escape(e['unit'])}</td><td>{html.escape(e['description'])}</td></tr>"
            for e in entries
        )

    head = "<tr><th>name</th><th>type</th><th>unit</th><th>description</th></tr>"
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{spec['model_name']}</title>"
        f"</head><body><h1>{spec['model_name']} (loaderbus {spec['version']})</h1>"
        f"<p>{html.escape(spec['description'])}</p>"
        f"<p>Communication step: the DBC tick, {spec['tick_s']} s.</p>"
        f"<h2>Inputs</h2><table>{head}{rows(spec['inputs'])}</table>"
        f"<h2>Outputs</h2><table>{head}{rows(spec['outputs'])}</table>"
        f"<p>{len(spec['parameters'])} parameters (fixed; see modelDescription.xml).</p>"
        "</body></html>\n"
    )


def build(spec: Mapping[str, Any], output: str | Path) -> Path:
    """Build the FMU of ``spec`` at ``output`` with pythonfmu."""
    output = Path(output)
    if output.suffix != ".fmu":
        raise ExportError(f"{output}: the FMU's file name must end in .fmu")
    if not output.parent.is_dir():
        raise ExportError(f"{output.parent}: no such directory")
    with tempfile.TemporaryDirectory(prefix="loaderbus-fmu-") as tmp:
        src = Path(tmp) / "src"
        docs = Path(tmp) / "documentation"
        src.mkdir()
        docs.mkdir()
        script = src / f"{SLAVE_MODULE}.py"
        shutil.copy2(Path(slave.__file__), script)
        for name, path in _packages().items():
            _copy_package(path, src / name)
        (src / slave.INTERFACE_FILE).write_text(json.dumps(spec, indent=1), encoding="utf-8")
        (src / "requirements.txt").write_text(requirements_text(), encoding="utf-8")
        (docs / "index.html").write_text(documentation_html(spec), encoding="utf-8")
        project = [src / n for n in _packages()]
        project += [src / slave.INTERFACE_FILE, src / "requirements.txt"]
        path_before = list(sys.path)
        try:
            built = FmuBuilder.build_FMU(
                script, dest=output, project_files=project, documentation_folder=docs
            )
        finally:
            # pythonfmu imports the script from the temporary folder and leaves it on
            # sys.path and in sys.modules: undo both (a later FMU loads its own copy)
            sys.path[:] = path_before
            sys.modules.pop(SLAVE_MODULE, None)
    return Path(built)


def export(
    kind: str,
    output: str | Path,
    values: Mapping[str, Any],
    workplace: Mapping[str, Any],
    *,
    own_file: str | Path | None = None,
    workplace_file: str | Path | None = None,
) -> Exported:
    """Export the ``operator`` or the ``plant`` with ``values`` (its own parameters:
    ``load_operator()`` / ``load_machine()``) on ``workplace`` (plain values) as an FMU
    at ``output``; ``own_file``/``workplace_file`` are where units and sources are read
    (default: the packaged files)."""
    if kind not in KINDS:
        raise ExportError(f"unknown FMU kind {kind!r}: one of {', '.join(KINDS)}")
    site_doc = workplace_document() if workplace_file is None else read_toml(workplace_file)
    if kind == "operator":
        own_doc = operator_document() if own_file is None else read_toml(own_file)
        spec = operator_spec(values, workplace, (parameter_meta(own_doc), parameter_meta(site_doc)))
    else:
        own_doc = machine_document(own_file)
        spec = plant_spec(values, workplace, (parameter_meta(own_doc), parameter_meta(site_doc)))
    path = build(spec, output)
    return Exported(
        path,
        kind,
        str(spec["model_name"]),
        len(spec["inputs"]) + (1 if kind == "operator" else 0),
        len(spec["outputs"]),
        len(spec["parameters"]),
    )
