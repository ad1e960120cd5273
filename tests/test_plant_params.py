"""Machine parameter file: every value carries unit and source; overrides; bad values."""

from __future__ import annotations

from pathlib import Path

import pytest
import tomli_w

from dbc import parameters
from dbc.parameters import ConfigError
from dbc.workplace import default_document as workplace_document
from plant_ecu.machine import MachineParams
from plant_ecu.params import (
    default_document,
    load_machine,
    load_machine_params,
    machine_meta,
    machine_params,
)


def _leaves(doc: dict, prefix: str = "") -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    for k, v in doc.items():
        if parameters.is_parameter(v):
            out.append((prefix + k, v))
        elif isinstance(v, dict):
            out.extend(_leaves(v, prefix + k + "."))
        else:
            out.append((prefix + k, v))
    return out


def test_every_machine_value_has_unit_and_source() -> None:
    for name, leaf in _leaves(default_document()):
        assert isinstance(leaf, dict) and set(leaf) - {"range"} == {"value", "unit", "source"}, name
        assert leaf["source"].strip(), f"{name}: empty source"
        assert leaf["unit"].strip(), f"{name}: empty unit"


def test_meta_gives_units() -> None:
    meta = machine_meta()
    assert meta["engine.high_idle"][0] == "rpm"
    assert meta["lift_control.scale"][1].startswith("paper Fig. 16")


def test_sections_do_not_collide_with_the_workplace() -> None:
    assert not set(default_document()) & set(workplace_document())


def test_override_applies_and_keeps_the_rest() -> None:
    base = load_machine()
    m = load_machine(sets=["lift_control.scale=0.5", "engine.high_idle=2100"])
    assert m["lift_control"]["scale"] == 0.5
    assert m["engine"]["high_idle"] == 2100.0
    assert m["engine"]["low_idle"] == base["engine"]["low_idle"]


@pytest.mark.parametrize(
    ("item", "words"),
    [
        ("engine.inertia=-1", "engine.inertia = -1.0 kg*m^2 is outside its allowed range 0.32..32"),
        ("engine.low_idle=2200", "high_idle must be above"),  # in its range, above high idle
        ("driveline.rolling_resistance=1.5", "outside its allowed range 0..0.5"),
        ("engine.nosuch=1", "no parameter"),
        ("lift_control.scale=-0.5", "lift_control.scale"),
        ("torque_converter.capacity=[1.0, 2.0]", "differ in length"),
        ("transmission.upshift_speed=[5.0]", "upshift_speed needs 3"),
        ("chassis.articulation_max=80", "articulation_max"),
    ],
)
def test_bad_values_give_one_clear_line(item: str, words: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_machine(sets=[item])
    msg = str(err.value)
    assert words in msg and "\n" not in msg


def test_alternative_machine_file(tmp_path: Path) -> None:
    doc = default_document()
    doc["chassis"]["operating_mass"]["value"] = 27000.0
    path = tmp_path / "heavy.toml"
    path.write_bytes(tomli_w.dumps(doc).encode())
    assert load_machine(path)["chassis"]["operating_mass"] == 27000.0
    with pytest.raises(ConfigError):
        load_machine(tmp_path / "missing.toml")


def test_the_typed_parameters_read_the_files_units() -> None:
    assert parameters.check_units(MachineParams, default_document()) == []


def test_typed_parameters_are_the_plain_values_as_attributes() -> None:
    plain = load_machine(sets=["engine.high_idle=2100"])
    typed = load_machine_params(sets=["engine.high_idle=2100"])
    assert typed == machine_params(plain)
    assert typed.engine.high_idle == 2100.0 and typed.engine.low_idle == 750.0
    assert typed.engine.bsfc_g_per_kwh[2] == tuple(plain["engine"]["bsfc_g_per_kwh"][2])
    assert typed.transmission.forward_ratios == tuple(plain["transmission"]["forward_ratios"])
    assert isinstance(typed.transmission.auto_lowest_gear, int)
    assert isinstance(typed.working_hydraulics.lift_cylinder_count, int)
    with pytest.raises(AttributeError):
        typed.engine.inertia = 1.0  # type: ignore[misc]  # frozen


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (("engine", "stall_speed", "fast"), "machine: engine.stall_speed: expected a number"),
        (("engine", "firing_speed", float("nan")), "engine.firing_speed = nan rpm is outside"),
        (("engine", "boost", 1.0), "machine: unknown parameter(s) engine.boost"),
        (("working_hydraulics", "lift_cylinder_count", 2.5), "expected an integer"),
        (("engine", "inertia", -1.0), "machine: engine.inertia = -1.0 kg*m^2 is outside"),
    ],
)
def test_typed_parameters_name_a_bad_value(change: tuple[str, str, object], words: str) -> None:
    values = load_machine()
    section, key, value = change
    values[section][key] = value
    with pytest.raises(ConfigError) as err:
        machine_params(values)
    assert words in str(err.value) and "\n" not in str(err.value)
