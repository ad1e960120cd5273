"""No silent overwrite: no command writes over one of its inputs, an existing output is
kept unless ``--force``, and outputs appear under their name only once complete."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

import pytest

from dbc import files
from dbc.errors import BadInput
from loaderbus import cli, launcher

GOLDEN = Path(__file__).parent / "data" / "golden" / "lockstep_2s.mcap"


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture()
def log(tmp_path: Path) -> Path:
    path = tmp_path / "bus.mcap"
    shutil.copyfile(GOLDEN, path)
    return path


def _refused(code: int, err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    for word in words:
        assert word in lines[0], lines[0]


def test_view_refuses_to_write_its_recording_over_the_log(log: Path) -> None:
    before = log.read_bytes()
    code, _, err = _cli(["view", str(log), "--rrd", str(log)])
    _refused(code, err, "also an input", str(log))
    assert log.read_bytes() == before


def test_view_keeps_an_existing_recording_unless_forced(log: Path) -> None:
    rrd = log.with_suffix(".rrd")
    rrd.write_bytes(b"an older recording")
    code, _, err = _cli(["view", str(log)])
    _refused(code, err, "exists", "--force")
    assert rrd.read_bytes() == b"an older recording"
    code, _, err = _cli(["view", str(log), "--force"])
    assert code == 0, err
    assert rrd.read_bytes() != b"an older recording"
    assert not [p for p in log.parent.iterdir() if ".partial-" in p.name]


def test_recover_refuses_its_input_and_keeps_an_existing_output(log: Path) -> None:
    before = log.read_bytes()
    code, _, err = _cli(["recover", str(log), "-o", str(log)])
    _refused(code, err, "also an input")
    assert log.read_bytes() == before
    out = log.with_name("fixed.mcap")
    out.write_bytes(b"keep me")
    code, _, err = _cli(["recover", str(log), "-o", str(out)])
    _refused(code, err, "exists")
    assert out.read_bytes() == b"keep me"
    code, _, err = _cli(["recover", str(log), "-o", str(out), "--force"])
    assert code == 0, err
    assert out.read_bytes()[:8] == before[:8]  # the MCAP magic: a log, not my bytes


def test_a_recover_of_a_non_log_leaves_an_existing_output_alone(tmp_path: Path) -> None:
    notes = tmp_path / "notes.mcap"
    notes.write_text("not a log\n")
    out = tmp_path / "fixed.mcap"
    out.write_bytes(b"keep me")
    code, _, err = _cli(["recover", str(notes), "-o", str(out), "--force"])
    assert code == 2, err
    assert out.read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed.mcap", "notes.mcap"]


def test_report_keeps_existing_figures_unless_forced(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    out.mkdir()
    (out / "fig13_controls.png").write_bytes(b"mine")
    code, _, err = _cli(["report", str(log), "-o", str(out)])
    _refused(code, err, "fig13_controls.png", "exists")
    assert (out / "fig13_controls.png").read_bytes() == b"mine"
    assert sorted(p.name for p in out.iterdir()) == ["fig13_controls.png"]


def test_log_keeps_an_existing_file_and_never_writes_over_its_config(tmp_path: Path) -> None:
    old = tmp_path / "old.mcap"
    old.write_bytes(b"an older log")
    code, _, err = _cli(["log", "-o", str(old), "-i", "virtual", "--duration", "0"])
    _refused(code, err, "exists", "--force")
    assert old.read_bytes() == b"an older log"
    config = tmp_path / "config.json"
    config.write_text("{}")
    code, _, err = _cli(["log", "-o", str(config), "--config", str(config), "-i", "virtual"])
    _refused(code, err, "also an input")
    assert config.read_text() == "{}"


def test_run_keeps_a_previous_run_folder_before_anything_starts(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"old": true}')
    with pytest.raises(launcher.LaunchError, match="previous run"):
        launcher.run(launcher.RunOptions(out_dir=out, report=False))
    assert (out / "summary.json").read_text() == '{"old": true}'
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_run_with_force_removes_a_previous_runs_outputs_only(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    for name in ("summary.json", "fig05_bucket.png", "notes.txt"):
        (out / name).write_text("old")
    launcher._prepare_out_dir(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_an_output_appears_only_when_complete(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), files.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer died")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]
    files.write_text(target, "new")
    assert target.read_text() == "new"


def test_check_output_names_why(tmp_path: Path) -> None:
    with pytest.raises(BadInput, match="no such directory"):
        files.check_output(tmp_path / "missing" / "x.rrd")
    with pytest.raises(BadInput, match="is a directory"):
        files.check_output(tmp_path, force=True)
