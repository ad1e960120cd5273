"""One validation of every parameter before anything starts.

Every numeric machine, operator and workplace value states its physical range in its TOML
file; a value outside it (NaN and infinities included, however spelt) is refused when
loaded and by ``--set``, in one line naming the key, the value and the range, with exit
2, before any process or bus is opened.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest

from dbc import parameters, workplace
from dbc.parameters import ConfigError
from loaderbus import cli, operator_cli, plant_cli, scenario
from operator_ecu import params as operator_params
from plant_ecu import params as plant_params

DOCUMENTS = {
    "machine": plant_params.default_document,
    "operator": operator_params.default_document,
    "workplace": workplace.default_document,
}


def _leaves(node: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    for key, sub in node.items():
        if parameters.is_parameter(sub):
            yield f"{prefix}{key}", sub
        elif isinstance(sub, Mapping):
            yield from _leaves(sub, f"{prefix}{key}.")


def _numbers(value: Any) -> list[float]:
    if isinstance(value, list):
        return [x for v in value for x in _numbers(v)]
    return [] if isinstance(value, bool | str) else [value]


@pytest.mark.parametrize("side", sorted(DOCUMENTS))
def test_every_number_has_a_range_in_its_file_holding_its_default(side: str) -> None:
    doc = DOCUMENTS[side]()
    for name, leaf in _leaves(doc):
        numbers = _numbers(leaf["value"])
        if not numbers:
            assert "range" not in leaf, name
            continue
        assert "range" in leaf, f"{side}: {name} has no range"
        low, high = leaf["range"]
        assert low <= min(numbers) and max(numbers) <= high, f"{side}: {name}"


BAD = [
    ("chassis.operating_mass=-24800", "chassis.operating_mass", "-24800"),
    ("chassis.operating_mass=1e308", "chassis.operating_mass", "1e+308"),
    ("chassis.operating_mass=nan", "chassis.operating_mass", "nan"),
    ("chassis.operating_mass=NaN", "chassis.operating_mass", "nan"),
    ("chassis.operating_mass=inf", "chassis.operating_mass", "inf"),
    ("chassis.operating_mass=0", "chassis.operating_mass", "0"),
    ("ecu.watchdog_timeout=0", "ecu.watchdog_timeout", "0"),
    ("ecu.watchdog_timeout=1e9", "ecu.watchdog_timeout", "1000000000"),
    ("start.x=-100", "start.x", "-100"),
    ("receiver.passes=2.5", "receiver.passes", "2.5"),
    ("layout.b=0", "layout.b", "0"),
    ("layout.b=1e9", "layout.b", "1000000000"),
    ("lift_control.scale=0", "lift_control.scale", "0"),
    ("phase0.bucket_height=100", "phase0.bucket_height", "100"),
    ("pile.density=0", "pile.density", "0"),
    ("approach.max_speed=-Infinity", "approach.max_speed", "inf"),
]


@pytest.mark.parametrize(("item", "key", "value"), BAD, ids=[b[0] for b in BAD])
def test_a_value_out_of_range_is_refused_naming_key_value_and_range(
    item: str, key: str, value: str
) -> None:
    with pytest.raises(ConfigError) as err:
        scenario.build(sets=[item])
    text = str(err.value)
    assert "\n" not in text
    assert key in text and value in text.lower(), text


def test_the_message_states_the_allowed_range_with_its_unit() -> None:
    with pytest.raises(ConfigError, match=r"operating_mass = -24800.0 kg .*5000\.\.100000 kg"):
        scenario.build(sets=["chassis.operating_mass=-24800"])


def test_nan_is_the_same_however_spelt() -> None:
    for spelling in ("nan", "NaN", "NAN", "+nan"):
        assert math.isnan(parameters.parse_literal(spelling))
    assert parameters.parse_literal("-Inf") == -math.inf
    assert parameters.parse_literal("nanometre") == "nanometre"


def test_a_scenario_file_is_checked_as_set_is(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[workplace.layout]\nb = 1e9\n")
    with pytest.raises(ConfigError, match=r"layout\.b = 1000000000\.0 m is outside"):
        scenario.build(path)


def test_a_machine_file_is_checked_when_loaded(tmp_path: Path) -> None:
    text = (Path(plant_params.__file__).parent / "machine.toml").read_text()
    path = tmp_path / "m.toml"
    path.write_text(text.replace("value = 24800.0", "value = 1e308"))
    with pytest.raises(ConfigError, match=r"chassis\.operating_mass = 1e\+308 kg is outside"):
        plant_params.load_machine(path)


def _cli(main: Any, argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # refused by the argument parser (a non-finite number)
            code = exc.code  # type: ignore[assignment]
    return code, err.getvalue()


@pytest.mark.parametrize("item", ["chassis.operating_mass=nan", "receiver.passes=2.5"])
def test_run_refuses_before_any_folder_process_or_bus(tmp_path: Path, item: str) -> None:
    out = tmp_path / "run"
    code, err = _cli(cli.main, ["run", "-q", "--set", item, "--out", str(out)])
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and item.split("=")[0] in err
    assert not out.exists()  # nothing started: no folder, no child's log


@pytest.mark.parametrize(
    ("main", "argv", "words"),
    [
        (plant_cli.main, ["--set", "ecu.watchdog_timeout=0"], "ecu.watchdog_timeout"),
        (plant_cli.main, ["--set", "ecu.watchdog_timeout=1e9"], "ecu.watchdog_timeout"),
        (plant_cli.main, ["--duration", "inf"], "--duration"),
        (plant_cli.main, ["--duration", "nan"], "--duration"),
        (operator_cli.main, ["--set", "phase0.bucket_height=100"], "phase0.bucket_height"),
        (operator_cli.main, ["--set", "start.x=-100"], "start.x"),
    ],
)
def test_the_daemons_refuse_before_opening_the_bus(main: Any, argv: list[str], words: str) -> None:
    # "-i socketcan -c nosuch0" would fail loudly if the bus were opened first
    code, err = _cli(main, ["-i", "socketcan", "-c", "nosuch0", *argv])
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err
