"""``loaderbus run`` end to end: hub, logger, operator-ecu and plant-ecu as processes."""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers.processes import run, running

from bus.mcaplog.reader import load_log
from dbc import contract
from dbc.parameters import ConfigError
from loaderbus.replay import load_frames
from loaderbus.scenario import build, route

RUN = [sys.executable, "-m", "loaderbus.cli", "run", "--quiet"]


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("run") / "session"
    scenario = out.parent / "scenario.toml"
    # a truck this loader can dump into (side boards up to its dump clearance, 2.99 m)
    scenario.write_text("[workplace.receiver]\nheight = 2.9\n")
    done = run(
        [
            *RUN,
            "--cycles",
            "2",
            "--out",
            str(out),
            "--scenario",
            str(scenario),
            "--set",
            "workplace.layout.b=11",
            "--set",
            "lift_control.scale=0.9",
        ],
        timeout=240,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return out, done.stdout


def test_the_run_folder_has_log_summary_config_and_figures(session: tuple[Path, str]) -> None:
    out, stdout = session
    for name in (
        "bus.mcap",
        "summary.json",
        "config.toml",
        "plant.toml",
        "operator.toml",
        "workplace.toml",
        "plant-ecu.log",
        "operator-ecu.log",
        "logger.log",
    ):
        assert (out / name).is_file(), name
    assert list(out.glob("*.png")), "figures are written into the run folder"
    assert "t/h" in stdout and "run folder" in stdout


def test_scenario_and_set_reach_the_effective_configuration(session: tuple[Path, str]) -> None:
    out, _ = session
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["workplace"]["layout"]["b"] == 11.0
    assert cfg["workplace"]["receiver"]["height"] == 2.9
    assert cfg["plant"]["lift_control"]["scale"] == 0.9
    plant = tomllib.loads((out / "plant.toml").read_text())
    assert plant["lift_control"]["scale"] == 0.9
    # the log is self-describing: the same configuration is stored in it
    stored = load_log(out / "bus.mcap").config
    assert stored["workplace"]["layout"]["b"] == 11.0
    assert stored["run"]["schedule"] == "lockstep" and stored["run"]["cycles"] == 2
    assert cfg["run"]["schedule"] == "lockstep"


def test_summary_json_has_the_documented_keys_and_sensible_values(
    session: tuple[Path, str],
) -> None:
    out, _ = session
    s = json.loads((out / "summary.json").read_text())
    assert [c["completed"] for c in s["cycles"]] == [True, True]
    operator = tomllib.loads((out / "operator.toml").read_text())
    rated_t = operator["knowledge"]["rated_payload"] / 1000.0
    # every bucket as full as the operator means to fill it (less a 0.5 t margin), and no
    # more than a heaped bucket can physically hold
    bucket_min_t = operator["filling"]["full_fraction"] * rated_t - 0.5
    bucket_max_t = 1.1 * rated_t
    for c in s["cycles"]:
        # a short loading cycle on a 10 m x 11 m V: well under a minute and under 90 m
        # (a return leg that wanders off across the site fails here)
        assert 5.0 < c["duration_s"] < 60.0
        assert 5.0 < c["distance_m"] < 90.0
        rp = c["reversing_point"]
        assert rp["x_m"] > 0.0 and rp["z_m"] > 0.0, "reverses inside the quadrant"
        assert 0.0 < c["reverse_distance_m"] < c["distance_m"]
        ar = c["arrival"]
        assert ar["z_m"] > 0.0, "never enters the receiver"
        assert abs(ar["theta_deg"] - 90.0) < 20.0, "arrives about perpendicular"
        assert ar["bucket_height_m"] > 2.5
        assert c["wait_at_receiver_s"] >= 0.0
        assert 0.0 < c["fuel_l"] < 2.0
        assert bucket_min_t < c["payload_t"] < bucket_max_t
        starts = [p["start_s"] for p in c["phases"]]
        assert starts == sorted(starts)
        assert all(p["end_s"] >= p["start_s"] for p in c["phases"])
    t = s["totals"]
    assert t["tonnes"] == pytest.approx(sum(c["payload_t"] for c in s["cycles"]))
    assert 50.0 < t["tonnes_per_hour"] < 2000.0
    assert t["tonnes_per_litre"] > 1.0
    assert math.isclose(t["duration_s"], sum(c["duration_s"] for c in s["cycles"]), rel_tol=1e-6)


def test_every_side_spoke_on_the_bus(session: tuple[Path, str]) -> None:
    out, _ = session
    log = load_log(out / "bus.mcap")
    for name in (
        "MACHINE_CONTROLS",
        "BJM1",
        "OPERATOR_STATUS",
        "SIM_TICK_ACK",
        "EEC1",
        "ETC2",
        "LFE1",
        "CCVS1",
        "VEHICLE_POSE",
        "VEHICLE_MOTION",
        "IMPLEMENT_STATE",
        "PAYLOAD",
        "SIM_TICK",
    ):
        assert len(log.messages[name].t_s) > 10, name


def test_the_lockstep_log_is_stamped_with_simulated_time(session: tuple[Path, str]) -> None:
    """Any MCAP tool sees the DBC's cycle times (issue 13: EEC1 every 7 ms in a log stamped
    with arrival times); the arrival time stays in each raw record."""
    out, _ = session
    log = load_log(out / "bus.mcap")
    period_ns = round(contract.tick_period_s() * 1e9)
    for name in ("EEC1", "VEHICLE_POSE", "MACHINE_CONTROLS", "SIM_TICK"):
        steps = np.diff(log.messages[name].log_time_ns)
        cycle_ns = contract.load_database().get_message_by_name(name).cycle_time * 1_000_000
        assert (steps == cycle_ns).mean() > 0.99, name  # a start-up resend may repeat one
        assert steps.min() >= 0, name
    ticks = log.messages["SIM_TICK"]
    np.testing.assert_array_equal(ticks.log_time_ns, np.round(ticks.t_s * 1e9).astype(np.int64))
    assert ticks.log_time_ns[0] == 0 and ticks.log_time_ns[-1] % period_ns == 0
    arrived = np.array([f.timestamp for f in load_frames(out / "bus.mcap").frames])
    assert len(arrived) == len(log.frames) and arrived.min() > 1.6e9  # the wall clock
    assert np.all(np.diff(arrived) >= 0)


def test_two_runs_give_identical_decoded_logs(tmp_path: Path) -> None:
    logs = []
    for i in range(2):
        out = tmp_path / f"r{i}"
        done = run([*RUN, "--cycles", "1", "--out", str(out), "--no-report"], timeout=240)
        assert done.returncode == 0, done.stdout + done.stderr
        logs.append(load_log(out / "bus.mcap"))
    a, b = logs
    assert set(a.messages) == set(b.messages)
    for name, sa in a.messages.items():
        sb = b.messages[name]
        assert np.array_equal(sa.t_s, sb.t_s), name
        for sig, values in sa.signals.items():
            assert np.array_equal(values, sb.signals[sig]), f"{name}.{sig}"


def _poses(mcap: Path) -> int:
    if not mcap.exists():
        return 0
    try:
        return len(load_log(mcap).messages["VEHICLE_POSE"].t_s)
    except Exception:  # header not flushed yet
        return 0


def test_ctrl_c_stops_every_child_and_leaves_a_readable_log(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    with running([*RUN, "--cycles", "100", "--out", str(out), "--no-report"]) as proc:
        mcap = out / "bus.mcap"
        deadline = time.monotonic() + 120
        while _poses(mcap) < 200:  # about 4 s of simulated driving, flushed to disk
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run never got going"
            time.sleep(0.5)
        os.kill(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert "interrupted" in stdout
    log = load_log(mcap)
    assert len(log.messages["VEHICLE_POSE"].t_s) >= 200


def test_bad_parameters_are_one_clear_error(tmp_path: Path) -> None:
    done = run([*RUN, "--set", "nosuch.key=1", "--out", str(tmp_path / "x")], timeout=60)
    assert done.returncode == 2
    assert "no section 'nosuch'" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-i", "virtual"], "inside one process only"),
        (["--cycles", "0"], "--cycles must be at least 1"),
        (["--max-time", "-1"], "--max-time must be positive"),
    ],
)
def test_impossible_sessions_are_refused_with_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    done = run([*RUN, *args, "--out", str(tmp_path / "x")], timeout=60)
    assert done.returncode == 2
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_set_items_route_to_the_side_that_has_the_section() -> None:
    cfg = build()
    assert route("layout.b=12", cfg) == ("workplace", "layout.b=12")
    assert route("plant.lift_control.scale=0.5", cfg) == ("plant", "lift_control.scale=0.5")
    assert route("lift_control.scale=0.5", cfg)[0] == "plant"
    shared = next(s for s in cfg.plant if s in cfg.operator)
    with pytest.raises(ConfigError, match="prefix it"):
        route(f"{shared}.x=1", cfg)
    # a section on both sides: the key decides where only one side has it
    assert route("emptying.shakes_rough=0", cfg) == ("operator", "emptying.shakes_rough=0")
    assert route("emptying.full_rate=3", cfg) == ("plant", "emptying.full_rate=3")
