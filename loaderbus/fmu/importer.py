"""An FMI 2.0 co-simulation FMU loaded with fmpy, checked before anything runs.

:func:`open_fmu` reads and checks the FMU (a readable FMI 2.0 FMU with co-simulation and
a binary for this platform; a model-exchange-only FMU or a broken file is a
:class:`FmuError`, one line); :meth:`Fmu.start` instantiates and initialises it (a
failure there is an :class:`FmuError` too, with the FMU's own last error message);
values are read and written by variable name through :class:`Access` objects prepared
once (one FMI call per type and direction per step).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import fmpy
from fmpy import fmi2
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription, ScalarVariable, read_model_description

from dbc.errors import BadInput

#: FMI 2.0 types loaderbus reads and writes.
NUMERIC = ("Real", "Integer", "Enumeration", "Boolean")


class FmuError(BadInput):
    """An FMU that cannot be used (broken, not co-simulation, failed to start, ...)."""


@dataclass(frozen=True)
class Variable:
    """One FMU variable as the model description declares it."""

    name: str
    type: str  # Real | Integer | Enumeration | Boolean | String
    causality: str
    variability: str
    unit: str
    vr: int
    description: str


def _unit_of(v: ScalarVariable) -> str:
    if v.unit:
        return str(v.unit)
    declared = getattr(v, "declaredType", None)
    return str(getattr(declared, "unit", "") or "") if declared is not None else ""


def _fmi_version(path: Path) -> str:
    """The ``fmiVersion`` of the FMU's model description (FmuError when there is none)."""
    try:
        with zipfile.ZipFile(path) as z:
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
    except KeyError:
        raise FmuError(f"{path}: not an FMU (no modelDescription.xml)") from None
    except ElementTree.ParseError as e:
        raise FmuError(f"{path}: not a readable FMU: modelDescription.xml: {e}") from None
    return str(root.get("fmiVersion", "?"))


def read_description(path: str | Path) -> ModelDescription:
    """The FMU's model description, checked: FMI 2.0 with co-simulation, a binary for this
    platform. :class:`FmuError` (one line) otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FmuError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path}: not an FMU (not a zip archive)")
    version = _fmi_version(path)
    if version != "2.0":
        raise FmuError(f"{path}: FMI {version}; only FMI 2.0 co-simulation FMUs are supported")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises plain exceptions for a bad archive or XML
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise FmuError(f"{path}: not a readable FMU: {first}") from e
    if md.fmiVersion != "2.0":
        raise FmuError(
            f"{path}: FMI {md.fmiVersion}; only FMI 2.0 co-simulation FMUs are supported"
        )
    if md.coSimulation is None:
        raise FmuError(
            f"{path}: a model-exchange-only FMU; loaderbus needs a co-simulation FMU "
            "(one that brings its own solver)"
        )
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        have = ", ".join(p for p in platforms if p not in ("c-code",)) or "none"
        raise FmuError(f"{path}: no binary for {fmpy.platform} (it has: {have})")
    return md


class _Log:
    """The FMU's log messages (the last ones are kept for error lines)."""

    def __init__(self, keep: int = 50) -> None:
        self.keep = keep
        self.lines: list[tuple[int, str]] = []

    def __call__(self, env: Any, instance: Any, status: int, category: Any, message: Any) -> None:
        text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
        self.lines.append((int(status), text))
        del self.lines[: -self.keep]

    def last_error(self) -> str:
        """The last line of the last error (or warning) message: for a Python FMU that is
        the exception itself."""
        for status, text in reversed(self.lines):
            if status >= fmi2.fmi2Warning:
                lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
                if lines:
                    return lines[-1]
        return ""


class Access:
    """Reads or writes a fixed list of variables in one FMI call per type."""

    def __init__(self, fmu: Fmu, names: Sequence[str]) -> None:
        self.fmu = fmu
        self.names = list(names)
        self.groups: dict[str, tuple[list[int], list[int]]] = {}  # type -> (positions, vrs)
        for i, name in enumerate(self.names):
            v = fmu.variable(name)
            kind = "Integer" if v.type == "Enumeration" else v.type
            positions, vrs = self.groups.setdefault(kind, ([], []))
            positions.append(i)
            vrs.append(v.vr)

    def get(self) -> list[Any]:
        out: list[Any] = [None] * len(self.names)
        slave = self.fmu.slave
        for kind, (positions, vrs) in self.groups.items():
            if kind == "Real":
                values: Sequence[Any] = slave.getReal(vrs)
            elif kind == "Integer":
                values = slave.getInteger(vrs)
            elif kind == "Boolean":
                values = [bool(b) for b in slave.getBoolean(vrs)]
            else:
                values = [s.decode() if isinstance(s, bytes) else s for s in slave.getString(vrs)]
            for i, value in zip(positions, values, strict=True):
                out[i] = value
        return out

    def set(self, values: Sequence[Any]) -> None:
        slave = self.fmu.slave
        for kind, (positions, vrs) in self.groups.items():
            chunk = [values[i] for i in positions]
            if kind == "Real":
                slave.setReal(vrs, [float(v) for v in chunk])
            elif kind == "Integer":
                slave.setInteger(vrs, [int(v) for v in chunk])
            elif kind == "Boolean":
                slave.setBoolean(vrs, [bool(v) for v in chunk])
            else:
                slave.setString(vrs, [str(v) for v in chunk])


class Fmu:
    """A checked FMU; :meth:`start` instantiates it, :meth:`close` frees everything."""

    def __init__(self, path: str | Path, instance_name: str = "loaderbus") -> None:
        self.path = Path(path)
        self.md = read_description(self.path)
        self.instance_name = instance_name
        self.variables: dict[str, Variable] = {
            v.name: Variable(
                v.name,
                v.type,
                str(v.causality or "local"),
                str(v.variability or "continuous"),
                _unit_of(v),
                int(v.valueReference),
                str(v.description or ""),
            )
            for v in self.md.modelVariables
        }
        self.unzipdir: str | None = None
        self.slave: Any = None
        self.log = _Log()
        self._callbacks: Any = None

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def default_step(self) -> float | None:
        de = self.md.defaultExperiment
        return float(de.stepSize) if de is not None and de.stepSize is not None else None

    def variable(self, name: str) -> Variable:
        try:
            return self.variables[name]
        except KeyError:
            raise FmuError(f"{self.name} has no variable {name!r}") from None

    def access(self, names: Sequence[str]) -> Access:
        return Access(self, names)

    def _fail(self, what: str, exc: BaseException) -> FmuError:
        reason = self.log.last_error() or str(exc).strip().splitlines()[0]
        return FmuError(f"{self.name}: {what}: {reason}")

    def start(self, parameters: Mapping[str, Any] | None = None, start_time: float = 0.0) -> Fmu:
        """Instantiate, set ``parameters`` (by name), initialise; FmuError on a failure."""
        assert self.slave is None, "started twice"
        self.unzipdir = tempfile.mkdtemp(prefix="loaderbus-fmu-")
        try:
            fmpy.extract(str(self.path), self.unzipdir)
            callbacks = fmi2.fmi2CallbackFunctions()
            callbacks.logger = fmi2.fmi2CallbackLoggerTYPE(self.log)
            callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
            callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
            addLoggerProxy(byref(callbacks))
            self._callbacks = callbacks
            slave = fmi2.FMU2Slave(
                guid=self.md.guid,
                unzipDirectory=self.unzipdir,
                modelIdentifier=self.md.coSimulation.modelIdentifier,
                instanceName=self.instance_name,
            )
        except Exception as e:
            self.close()
            raise self._fail("cannot be loaded", e) from e
        try:
            slave.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as e:
            with contextlib.suppress(Exception):
                slave.freeLibrary()
            self.close()
            raise self._fail("cannot be instantiated", e) from e
        self.slave = slave
        try:
            slave.setupExperiment(startTime=start_time)
            if parameters:
                self.access(list(parameters)).set(list(parameters.values()))
            slave.enterInitializationMode()
            slave.exitInitializationMode()
        except FmuError:
            self.close()
            raise
        except Exception as e:
            self.close()
            raise self._fail("cannot be initialised", e) from e
        return self

    def do_step(self, t: float, h: float) -> None:
        try:
            self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except Exception as e:
            raise self._fail(f"doStep at t = {t:.3f} s failed", e) from e

    def close(self) -> None:
        """Terminate and free the instance, remove the extracted files (idempotent)."""
        slave, self.slave = self.slave, None
        if slave is not None:
            with contextlib.suppress(Exception):
                slave.terminate()
            with contextlib.suppress(Exception):
                slave.freeInstance()
        if self.unzipdir is not None:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None

    def __enter__(self) -> Fmu:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_fmu(path: str | Path, instance_name: str = "loaderbus") -> Fmu:
    """:class:`Fmu` of ``path``, checked (not started)."""
    return Fmu(path, instance_name)
