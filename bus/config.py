"""Parameter files: TOML where every parameter carries its value, unit and source.

A parameter is a TOML table with the keys ``value``, ``unit`` and ``source``
(``source`` may say ``"estimate: ..."``)::

    [engine]
    rated_power = { value = 220.0, unit = "kW", source = "class typical, 20-30 t loaders" }

:func:`load_parameters` returns the plain values (``cfg["engine"]["rated_power"] == 220.0``);
:func:`parameter_meta` returns the units and sources. ``--set section.key=value`` overrides
(:func:`apply_overrides`) take TOML literals (``1.5``, ``true``, ``[1, 2]``, ``"text"``) or a
bare word as a string. An unknown key is an error, never silently added.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

PARAM_KEYS = frozenset({"value", "unit", "source"})


class ConfigError(ValueError):
    """A parameter file or an override is invalid; the message says which and why."""


def is_parameter(node: Any) -> bool:
    return isinstance(node, Mapping) and "value" in node and set(node) <= PARAM_KEYS


def read_toml(path: str | Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: no such file") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e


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


def parse_literal(text: str) -> Any:
    """A TOML literal (number, bool, array, quoted string), or the bare text as a string."""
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
        node: Any = out
        for i, part in enumerate(path[:-1]):
            if not isinstance(node, dict) or part not in node:
                raise ConfigError(f"--set {item!r}: no section {'.'.join(path[: i + 1])!r}")
            node = node[part]
        leaf = path[-1]
        if not isinstance(node, dict) or leaf not in node:
            raise ConfigError(f"--set {item!r}: no parameter {'.'.join(path)!r}")
        old = node[leaf]
        node[leaf] = _coerce(item, old, new)
    return out


def _coerce(item: str, old: Any, new: Any) -> Any:
    if isinstance(old, bool):
        if not isinstance(new, bool):
            raise ConfigError(f"--set {item!r}: expected true or false")
        return new
    if isinstance(old, float | int) and not isinstance(old, bool):
        if isinstance(new, bool) or not isinstance(new, int | float):
            raise ConfigError(f"--set {item!r}: expected a number, got {new!r}")
        return float(new) if isinstance(old, float) else new
    if isinstance(old, list) and not isinstance(new, list):
        raise ConfigError(f"--set {item!r}: expected an array like [1.0, 2.0]")
    if isinstance(old, dict):
        raise ConfigError(f"--set {item!r}: {item.split('=')[0]!r} is a section, not a parameter")
    return new
