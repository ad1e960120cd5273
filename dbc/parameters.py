"""Parameter files: TOML where every parameter carries its value, unit and source.

A parameter is a TOML table with the keys ``value``, ``unit``, ``source`` (which may say
``"estimate: ..."``) and, for a number or an array of numbers, ``range``: the physically
plausible ``[lowest, highest]`` (inclusive, in ``unit``; every element of an array)::

    [engine]
    rated_power = { value = 220.0, unit = "kW", range = [50.0, 1000.0], source = "class typical" }

:func:`load_parameters` returns the plain values (``cfg["engine"]["rated_power"] == 220.0``);
:func:`parameter_meta` returns the units and sources. ``--set section.key=value`` overrides
(:func:`apply_overrides`) take TOML literals (``1.5``, ``true``, ``[1, 2]``, ``"text"``) or a
bare word as a string (``nan``, ``NaN``, ``inf`` and ``-Infinity`` in any case are the
floats, and then refused by the range). An unknown key is an error, never silently added.
:func:`parameter_ranges` reads the ranges of a document and :func:`check_ranges` refuses a
value outside its range in one line naming the key, the value and the allowed range.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from dbc import files
from dbc.errors import BadInput

PARAM_KEYS = frozenset({"value", "unit", "source", "range"})


class ConfigError(BadInput):
    """A parameter file or an override is invalid; the message says which and why."""


def is_parameter(node: Any) -> bool:
    return isinstance(node, Mapping) and "value" in node and set(node) <= PARAM_KEYS


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file (a regular file of bounded size, UTF-8) as a document; one
    :class:`ConfigError` line naming the file otherwise."""
    try:
        text = files.read_text(path, "TOML file")
    except BadInput as e:
        raise ConfigError(str(e)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {' '.join(str(e).split())}") from e


def _values(node: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, sub in node.items():
        if is_parameter(sub):
            out[key] = copy.deepcopy(sub["value"])
        elif isinstance(sub, Mapping):
            out[key] = _values(sub)
        else:
            out[key] = copy.deepcopy(sub)
    return out


def load_parameters(doc: Mapping[str, Any]) -> dict[str, Any]:
    """Plain values of a parameter document (nested tables kept, parameters unwrapped)."""
    return _values(doc)


def parameter_meta(doc: Mapping[str, Any], prefix: str = "") -> dict[str, tuple[str, str]]:
    """``{"section.key": (unit, source)}`` for every parameter; missing parts are ``""``."""
    out: dict[str, tuple[str, str]] = {}
    for key, sub in doc.items():
        name = f"{prefix}{key}"
        if is_parameter(sub):
            out[name] = (str(sub.get("unit", "")), str(sub.get("source", "")))
        elif isinstance(sub, Mapping):
            out.update(parameter_meta(sub, prefix=f"{name}."))
    return out


#: Spellings of the non-finite floats taken as numbers (then refused by the ranges).
_NON_FINITE = {
    "nan": math.nan,
    "+nan": math.nan,
    "-nan": math.nan,
    "inf": math.inf,
    "+inf": math.inf,
    "infinity": math.inf,
    "+infinity": math.inf,
    "-inf": -math.inf,
    "-infinity": -math.inf,
}


def parse_literal(text: str) -> Any:
    """A TOML literal (number, bool, array, quoted string), or the bare text as a string;
    ``nan``/``NaN``/``inf``/``-Infinity`` (any case) are floats."""
    special = _NON_FINITE.get(text.strip().lower())
    if special is not None:
        return special
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_set(item: str) -> tuple[list[str], Any]:
    """Split ``section.key=value`` into its path and parsed value."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    return key.split("."), parse_literal(raw.strip())


def apply_overrides(values: Mapping[str, Any], sets: Iterable[str]) -> dict[str, Any]:
    """A copy of ``values`` with every ``section.key=value`` applied; unknown keys are errors."""
    out = copy.deepcopy(dict(values))
    for item in sets:
        path, new = parse_set(item)
        set_value(out, path, new, label=f"--set {item!r}")
    return out


def apply_mapping(
    values: Mapping[str, Any], updates: Mapping[str, Any], label: str
) -> dict[str, Any]:
    """A copy of ``values`` updated from a nested mapping (a scenario file's table).

    Leaves may be plain values or ``{ value, unit, source }`` parameters; unknown keys are
    errors.
    """
    out = copy.deepcopy(dict(values))
    for path, new in flatten(updates):
        set_value(out, path, new, label=f"{label}: {'.'.join(path)}")
    return out


def flatten(node: Mapping[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[list[str], Any]]:
    """``[(path, value)]`` of every leaf; a parameter table counts as one leaf (its value)."""
    out: list[tuple[list[str], Any]] = []
    for key, sub in node.items():
        path = (*prefix, key)
        if is_parameter(sub):
            out.append((list(path), sub["value"]))
        elif isinstance(sub, Mapping):
            out.extend(flatten(sub, path))
        else:
            out.append((list(path), sub))
    return out


def set_value(values: dict[str, Any], path: Sequence[str], new: Any, label: str) -> None:
    """Set one existing parameter in place, type-checked against its current value."""
    node: Any = values
    for i, part in enumerate(path[:-1]):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{label}: no section {'.'.join(path[: i + 1])!r}")
        node = node[part]
    leaf = path[-1]
    if not isinstance(node, dict) or leaf not in node:
        raise ConfigError(f"{label}: no parameter {'.'.join(path)!r}")
    node[leaf] = _coerce(label, node[leaf], new)


def _coerce(label: str, old: Any, new: Any) -> Any:
    if isinstance(old, bool):
        if not isinstance(new, bool):
            raise ConfigError(f"{label}: expected true or false, got {new!r}")
        return new
    if isinstance(old, float | int):
        if isinstance(new, bool) or not isinstance(new, int | float):
            raise ConfigError(f"{label}: expected a number, got {new!r}")
        return float(new) if isinstance(old, float) else new
    if isinstance(old, list) and not isinstance(new, list):
        raise ConfigError(f"{label}: expected an array like [1.0, 2.0], got {new!r}")
    if isinstance(old, dict):
        raise ConfigError(f"{label}: a section, not a parameter")
    return new


# --- typed sections -------------------------------------------------------------------------
#
# A model reads its parameters as attributes of frozen dataclasses, validated once when
# they are built from the plain values (never ``float(params["x"]["y"])`` in model code)::
#
#     @dataclass(frozen=True)
#     class Engine(Section):
#         rated_power: float = param("kW")
#
#     @dataclass(frozen=True)
#     class Machine(Section):
#         engine: Engine
#
#     machine = Machine.from_values(load_parameters(doc))   # ConfigError: one line
#
# Field types: float (ints accepted; NaN and infinities refused), int, bool, str, a
# ``Literal[...]`` of strings, ``tuple[float, ...]`` (from a TOML array),
# ``tuple[tuple[float, ...], ...]`` (a table of rows), and a nested Section (a TOML
# table). :func:`check_units` compares each field's declared unit with the file's.


def param(unit: str, *, doc: str = "") -> Any:
    """A parameter field: ``unit`` (as the file must state it) and a short ``doc``."""
    return dataclasses.field(metadata={"unit": unit, "doc": doc})


SectionT = TypeVar("SectionT", bound="Section")


class Section:
    """Base of the frozen dataclasses that hold one table of a parameter file."""

    @classmethod
    def from_values(cls: type[SectionT], values: Mapping[str, Any], where: str = "") -> SectionT:
        """Build from plain values (:func:`load_parameters`), checking every type; a
        missing, unknown or mistyped parameter is a :class:`ConfigError` naming it."""
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where or cls.__name__}: expected a table, got {values!r}")
        assert dataclasses.is_dataclass(cls)
        hints = typing.get_type_hints(cls)
        fields = dataclasses.fields(cls)
        names = {f.name for f in fields}
        unknown = sorted(set(values) - names)
        if unknown:
            what = ", ".join(_join(where, u) for u in unknown)
            raise ConfigError(f"unknown parameter(s) {what}")
        kwargs: dict[str, Any] = {}
        for f in fields:
            name = _join(where, f.name)
            if f.name not in values:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    raise ConfigError(f"missing parameter {name}")
                continue
            kwargs[f.name] = _typed(hints[f.name], values[f.name], name)
        return cls(**kwargs)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _typed(tp: Any, value: Any, name: str) -> Any:
    if isinstance(tp, type) and issubclass(tp, Section):
        return tp.from_values(value, name)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            allowed = ", ".join(repr(c) for c in choices)
            raise ConfigError(f"{name} = {value!r}: must be one of {allowed}")
        return value
    if origin is tuple:
        return _typed_tuple(typing.get_args(tp), value, name)
    check = _SCALARS.get(tp)
    if check is None:
        raise TypeError(f"{name}: unsupported parameter type {tp!r}")  # a schema bug
    return check(value, name)


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(f"{name} = {value!r}: must be a finite number")
    return out


def _integer(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name}: expected an integer, got {value!r}")
    return value


def _flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: expected true or false, got {value!r}")
    return value


def _text(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{name}: expected a string, got {value!r}")
    return value


_SCALARS: dict[Any, Any] = {float: _number, int: _integer, bool: _flag, str: _text}


def _typed_tuple(args: tuple[Any, ...], value: Any, name: str) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{name}: expected an array, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_typed(args[0], v, f"{name}[{i}]") for i, v in enumerate(value))
    if len(args) != len(value):
        raise ConfigError(f"{name}: expected {len(args)} values, got {len(value)}")
    return tuple(
        _typed(a, v, f"{name}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
    )


def check_units(cls: type[Section], doc: Mapping[str, Any], where: str = "") -> list[str]:
    """Where a parameter document's units differ from ``cls``'s declared ones: one line
    each (``engine.rated_power: file says kW, model reads W``); [] when they all agree."""
    assert dataclasses.is_dataclass(cls)
    hints = typing.get_type_hints(cls)
    problems: list[str] = []
    for f in dataclasses.fields(cls):
        name = _join(where, f.name)
        node = doc.get(f.name)
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, Section):
            if isinstance(node, Mapping):
                problems += check_units(tp, node, name)
            continue
        unit = f.metadata.get("unit")
        if unit is None or not is_parameter(node):
            continue
        stated = str(node.get("unit", ""))
        if stated != unit:
            problems.append(f"{name}: file says {stated!r}, model reads {unit!r}")
    return problems


# --- ranges ---------------------------------------------------------------------------------


def parameter_ranges(
    doc: Mapping[str, Any], prefix: str = ""
) -> dict[str, tuple[float, float, str]]:
    """``{"section.key": (lowest, highest, unit)}`` of every parameter with a ``range``."""
    out: dict[str, tuple[float, float, str]] = {}
    for key, sub in doc.items():
        name = f"{prefix}{key}"
        if is_parameter(sub):
            if "range" in sub:
                out[name] = (*_range_of(name, sub["range"]), str(sub.get("unit", "")))
        elif isinstance(sub, Mapping):
            out.update(parameter_ranges(sub, prefix=f"{name}."))
    return out


def _range_of(name: str, rng: Any) -> tuple[float, float]:
    ok = (
        isinstance(rng, list)
        and len(rng) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in rng)
        and rng[0] <= rng[1]
    )
    if not ok:
        raise ConfigError(f"{name}: range must be [lowest, highest], got {rng!r}")
    return float(rng[0]), float(rng[1])


def _numbers_in(value: Any) -> Iterable[Any]:
    if isinstance(value, list | tuple):
        for item in value:
            yield from _numbers_in(item)
    else:
        yield value


def check_ranges(
    values: Mapping[str, Any], ranges: Mapping[str, tuple[float, float, str]], label: str
) -> None:
    """Raise :class:`ConfigError` for the first number of ``values`` outside its range
    (NaN never inside): ``LABEL: KEY = VALUE UNIT is outside LOW..HIGH UNIT``. Parameters
    ``values`` lacks, and values that are not numbers, are left to the typed sections."""
    for name, (low, high, unit) in ranges.items():
        node: Any = values
        for part in name.split("."):
            node = node.get(part) if isinstance(node, Mapping) else None
        for v in _numbers_in(node):
            if isinstance(v, bool) or not isinstance(v, int | float):
                continue
            if not low <= v <= high:
                u = f" {unit}" if unit not in ("", "1") else ""
                raise ConfigError(
                    f"{label}: {name} = {v!r}{u} is outside its allowed range {low:g}..{high:g}{u}"
                )
