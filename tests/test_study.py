"""``loaderbus study`` end to end: a 12-variant grid gives the same table, byte for byte,
from the process pool, after Ctrl-C and ``--resume``, and from a Dask ``LocalCluster`` on
loopback; failed variants are rows with their reason while the rest finish; the three
runners agree; the paper's Fig. 15-17 directions hold on the built-in studies' tables.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from distributed import LocalCluster
from helpers.processes import running

from dbc.workplace import load_values
from loaderbus import cli, scenario
from loaderbus.commands import study as study_cmd
from loaderbus.study import builtin, driver, results, runner, spec
from loaderbus.study.executors import DaskExecutor, PoolExecutor, SerialExecutor

GRID = """
[study]
name = "grid12"
cycles = 1
metrics = [
    "productivity_tph", "efficiency_tpl", "control_effort", "lever_reversals",
    "full_throttle_share", "harmony_straightness", "path_length_m",
    "cycle.reversing_point.x_m", "cycle.arrival.bucket_height_m", "totals.tonnes",
]
[vary]
"layout.b" = [10.0, 12.0, 14.0]
"lift_control.scale" = [0.7, 1.0]
"style.mode" = ["rough", "smooth"]
"""

FAULTS = """
[study]
name = "faults"
cycles = 1
metrics = ["productivity_tph", "totals.tonnes"]
[vary]
"layout.b" = [10.0, -5.0, 11.0, 12.0]
"""
#: Variant 2 raises inside its session, variant 3 kills its worker process every time.
FAULT_INJECTION = {2: "raise", 3: "exit"}

#: Wall-clock deadline for a whole study in these tests (a loaded 2-core machine).
DEADLINE_S = 420.0


#: The default truck's side board over ground, m (the workplace file).
RECEIVER_HEIGHT_M = float(load_values()["receiver"]["height"])


def _study(text: str) -> spec.Study:
    return spec.parse(tomllib.loads(text), source="test", default_name="t")


def _tables(out: Path) -> tuple[bytes, bytes]:
    return (out / results.CSV).read_bytes(), (out / results.JSON).read_bytes()


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("grid") / "grid12.toml"
    path.write_text(GRID)
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Iterator[driver.Outcome]:
    """The grid on the local process pool, two workers."""
    out = tmp_path_factory.mktemp("pool") / "grid12"
    options = driver.Options(out_dir=out, quiet=True, figures=False)
    yield driver.run_study(_study(GRID), options, PoolExecutor(2))


def test_the_pool_gives_one_row_per_variant_with_its_parameters_and_metrics(
    reference: driver.Outcome,
) -> None:
    rows = reference.rows
    assert len(rows) == 12 and [r["variant"] for r in rows] == list(range(12))
    assert all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]
    assert {(r["layout.b"], r["lift_control.scale"], r["style.mode"]) for r in rows} == {
        (b, s, m) for b in (10.0, 12.0, 14.0) for s in (0.7, 1.0) for m in ("rough", "smooth")
    }
    for r in rows:
        assert r["productivity_tph"] > 0 and r["totals.tonnes"] > 5.0
    journal = results.Journal(reference.out_dir / results.JOURNAL).load()
    assert set(journal) == {v.key for v in reference.variants}
    header = (reference.out_dir / results.CSV).read_text().splitlines()[0].split(",")
    assert header == results.columns(reference_study())
    assert (reference.out_dir / results.PARQUET).exists()


def reference_study() -> spec.Study:
    return _study(GRID)


def _wait_for_lines(path: Path, n: int, proc: Any, deadline_s: float) -> int:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if path.exists():
            lines = path.read_text().count("\n")
            if lines >= n:
                return lines
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n} results in {path} after {deadline_s} s")


def test_ctrl_c_keeps_what_finished_and_resume_completes_the_same_table(
    reference: driver.Outcome, grid_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "grid12"
    argv = [sys.executable, "-m", "loaderbus.cli", "study", str(grid_file), "--out", str(out)]
    with running([*argv, "-j", "2", "--no-figures", "-q"], stdin=None) as proc:
        _wait_for_lines(out / results.JOURNAL, 3, proc, DEADLINE_S)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout and "--resume" in stdout
    kept = results.Journal(out / results.JOURNAL).load()
    assert 3 <= len(kept) < 12
    rows = results.read_table(out / results.JSON)
    assert sum(r["status"] == "missing" for r in rows) == 12 - len(kept)
    assert not (out / "figures").exists()

    with running([*argv, "--resume", "-q"], stdin=None) as proc:
        stdout, stderr = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, stderr
    assert f"{12 - len(kept)} run now" in stdout and f"{len(kept)} resumed" in stdout
    lines = (out / results.JOURNAL).read_text().splitlines()
    assert len(lines) == 12  # nothing that had finished ran again
    assert _tables(out) == _tables(reference.out_dir)
    figures = {p.name for p in (out / "figures").iterdir()}
    assert {"tph_vs_tpl.png", "sensitivity.png", "kpi_vs_layout.b.png"} <= figures


def test_a_local_cluster_gives_the_pools_table_and_a_dying_worker_loses_one_variant(
    reference: driver.Outcome, tmp_path: Path
) -> None:
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        dask = DaskExecutor(cluster)
        options = driver.Options(out_dir=tmp_path / "grid12", quiet=True, figures=False)
        outcome = driver.run_study(_study(GRID), options, dask)
        assert outcome.workers == 2
        assert _tables(outcome.out_dir) == _tables(reference.out_dir)  # row for row, bytes

        faults = _study(FAULTS)
        faults.faults = dict(FAULT_INJECTION)
        options = driver.Options(out_dir=tmp_path / "faults", quiet=True, figures=False)
        rows = driver.run_study(faults, options, DaskExecutor(cluster)).rows
    _assert_faults(rows, "Dask KilledWorker")


def test_failed_variants_are_rows_with_their_reason_and_the_rest_finish(tmp_path: Path) -> None:
    faults = _study(FAULTS)
    faults.faults = dict(FAULT_INJECTION)
    options = driver.Options(out_dir=tmp_path / "faults", quiet=True)
    outcome = driver.run_study(
        faults, options, PoolExecutor(2), figure_writer=study_cmd.write_figures
    )
    _assert_faults(outcome.rows, "exit 70")
    assert (tmp_path / "faults" / "figures" / "kpi_vs_layout.b.png").exists()
    lines = (tmp_path / "faults" / results.JOURNAL).read_text().splitlines()
    assert len(lines) == 4  # the dying variant is reported once, after its retry


def _assert_faults(rows: list[dict[str, Any]], died: str) -> None:
    assert [r["status"] for r in rows] == ["ok", "failed", "failed", "failed"]
    assert rows[0]["productivity_tph"] > 0
    assert rows[1]["reason"].startswith("refused: workplace: layout.b = -5")
    assert rows[2]["reason"] == "error: InjectedFault: injected fault (test)"
    assert rows[3]["reason"].startswith("worker died twice") and died in rows[3]["reason"]
    for r in rows[1:]:
        assert math.isnan(r["productivity_tph"])  # a failure is never averaged in


def test_a_session_that_does_not_finish_in_time_fails_on_liveness() -> None:
    cfg = scenario.defaults().to_dict()
    task = {"index": 0, "key": "k", "config": cfg, "cycles": 1, "max_time": 3.0, "runner": "cosim"}
    result = runner.run_task(task)
    assert result["status"] == "failed"
    assert result["reason"] == (
        "liveness: only 0 of 1 cycles completed within 3 s of simulated time"
    )
    assert result["metrics"]["session.sim_time_s"] == pytest.approx(3.0)


def test_the_three_runners_judge_the_same_frames() -> None:
    cfg = scenario.defaults().to_dict()
    task = {"index": 0, "key": "k", "config": cfg, "cycles": 1, "max_time": 60.0}
    out = {r: runner.run_task({**task, "runner": r}) for r in ("cosim", "bus", "processes")}
    for r in ("bus", "processes"):
        assert out[r]["status"] == "ok", out[r]["reason"]
        assert out[r]["metrics"] == out["cosim"]["metrics"], r
        assert out[r]["summary"] == out["cosim"]["summary"], r


def _paper_study(name: str, tmp_path: Path) -> list[dict[str, Any]]:
    study = builtin.load(name)
    options = driver.Options(out_dir=tmp_path / name, quiet=True)
    # in this process: two short variants do not pay for starting workers
    outcome = driver.run_study(
        study, options, SerialExecutor(), figure_writer=study_cmd.write_figures
    )
    rows = outcome.rows
    assert [r["status"] for r in rows] == ["ok", "ok"], [r["reason"] for r in rows]
    figures = tmp_path / name / "figures"
    assert (figures / "overlay_location_harmony.png").exists()
    assert (figures / "overlay_bucket.png").exists()
    for r in rows:  # both arrive high enough to empty, without waiting long in 5a
        # the hinge pin above the truck's side board (the default body: 2.8 m)
        assert r["cycle.arrival.bucket_height_m"] > RECEIVER_HEIGHT_M
        assert r["wait_5a_s"] <= 2.0
    return rows


def _from_origin(r: dict[str, Any]) -> float:
    return math.hypot(r["cycle.reversing_point.x_m"], r["cycle.reversing_point.z_m"])


def test_fig15_two_receiver_positions_two_adapted_paths(tmp_path: Path) -> None:
    near, far = _paper_study("fig15", tmp_path)
    assert far["cycle.arrival.x_m"] > near["cycle.arrival.x_m"] + 3.0  # at each receiver
    assert far["path_length_m"] > near["path_length_m"]
    assert abs(_from_origin(far) - _from_origin(near)) > 0.5  # another reversing point
    for r in (near, far):
        assert abs(r["cycle.arrival.theta_deg"] - 90.0) <= 3.0


def test_fig16_slower_lift_reverses_later_on_a_longer_path(tmp_path: Path) -> None:
    base, slow = _paper_study("fig16", tmp_path)
    assert _from_origin(slow) > _from_origin(base) + 0.5
    assert slow["cycle.reverse_distance_m"] > base["cycle.reverse_distance_m"] + 1.0
    assert slow["path_length_m"] > base["path_length_m"] + 1.0
    # the paper claims the longer path, not a longer cycle: here the base's tighter V
    # turns past square and is unwound at creep speed, which costs it about as much
    # time as the slow lift's longer path (README, the envelope)


def test_fig17_higher_bucket_at_phase_2_reverses_earlier_on_a_shorter_path(
    tmp_path: Path,
) -> None:
    low, high = _paper_study("fig17", tmp_path)
    assert high["leaving_bucket_height_m"] > low["leaving_bucket_height_m"] + 0.5
    assert _from_origin(high) < _from_origin(low) - 0.5
    assert high["path_length_m"] < low["path_length_m"] - 1.0


def test_study_command_errors_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["study", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"loaderbus study: error: {tmp_path / 'none.toml'}: no such study file"]
    bad = tmp_path / "bad.toml"
    bad.write_text('[vary]\n"layout.b" = { range = [1.0, 2.0] }\n')
    assert cli.main(["study", str(bad)]) == 2
    assert "num = N or step" in capsys.readouterr().err
    out = tmp_path / "out"
    out.mkdir()
    (out / results.JOURNAL).write_text(json.dumps({"key": "x"}) + "\n")
    good = tmp_path / "good.toml"
    good.write_text('[vary]\n"layout.b" = [10.0]\n')
    assert cli.main(["study", str(good), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli.main(["study", "fig18"]) == 2
