"""The effective configuration of a session: plant, operator and workplace values.

A session's configuration is the packaged defaults (``plant_ecu/machine.toml``,
``operator_ecu/operator.toml``, ``dbc/workplace.toml``), then a scenario file, then
``--set`` items. A scenario file has up to three tables, each shaped like the file it
overrides (plain values or ``{ value, unit, source }``)::

    [plant.lift_control]
    scale = 0.5            # the paper's Fig. 16 experiment

    [workplace.layout]
    b = 15.0               # the paper's Fig. 15: another receiver position

A ``--set`` item names its side explicitly (``plant.lift_control.scale=0.5``) or just a
section that only one side has (``lift_control.scale=0.5``, ``layout.b=15``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from dbc import files, parameters, workplace
from operator_ecu.params import load_operator, operator_params
from plant_ecu.params import load_machine, machine_params

SIDES = ("plant", "operator", "workplace")


@dataclass
class EffectiveConfig:
    plant: dict[str, Any]
    operator: dict[str, Any]
    workplace: dict[str, Any]

    def side(self, name: str) -> dict[str, Any]:
        return {"plant": self.plant, "operator": self.operator, "workplace": self.workplace}[name]

    def to_dict(self) -> dict[str, Any]:
        return {"plant": self.plant, "operator": self.operator, "workplace": self.workplace}


def defaults() -> EffectiveConfig:
    return EffectiveConfig(load_machine(), load_operator(), workplace.load_values())


def route(item: str, cfg: EffectiveConfig, sides: Sequence[str] = SIDES) -> tuple[str, str]:
    """``(side, item without the side prefix)`` for one ``--set`` item."""
    key = item.partition("=")[0].strip()
    first = key.split(".", 1)[0]
    if first in sides and "." in key:
        return first, item.strip()[len(first) + 1 :]
    owners = [s for s in sides if first in cfg.side(s)]
    if len(owners) == 1:
        return owners[0], item
    if not owners:
        raise parameters.ConfigError(
            f"--set {item!r}: no section {first!r} in the {', '.join(sides)} parameters"
        )
    # a section both sides have (e.g. emptying): the side whose section has the key
    rest = key.split(".", 1)[1] if "." in key else ""
    holders = [s for s in owners if _has(cfg.side(s)[first], rest)]
    if len(holders) == 1:
        return holders[0], item
    raise parameters.ConfigError(
        f"--set {item!r}: section {first!r} exists in {' and '.join(owners)}; "
        f"prefix it, e.g. {owners[0]}.{item}"
    )


def _has(section: Any, path: str) -> bool:
    """Whether the dotted ``path`` names a value in ``section`` (a nested mapping)."""
    node = section
    for part in path.split(".") if path else ():
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return bool(path)


def apply_sets(cfg: EffectiveConfig, sets: Sequence[str]) -> EffectiveConfig:
    out = EffectiveConfig(dict(cfg.plant), dict(cfg.operator), dict(cfg.workplace))
    for item in sets:
        side, rest = route(item, out)
        setattr(out, side, parameters.apply_overrides(out.side(side), [rest]))
    return out


def apply_scenario(cfg: EffectiveConfig, doc: Mapping[str, Any], label: str) -> EffectiveConfig:
    unknown = set(doc) - set(SIDES)
    if unknown:
        raise parameters.ConfigError(
            f"{label}: unknown table(s) {sorted(unknown)}; use [plant.*], [operator.*], "
            "[workplace.*]"
        )
    out = EffectiveConfig(dict(cfg.plant), dict(cfg.operator), dict(cfg.workplace))
    for side in SIDES:
        if side in doc:
            upd = parameters.apply_mapping(out.side(side), doc[side], f"{label} [{side}]")
            setattr(out, side, upd)
    return out


def build(scenario: str | Path | None = None, sets: Sequence[str] = ()) -> EffectiveConfig:
    """Defaults, then the scenario file, then the ``--set`` items; every value checked
    (:func:`check`) before anything is started on them."""
    cfg = defaults()
    if scenario is not None:
        cfg = apply_scenario(cfg, parameters.read_toml(scenario), str(scenario))
    cfg = apply_sets(cfg, sets)
    check(cfg)
    return cfg


def check(cfg: EffectiveConfig) -> None:
    """Every check each side makes of its parameters (types, relations, the ranges in its
    file), here in the parent, once: a bad value is one :class:`ConfigError` line before
    any process or bus is opened, never a child's exit."""
    machine_params(cfg.plant)
    operator_params(cfg.operator)
    workplace.Workplace.from_values(cfg.workplace)


def write(
    cfg: EffectiveConfig, out_dir: Path, run: Mapping[str, Any] | None = None
) -> dict[str, Path]:
    """Write ``config.toml`` (all three sides, and ``[run]`` options if given) and one
    plain-value file per side."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"config": out_dir / "config.toml"}
    whole = cfg.to_dict() if run is None else {**cfg.to_dict(), "run": dict(run)}
    files.write_text(paths["config"], tomli_w.dumps(whole))
    for side in SIDES:
        paths[side] = out_dir / f"{side}.toml"
        files.write_text(paths[side], tomli_w.dumps(cfg.side(side)))
    return paths
