"""An FMU behind the DBC: the mapping file and the FMU are checked before the run.

Bad mapping files, model-exchange-only, broken and failing FMUs are refused by
``plant-ecu --fmu`` / ``operator-ecu --fmu`` with one line and exit 2, before any bus is
opened; a good mapping converts the foreign FMU's units into the DBC's.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
from helpers.fmus import (
    ARTICULATED_MAP,
    ARTICULATED_SOURCE,
    build_with_pythonfmu,
    export_ours,
    rewrite,
)

from loaderbus import operator_cli, plant_cli
from loaderbus.fmu import apps, units
from plant_ecu.params import load_machine

GOOD = ARTICULATED_MAP.read_text()


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("fmus")
    op, plant = export_ours(base)
    kin = build_with_pythonfmu(ARTICULATED_SOURCE, base / "kin")
    return {"operator": op, "plant": plant, "kin": kin}


def _run(main: object, argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)  # type: ignore[operator]
    return code, err.getvalue()


def _plant(fmu: Path, mapping: Path | None) -> tuple[int, str]:
    argv = ["-i", "virtual", "--schedule", "lockstep", "--duration", "0.1", "--fmu", str(fmu)]
    return _run(plant_cli.main, argv + (["--map", str(mapping)] if mapping else []))


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


BAD_MAPPINGS = {
    "unknown table": (GOOD + "\n[wires]\na = 1\n", "unknown table(s) wires"),
    "unknown signal": (
        GOOD.replace('pos_z = "VEHICLE_POSE.PositionZ"', 'pos_z = "VEHICLE_POSE.PosZ"'),
        "no DBC signal 'VEHICLE_POSE.PosZ' (did you mean VEHICLE_POSE.PositionZ",
    ),
    "missing variable": (
        GOOD.replace('pos_z = "VEHICLE_POSE.PositionZ"', 'posz = "VEHICLE_POSE.PositionZ"'),
        "has no variable 'posz' (did you mean pos_z",
    ),
    "input as an output": (
        GOOD.replace('pos_z = "VEHICLE_POSE.PositionZ"', 'throttle = "VEHICLE_POSE.PositionZ"'),
        "throttle is an input of ArticulatedLoader.fmu, not an output",
    ),
    "a control as a plant output": (
        GOOD.replace('pos_z = "VEHICLE_POSE.PositionZ"', 'pos_z = "MACHINE_CONTROLS.Direction"'),
        "MACHINE_CONTROLS.Direction is not something a plant FMU's output can carry",
    ),
    "unit mismatch": (
        GOOD.replace('unit = "rad" }', 'unit = "m" }', 1),
        "heading -> VEHICLE_POSE.Orientation: 'm' cannot be converted to 'deg'",
    ),
    "unknown unit": (
        GOOD.replace('unit = "km/h"', 'unit = "furlong/fortnight"'),
        "unknown unit 'furlong/fortnight'",
    ),
    "unit and scale": (
        GOOD.replace('unit = "km/h"', 'unit = "km/h", scale = 3.6'),
        "give unit or scale/offset, not both",
    ),
    "state signal fed by nothing": (
        GOOD.replace('engine_rpm = "EEC1.EngineSpeed"\n', ""),
        "no output or constant for the state signal(s) EEC1.EngineSpeed",
    ),
    "fed twice": (
        GOOD + "\n[constants.more]\n",
        "",
    ),
    "bad constant": (
        GOOD.replace('"VEHICLE_MOTION.Collision" = "NONE"', '"VEHICLE_MOTION.Collision" = "BOOM"'),
        "not one of its value names",
    ),
    "a parameter that is an output": (
        GOOD.replace("v_max = 4.0", "pos_x = 1.0"),
        "pos_x is an output, not a parameter",
    ),
    "not TOML": ("[inputs\nthrottle = ", "not valid TOML"),
}
del BAD_MAPPINGS["fed twice"]
BAD_MAPPINGS["fed twice"] = (
    GOOD.replace('"EEC1.DriversDemandEnginePercentTorque" = 0.0', '"EEC1.EngineSpeed" = 900.0'),
    "EEC1.EngineSpeed is already fed by engine_rpm",
)


@pytest.mark.parametrize("case", sorted(BAD_MAPPINGS))
def test_a_bad_mapping_file_is_one_line_before_the_run(
    case: str, fmus: dict[str, Path], tmp_path: Path
) -> None:
    text, message = BAD_MAPPINGS[case]
    mapping = tmp_path / "bad.toml"
    mapping.write_text(text)
    code, err = _plant(fmus["kin"], mapping)
    line = _one_line(err)
    assert code == 2 and line.startswith("plant-ecu: error: "), err
    assert message in line, line


def test_without_a_mapping_a_foreign_fmu_is_refused_by_name(fmus: dict[str, Path]) -> None:
    code, err = _plant(fmus["kin"], None)
    line = _one_line(err)
    assert code == 2 and "no output of that name for the state signal(s)" in line
    assert "give a mapping file (--map)" in line
    code, err = _run(plant_cli.main, ["-i", "virtual", "--map", str(ARTICULATED_MAP)])
    assert code == 2 and "--map needs --fmu" in _one_line(err)


def _broken(fmus: dict[str, Path], tmp_path: Path) -> dict[str, tuple[Path, str]]:
    kin = fmus["kin"]
    md = "modelDescription.xml"
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip at all")
    return {
        "not a zip": (junk, "not an FMU (not a zip archive)"),
        "model exchange only": (
            rewrite(kin, tmp_path / "me.fmu", md, "<CoSimulation", "<ModelExchange"),
            "a model-exchange-only FMU; loaderbus needs a co-simulation FMU",
        ),
        "unreadable description": (
            rewrite(kin, tmp_path / "xml.fmu", md, "<ModelVariables>", "<ModelVariables"),
            "not a readable FMU",
        ),
        "FMI 3.0": (
            rewrite(kin, tmp_path / "fmi3.fmu", md, 'fmiVersion="2.0"', 'fmiVersion="3.0"'),
            "FMI 3.0; only FMI 2.0 co-simulation FMUs are supported",
        ),
        "fails to instantiate": (
            # under another module name: Python keeps one module per name in a process
            rewrite(
                rewrite(
                    kin,
                    tmp_path / "raises0.fmu",
                    "resources/articulated_loader.py",
                    "        super().__init__(**kwargs)\n",
                    "        super().__init__(**kwargs)\n"
                    "        raise RuntimeError('licence server unreachable')\n",
                    renames={"resources/articulated_loader.py": "resources/raising_loader.py"},
                ),
                tmp_path / "raises.fmu",
                "resources/slavemodule.txt",
                "articulated_loader",
                "raising_loader",
            ),
            "cannot be instantiated: RuntimeError('licence server unreachable')",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "not a zip",
        "model exchange only",
        "unreadable description",
        "FMI 3.0",
        "fails to instantiate",
    ],
)
def test_a_broken_or_model_exchange_fmu_is_one_line_before_the_run(
    case: str, fmus: dict[str, Path], tmp_path: Path
) -> None:
    path, message = _broken(fmus, tmp_path)[case]
    for prog, main in (("plant-ecu", plant_cli.main), ("operator-ecu", operator_cli.main)):
        if case == "fails to instantiate" and prog == "operator-ecu":
            # our operator FMU whose description of itself is broken
            path = rewrite(
                fmus["operator"],
                tmp_path / "op.fmu",
                "resources/interface.json",
                '"outputs"',
                '"x"',
            )
            message = "cannot be instantiated: ('outputs',)"  # pythonfmu's words for a KeyError
        argv = ["-i", "virtual", "--schedule", "lockstep", "--duration", "0.1", "--fmu", str(path)]
        if prog == "plant-ecu":
            argv += ["--map", str(ARTICULATED_MAP)]
        code, err = _run(main, argv)
        line = _one_line(err)
        assert code == 2 and line.startswith(f"{prog}: error: "), err
        assert message in line, line


def test_a_foreign_plant_is_converted_into_the_dbc_units(fmus: dict[str, Path]) -> None:
    plant = apps.plant_from_files(fmus["kin"], ARTICULATED_MAP, load_machine())
    try:
        state = plant.report()
        assert plant.binding.parameters == {"v_max": 4.0}
        plant.fmu.access(["heading", "v", "load"]).get()
        assert (state.x_m, state.z_m) == (2.6, 10.0)
        assert state.bucket_payload_kg == pytest.approx(7600.0)  # 7.6 t
        assert state.engine_speed_rpm == pytest.approx(800.0)
        assert state.collision == "NONE" and state.lift_pressure_bar == 100.0
        link = {lk.variable.name: lk for lk in plant.binding.outputs}
        assert link["v"].to_field(36.0) == pytest.approx(10.0)  # km/h -> m/s
        assert link["heading"].to_field(1.0) == pytest.approx(57.29577951)  # rad -> deg
        throttle = {lk.variable.name: lk for lk in plant.binding.inputs}["throttle"]
        assert throttle.to_fmu(0.4) == pytest.approx(0.4)  # fraction -> % -> "1"
    finally:
        plant.close()


def test_units_convert_within_a_quantity_only() -> None:
    assert units.convert("km/h", "m/s")(36.0) == pytest.approx(10.0)
    assert units.convert("rpm", "rad/s")(60.0) == pytest.approx(6.283185307)
    assert units.convert("degC", "K")(0.0) == pytest.approx(273.15)
    assert units.convert("%", "1")(50.0) == pytest.approx(0.5)
    assert units.convert("bar", "kPa")(1.0) == pytest.approx(100.0)
    with pytest.raises(units.UnitError, match="different quantities"):
        units.convert("m", "deg")
    lin = units.convert("degC", "K")
    assert lin.inverse()(lin(21.5)) == pytest.approx(21.5)
