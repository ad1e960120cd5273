"""``loaderbus fmu export``: the operator and the plant as FMI 2.0 co-simulation FMUs.

The FMUs pass fmpy's validation; their variables carry the DBC's names, units and
comments (from ``dbc.signals`` and the DBC, nothing repeated); their parameters the
files' units and sources; the default step is the DBC's tick; they say where they run
and what the importer needs; and the slave refuses to run next to other sources.
"""

from __future__ import annotations

import contextlib
import io
import zipfile
from pathlib import Path

import pytest
from fmpy.model_description import read_model_description
from fmpy.validation import validate_fmu
from helpers.fmus import export_ours

from dbc import contract
from dbc.parameters import parameter_meta
from dbc.signals import STATE
from dbc.workplace import default_document as workplace_document
from loaderbus import cli
from loaderbus.fmu import export, interface, slave, units
from operator_ecu.params import default_document as operator_document


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return export_ours(tmp_path_factory.mktemp("fmus"))


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def test_both_fmus_pass_fmpy_validate(fmus: tuple[Path, Path]) -> None:
    for path in fmus:
        assert validate_fmu(str(path)) == [], path


def test_operator_interface_is_the_dbc_state_in_and_controls_out(fmus: tuple[Path, Path]) -> None:
    md = read_model_description(str(fmus[0]))
    assert md.coSimulation is not None and md.coSimulation.modelIdentifier == "LoaderbusOperator"
    by_name = {v.name: v for v in md.modelVariables}
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert inputs == [f"{c.message}.{c.signal}" for c in STATE if c.primary] + [slave.STATE_VALID]
    # OPERATOR_STATUS after the controls, in the DBC's order (AimX: the pass's aim point)
    assert outputs[-3:] == [
        "OPERATOR_STATUS.Phase",
        "OPERATOR_STATUS.CycleCount",
        "OPERATOR_STATUS.AimX",
    ]
    assert {"MACHINE_CONTROLS.ThrottleRequest", "BJM1.Y_Axis", "BJM1.X_Axis"} <= set(outputs)
    db = contract.load_database()
    x = by_name["VEHICLE_POSE.PositionX"]
    signal = db.get_message_by_name("VEHICLE_POSE").get_signal_by_name("PositionX")
    assert (x.type, x.unit, x.description) == ("Real", signal.unit, signal.comment)
    assert by_name["MACHINE_CONTROLS.ThrottleRequest"].unit == "%"
    assert by_name["VEHICLE_MOTION.Collision"].type == "Integer"
    assert by_name["CCVS1.BrakeSwitch"].type == "Boolean"
    assert float(md.defaultExperiment.stepSize) == pytest.approx(contract.tick_period_s())


def test_parameters_carry_the_files_units_and_sources(fmus: tuple[Path, Path]) -> None:
    md = read_model_description(str(fmus[0]))
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    meta = parameter_meta(operator_document())
    site = parameter_meta(workplace_document())
    assert len(params) == len(meta) + len(site)
    reaction = params["operator.style.reaction_time"]
    assert (reaction.type, reaction.unit) == ("Real", "s")
    assert reaction.description == meta["style.reaction_time"][1]
    assert params["operator.style.mode"].type == "String"
    assert params["operator.session.cycles"].type == "Integer"
    b = params["workplace.layout.b"]
    assert (b.unit, float(b.start)) == ("m", 10.0)
    assert all(v.description for v in params.values())
    defined = {u.name: u for u in md.unitDefinitions}
    assert {v.unit for v in md.modelVariables if v.unit} <= set(defined)
    deg = defined["deg"].baseUnit
    assert deg.rad == 1 and deg.factor == pytest.approx(units.UNITS["deg"].factor)


def test_plant_fmu_is_controls_in_state_out_with_array_parameters(fmus: tuple[Path, Path]) -> None:
    md = read_model_description(str(fmus[1]))
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert inputs == {p.name for p in interface.control_ports()}
    assert outputs == [p.name for p in interface.state_ports()]
    names = {v.name for v in md.modelVariables}
    assert "machine.engine.torque_curve_nm[1]" in names and "machine.engine.high_idle" in names
    start = {v.name: v.start for v in md.modelVariables}
    start_x = float(workplace_document()["start"]["x"]["value"])  # the site's start pose
    assert float(start["VEHICLE_POSE.PositionX"]) == pytest.approx(start_x, abs=0.2)


def test_the_fmu_says_where_it_runs_and_what_the_importer_needs(fmus: tuple[Path, Path]) -> None:
    md = read_model_description(str(fmus[0]))
    for needed in ("CPython 3.11", "linux64", "win64", "cantools"):
        assert needed in md.description
    with zipfile.ZipFile(fmus[0]) as z:
        names = set(z.namelist())
        assert z.read("resources/requirements.txt").decode() == export.requirements_text()
        assert "documentation/index.html" in names
        assert "resources/loaderbus_slave.py" in names
        assert (
            "resources/operator_ecu/model.py" in names and "resources/dbc/wheel_loader.dbc" in names
        )
        assert {
            "binaries/linux64/LoaderbusOperator.so",
            "binaries/win64/LoaderbusOperator.dll",
        } <= names
        assert not any("__pycache__" in n for n in names)


def test_export_command_validates_and_routes_set_items(tmp_path: Path) -> None:
    out = tmp_path / "op.fmu"
    code, text, err = _cli(
        [
            "fmu",
            "export",
            "operator",
            "-o",
            str(out),
            "--set",
            "layout.b=12",
            "--set",
            "style.reaction_time=0.3",
        ]
    )
    assert code == 0, err
    assert "fmpy validate: no problems" in text
    start = {v.name: v.start for v in read_model_description(str(out)).modelVariables}
    assert float(start["workplace.layout.b"]) == 12.0
    assert float(start["operator.style.reaction_time"]) == 0.3


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fmu", "export", "operator", "-o", "x.zip"], "must end in .fmu"),
        (["fmu", "export", "plant", "-o", "p.fmu", "--operator", "o.toml"], "--operator is for"),
        (["fmu", "export", "operator", "-o", "o.fmu", "--set", "style.nope=1"], "nope"),
        (["fmu", "export", "operator", "-o", "/no/such/dir/o.fmu"], "no such directory"),
    ],
)
def test_export_refuses_bad_requests_with_one_line(
    argv: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _, err = _cli(argv)
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1, err


def test_the_slave_refuses_other_sources_in_its_process(tmp_path: Path) -> None:
    # dbc here is the repository's; a digest of other sources must be refused
    problem = slave.bundle_problem(tmp_path, {"dbc": "0" * 64})
    assert problem is not None and "another version of 'dbc'" in problem
    assert (
        slave.bundle_problem(tmp_path, {"dbc": slave.tree_digest(Path(contract.__file__).parent)})
        is None
    )


def test_ports_round_trip_their_fields() -> None:
    by = interface.port_by_name()
    assert by["VEHICLE_POSE.Orientation"].to_fmu(190.0) == pytest.approx(-170.0)
    assert by["BJM1.Y_Axis"].to_fmu(0.5) == 50.0 and by["BJM1.Y_Axis"].from_fmu(-100.0) == -1.0
    collision = by["VEHICLE_MOTION.Collision"]
    assert collision.from_fmu(collision.to_fmu("PILE")) == "PILE"
    phase = by["OPERATOR_STATUS.Phase"]
    assert phase.to_fmu("P4_REVERSING") == 40
    assert by["MACHINE_CONTROLS.Direction"].to_fmu(-1) == -1
    assert by["MACHINE_CONTROLS.ThrottleRequest"].to_fmu(0.25) == 25.0
