"""`loaderbus view`: the .rrd passes `rerun rrd verify`, holds the documented entity paths
with the expected sample counts, and the real viewer (headless, Mesa lavapipe) draws every
view of the default blueprint. Also the live listener, fed the same frames."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_viz_derive import write_synthetic_mcap

from bus import cli
from bus.mcaplog.reader import load_log
from bus.viz import blueprint, derive, rerun_log


def _env(tmp: Path) -> dict[str, str]:
    home = tmp / "home"
    home.mkdir(exist_ok=True)
    return dict(os.environ, HOME=str(home), XDG_RUNTIME_DIR=str(home), RUST_LOG="error")


def _rerun(args: list[str], tmp: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(rerun_log.viewer_binary()), *args],
        env=_env(tmp),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def rows_per_entity(rrd: Path, tmp: Path) -> dict[tuple[str, str], int]:
    """(entity path, data column) -> rows, summed over chunks (`rerun rrd print`)."""
    out = _rerun(["rrd", "print", str(rrd)], tmp)
    assert out.returncode == 0, out.stderr
    rows: dict[tuple[str, str], int] = defaultdict(int)
    for m in re.finditer(r"with (\d+) rows .*? - (\S+) - data columns: \[([^\]]*)\]", out.stdout):
        for column in m.group(3).split():
            rows[(m.group(2), column)] += int(m.group(1))
    return dict(rows)


def documented_paths() -> list[str]:
    doc = rerun_log.__doc__ or ""
    return sorted({p for p in re.findall(r"``(/[^`<]+)``", doc) if "*" not in p})


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path, Path]]:
    tmp = tmp_path_factory.mktemp("view")
    mcap = tmp / "cycle.mcap"
    write_synthetic_mcap(mcap)
    rrd = tmp / "cycle.rrd"
    assert cli.main(["view", str(mcap), "--rrd", str(rrd)]) == 0
    yield mcap, rrd, tmp


def test_rrd_verifies(converted: tuple[Path, Path, Path]) -> None:
    _, rrd, tmp = converted
    out = _rerun(["rrd", "verify", str(rrd)], tmp)
    assert out.returncode == 0, out.stdout + out.stderr


def test_rrd_holds_the_documented_paths_with_every_sample(
    converted: tuple[Path, Path, Path],
) -> None:
    mcap, rrd, tmp = converted
    decoded = load_log(mcap)
    rows = rows_per_entity(rrd, tmp)
    entities = {path for path, _ in rows}
    missing = [p for p in documented_paths() if p not in entities]
    assert not missing, f"documented but not in the recording: {missing}"
    # raw signals: one scalar per decoded frame of that message
    for name, signal in (
        ("EEC1", "EngineSpeed"),
        ("LFE1", "EngineFuelRate"),
        ("VEHICLE_MOTION", "Speed"),
        ("BJM1", "Y_AxisPosition"),
    ):
        n = decoded.messages[name].t_s.size
        assert n > 0
        assert rows[(f"/can/{name}/{signal}", "Scalars:scalars")] == n, (name, signal)
    # derived: one sample per point of the common time base
    cs = derive.cycle_series(decoded)
    assert rows[("/paper/fig13/lift", "Scalars:scalars")] == int(np.sum(~np.isnan(cs.lift)))
    assert rows[("/paper/location/machine/front", "Transform3D:translation")] == len(cs)
    assert rows[("/paper/harmony/now", "Points2D:positions")] == int(
        np.sum(~np.isnan(cs.distance) & ~np.isnan(cs.bucket_height))
    )

    # one text entry per phase change (0, 1a, 2, 3, 4, 5, 6, 7) and the DM1 fault on/off
    def entries(path: str) -> int:
        return max(v for (p, _), v in rows.items() if p == path)

    assert entries("/log/phase") == 8
    assert entries("/log/dm1/DM1_ENGINE") == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def viewer(tmp_path: Path) -> Iterator[object]:
    """The real viewer binary, headless, on a free loopback port; always stopped."""
    from rerun.experimental import ViewerClient

    port = _free_port()
    proc = subprocess.Popen(
        [
            str(rerun_log.viewer_binary()),
            "--headless",
            "--hide-welcome-screen",
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--window-size",
            "1400x900",
        ],
        env=_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        client = None
        for _ in range(100):
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                if proc.returncode == 102 or "render context" in err:
                    pytest.skip(f"no Vulkan driver (install mesa-vulkan-drivers): {err[-300:]}")
                pytest.fail(f"viewer exited with {proc.returncode}: {err[-500:]}")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                break
            except Exception:
                time.sleep(0.1)
        assert client is not None, "viewer did not answer"
        yield client
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _drawn_fraction(png: Path) -> float:
    """Fraction of pixels that differ clearly from the view's most common (background) colour."""
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(png))[..., :3]
    flat = (img.reshape(-1, 3) * 255).astype(np.int32)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[np.argmax(counts)]
    return float(np.mean(np.abs(flat - background).sum(axis=1) > 60))


def test_viewer_draws_every_view_of_the_default_blueprint(
    converted: tuple[Path, Path, Path], viewer: object, tmp_path: Path
) -> None:
    _, rrd, _ = converted
    client = viewer
    client.open(str(rrd))  # type: ignore[attr-defined]
    state = None
    for _ in range(100):
        state = client.get_state()  # type: ignore[attr-defined]
        if not state.loading and state.recordings and len(state.views) == len(blueprint.VIEW_NAMES):
            break
        time.sleep(0.1)
    assert state is not None
    views = {v.name: v for v in state.views}
    assert set(views) == set(blueprint.VIEW_NAMES)
    # the moment after the reversing point, as the README's picture shows it
    client.set_time(blueprint.TIMELINE, duration=17.0, play_state="paused")  # type: ignore[attr-defined]
    time.sleep(0.5)
    client.save_screenshot(str(tmp_path / "all.png"))  # type: ignore[attr-defined]
    assert _drawn_fraction(tmp_path / "all.png") > 0.05
    for name, view in views.items():
        assert not view.reports, f"{name}: {view.reports}"
        shot = tmp_path / f"{view.view_id}.png"
        client.save_screenshot(str(shot), view_id=view.view_id)  # type: ignore[attr-defined]
        assert _drawn_fraction(shot) > 0.01, f"{name} looks blank"


def test_live_listener_logs_the_same_samples(
    converted: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """Feed the logged frames, in order, to the live listener writing to a file."""
    import can
    import rerun as rr
    from mcap.reader import make_reader

    from bus.mcaplog.schema import RAW_TOPIC, frame_from_json
    from bus.viz.live import RerunLiveListener

    mcap = converted[0]
    out = tmp_path / "live.rrd"
    rec = rr.RecordingStream("loaderbus", recording_id="live")
    rec.save(str(out), default_blueprint=blueprint.default_blueprint())
    decoded = load_log(mcap)
    listener = RerunLiveListener(config=decoded.config, recording=rec)
    with open(mcap, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[RAW_TOPIC]):
            frame = frame_from_json(message.data)
            assert isinstance(frame, can.Message)
            listener(frame)
    listener.stop()
    rec.disconnect()
    rows = rows_per_entity(out, tmp_path)
    for name, signal in (("EEC1", "EngineSpeed"), ("MACHINE_CONTROLS", "ThrottleRequest")):
        assert rows[(f"/can/{name}/{signal}", "Scalars:scalars")] == decoded.messages[name].t_s.size
    cs = derive.cycle_series(decoded)
    assert rows[("/paper/location/machine/front", "Transform3D:translation")] == len(cs)
