"""The FMU interface of the two ECUs, derived from the DBC and the field table.

Every variable an exported FMU has for the bus vectors is a :class:`~loaderbus.fmu.slave.
Port`, named as the DBC names its signal (``VEHICLE_POSE.PositionX``), in the signal's
unit, with the signal's comment as description. They come from :mod:`dbc.signals`
(which field each signal carries, and how) and the DBC (units, comments, value names);
nothing here repeats either:

- a ``value``/``angle``/``magnitude`` carrier is a Real in the signal's unit (``%`` for
  the pedals and levers);
- an ``integer``/``gear`` carrier an Integer;
- a ``name`` carrier (``Collision``, ``Phase``) an Integer holding the DBC's raw value;
- a ``choice`` carrier a Boolean (``KickDown``, ``BrakeSwitch``) or an Integer holding
  the field's value (``Direction``: +1 forward, 0 neutral, -1 reverse);
- a BJM1 lever axis one signed Real in % (``BJM1.Y_Axis``: + raises).

:func:`state_ports`, :func:`control_ports` and :func:`status_ports` are the three sets;
:func:`operator_ports` / :func:`plant_ports` who reads and who writes which.
:func:`parameter_entries` flattens a parameter file's values into FMU parameters with
unit and description (arrays as ``name[1]``, ``name[1,2]``: FMI's structured names).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from typing import Any

from cantools.database.can import Database

from dbc import contract
from dbc.signals import CONTROLS, STATE, STATUS, Carrier, LeverAxis
from loaderbus.fmu.slave import Port


def _signal(db: Database, message: str, signal: str) -> Any:
    return db.get_message_by_name(message).get_signal_by_name(signal)


def _value_names(db: Database, message: str, signal: str) -> tuple[tuple[int, str], ...]:
    choices = _signal(db, message, signal).choices or {}
    return tuple((int(k), str(v)) for k, v in sorted(choices.items()))


def _comment(db: Database, message: str, signal: str) -> str:
    return str(_signal(db, message, signal).comment or "").strip()


def _carrier_port(c: Carrier, vector: str, db: Database) -> Port:
    name = f"{c.message}.{c.signal}"
    unit = str(_signal(db, c.message, c.signal).unit or "")
    doc = _comment(db, c.message, c.signal)
    if c.kind in ("value", "angle", "magnitude"):
        return Port(name, c.field, vector, "Real", unit, c.kind, c.scale, (), doc)
    if c.kind in ("integer", "gear"):
        unit_note = f" [{unit}]" if unit else ""
        return Port(name, c.field, vector, "Integer", "", c.kind, 1.0, (), doc + unit_note)
    if c.kind == "name":
        names = _value_names(db, c.message, c.signal)
        listed = ", ".join(f"{raw} = {n}" for raw, n in names)
        return Port(name, c.field, vector, "Integer", "", "name", 1.0, names, f"{doc} ({listed})")
    # choice: a flag, or a small integer
    if all(isinstance(v, bool) for v, _ in c.names):
        true_name = next(n for v, n in c.names if v)
        return Port(
            name, c.field, vector, "Boolean", "", "choice", 1.0, (), f"{doc} (true = {true_name})"
        )
    listed = ", ".join(f"{v:+d} = {n}" if v else f"0 = {n}" for v, n in c.names)
    return Port(name, c.field, vector, "Integer", "", "choice", 1.0, (), f"{doc} ({listed})")


def _lever_port(a: LeverAxis, db: Database) -> Port:
    plus = a.negative if a.negative_is_plus else a.positive
    minus = a.positive if a.negative_is_plus else a.negative
    plus_signal = a.negative_signal if a.negative_is_plus else a.positive_signal
    doc = (
        f"{a.field} lever, signed: + is the {a.prefix} {plus} side "
        f"({_comment(db, a.message, plus_signal)}), "
        f"- the {minus} side; |value| is {a.position_signal}"
    )
    return Port(
        f"{a.message}.{a.prefix}", a.field, "controls", "Real", "%", "lever", 100.0, (), doc
    )


@lru_cache(maxsize=1)
def state_ports() -> tuple[Port, ...]:
    """The machine state the operator perceives over the bus (primary carriers only)."""
    db = contract.load_database()
    return tuple(_carrier_port(c, "state", db) for c in STATE if c.primary)


@lru_cache(maxsize=1)
def control_ports() -> tuple[Port, ...]:
    """The operator's controls."""
    db = contract.load_database()
    return tuple(
        _lever_port(c, db) if isinstance(c, LeverAxis) else _carrier_port(c, "controls", db)
        for c in CONTROLS
    )


@lru_cache(maxsize=1)
def status_ports() -> tuple[Port, ...]:
    """The operator's phase and cycle count."""
    db = contract.load_database()
    return tuple(_carrier_port(c, "status", db) for c in STATUS)


def operator_ports() -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """(inputs, outputs) of an operator FMU."""
    return state_ports(), (*control_ports(), *status_ports())


def plant_ports() -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """(inputs, outputs) of a plant FMU."""
    return control_ports(), state_ports()


def port_by_name() -> dict[str, Port]:
    """Every port by its FMU name (``VEHICLE_POSE.PositionX``, ``BJM1.Y_Axis``, ...)."""
    return {p.name: p for p in (*state_ports(), *control_ports(), *status_ports())}


# --------------------------------------------------------------------------- parameters


def _fmi_type(value: Any) -> str:
    if isinstance(value, bool):
        return "Boolean"
    if isinstance(value, int):
        return "Integer"
    if isinstance(value, float):
        return "Real"
    if isinstance(value, str):
        return "String"
    raise TypeError(f"no FMI type for {value!r}")


def parameter_entries(
    prefix: str, values: Mapping[str, Any], meta: Mapping[str, tuple[str, str]]
) -> list[dict[str, Any]]:
    """FMU parameters for plain parameter values: ``{name, path, type, unit,
    description, start}`` each; ``path`` leads into ``{prefix: values}`` (0-based list
    indices), ``name`` is ``prefix.section.key`` with FMI's 1-based ``[i]``/``[i,j]``
    for array elements (always Real)."""
    out: list[dict[str, Any]] = []

    def leaf(name: str, path: list[Any], value: Any, key: str, in_array: bool) -> None:
        unit, source = meta.get(key, ("", ""))
        kind = "Real" if in_array else _fmi_type(value)
        out.append(
            {
                "name": name,
                "path": path,
                "type": kind,
                "unit": unit if kind == "Real" else "",
                "description": source if kind == "Real" or not unit else f"{source} [{unit}]",
                "start": float(value) if kind == "Real" else value,
            }
        )

    def walk(node: Any, name: str, path: list[Any], key: str) -> None:
        if isinstance(node, Mapping):
            for k, sub in node.items():
                walk(sub, f"{name}.{k}", [*path, k], f"{key}.{k}" if key else str(k))
        elif isinstance(node, list):
            for i, item in enumerate(node):
                if isinstance(item, list):
                    for j, cell in enumerate(item):
                        leaf(f"{name}[{i + 1},{j + 1}]", [*path, i, j], cell, key, True)
                else:
                    leaf(f"{name}[{i + 1}]", [*path, i], item, key, True)
        else:
            leaf(name, path, node, key, False)

    walk(values, prefix, [prefix], "")
    return out
