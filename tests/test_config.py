"""Parameter files and overrides: values, units and sources; clear errors for bad input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from dbc import parameters
from dbc.workplace import default_document, load_workplace

DOC = {
    "engine": {
        "rated_power": {"value": 220.0, "unit": "kW", "source": "class typical"},
        "curve": {"value": [1.0, 2.0], "unit": "Nm", "source": "estimate"},
        "governed": {"value": True, "unit": "1", "source": "estimate"},
    },
    "name": "test loader",
}


def test_values_are_unwrapped_and_meta_kept() -> None:
    v = parameters.load_parameters(DOC)
    assert v == {
        "engine": {"rated_power": 220.0, "curve": [1.0, 2.0], "governed": True},
        "name": "test loader",
    }
    assert parameters.parameter_meta(DOC)["engine.rated_power"] == ("kW", "class typical")


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("engine.rated_power=230", 230.0),
        ("engine.curve=[3, 4]", [3, 4]),
        ("engine.governed=false", False),
    ],
)
def test_overrides_apply_typed_values(item: str, expected: object) -> None:
    v = parameters.apply_overrides(parameters.load_parameters(DOC), [item])
    key = item.split("=")[0].split(".")[1]
    assert v["engine"][key] == expected
    assert isinstance(v["engine"]["rated_power"], float)


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("engine.torque=1", "no parameter 'engine.torque'"),
        ("gearbox.ratio=1", "no section 'gearbox'"),
        ("engine.rated_power=fast", "expected a number"),
        ("engine.governed=1", "expected true or false"),
        ("engine.curve=1", "expected an array"),
        ("engine=1", "a section, not a parameter"),
        ("engine.rated_power", "expected section.key=value"),
    ],
)
def test_bad_overrides_are_one_clear_error(item: str, message: str) -> None:
    with pytest.raises(parameters.ConfigError, match=message):
        parameters.apply_overrides(parameters.load_parameters(DOC), [item])


def test_overrides_do_not_touch_the_input() -> None:
    v = parameters.load_parameters(DOC)
    parameters.apply_overrides(v, ["engine.rated_power=1"])
    assert v["engine"]["rated_power"] == 220.0


def test_mapping_updates_accept_parameters_and_plain_values() -> None:
    v = parameters.apply_mapping(
        parameters.load_parameters(DOC),
        {"engine": {"rated_power": {"value": 200.0, "unit": "kW"}, "governed": False}},
        "scenario",
    )
    assert v["engine"]["rated_power"] == 200.0 and v["engine"]["governed"] is False
    with pytest.raises(parameters.ConfigError, match=r"scenario: engine\.nope"):
        parameters.apply_mapping(v, {"engine": {"nope": 1}}, "scenario")


def test_read_toml_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("a = = 1")
    with pytest.raises(parameters.ConfigError, match=r"bad\.toml: not valid TOML"):
        parameters.read_toml(bad)
    with pytest.raises(parameters.ConfigError, match="no such file"):
        parameters.read_toml(tmp_path / "missing.toml")


def test_every_workplace_parameter_has_a_unit_and_a_source() -> None:
    meta = parameters.parameter_meta(default_document())
    assert meta, "the workplace file declares parameters"
    for name, (unit, source) in meta.items():
        assert unit, f"{name} has no unit"
        assert source, f"{name} has no source"


def test_workplace_overrides_move_the_receiver() -> None:
    w = load_workplace(sets=["layout.b=15", "receiver.length=6"])
    assert w.b == 15.0
    assert (w.receiver_x_min, w.receiver_x_max) == (12.0, 18.0)


@pytest.mark.parametrize("passes", [1, 2, 4, 6])
def test_a_spread_keeps_its_margin_clear_at_both_ends_of_the_body(passes: int) -> None:
    w = load_workplace(sets=["layout.b=15", "receiver.length=6"])  # body x 12 .. 18
    width, margin = 3.2, 0.4  # 2.8 m free, 2.0 m to spread over
    bs = [w.dump_position(k, width, passes, margin) for k in range(passes)]
    assert min(bs) - width / 2 == pytest.approx(12.0 + margin + 1.0 / passes)
    assert max(bs) + width / 2 == pytest.approx(18.0 - margin - 1.0 / passes)
    assert sum(bs) / passes == pytest.approx(15.0)


def test_a_margin_wider_than_the_bucket_leaves_free_puts_every_pass_in_the_middle() -> None:
    w = load_workplace(sets=["layout.b=15", "receiver.length=6"])
    assert [w.dump_position(k, 5.0, 3, 2.0) for k in range(3)] == pytest.approx([15.0] * 3)


# --- typed sections --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Engine(parameters.Section):
    rated_power: float = parameters.param("kW")
    curve: tuple[float, ...] = parameters.param("Nm")
    governed: bool = parameters.param("1")


@dataclass(frozen=True)
class _Machine(parameters.Section):
    engine: _Engine
    name: str
    style: Literal["rough", "smooth"] = "rough"


def test_a_typed_section_reads_attributes_not_dicts() -> None:
    m = _Machine.from_values(parameters.load_parameters(DOC))
    assert m.engine.rated_power == 220.0 and isinstance(m.engine.rated_power, float)
    assert m.engine.curve == (1.0, 2.0) and m.engine.governed is True
    assert m.name == "test loader" and m.style == "rough"
    assert parameters.check_units(_Machine, DOC) == []
    wrong = {**DOC, "engine": {**DOC["engine"], "rated_power": {"value": 1.0, "unit": "W"}}}
    assert parameters.check_units(_Machine, wrong) == [
        "engine.rated_power: file says 'W', model reads 'kW'"
    ]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"engine": {"rated_power": "fast"}}, r"engine\.rated_power: expected a number"),
        ({"engine": {"rated_power": float("nan")}}, r"engine\.rated_power = nan: must be a finite"),
        ({"engine": {"rated_power": float("inf")}}, r"must be a finite number"),
        ({"engine": {"rated_power": True}}, r"expected a number"),
        ({"engine": {"curve": [1.0, "x"]}}, r"engine\.curve\[1\]: expected a number"),
        ({"engine": {"governed": 1}}, r"engine\.governed: expected true or false"),
        ({"engine": {"boost": 1.0}}, r"unknown parameter\(s\) engine\.boost"),
        ({"style": "gentle"}, r"style = 'gentle': must be one of 'rough', 'smooth'"),
    ],
)
def test_a_typed_section_names_the_bad_parameter(change: dict, message: str) -> None:
    values = parameters.load_parameters(DOC)
    for key, sub in change.items():
        if isinstance(sub, dict):
            values[key] = {**values[key], **sub}
        else:
            values[key] = sub
    with pytest.raises(parameters.ConfigError, match=message):
        _Machine.from_values(values)


def test_a_missing_parameter_is_named() -> None:
    values = parameters.load_parameters(DOC)
    del values["engine"]["curve"]
    with pytest.raises(parameters.ConfigError, match=r"missing parameter engine\.curve"):
        _Machine.from_values(values)
