"""Live Rerun views (``loaderbus run/log --rerun``): the viewer comes from rerun-sdk, not
PATH; a viewer that cannot start is a warning and the listener stays out of the way;
with the real viewer (headless) the frames reach it."""

from __future__ import annotations

import logging
import socket
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
import rerun as rr
from test_viz_derive import write_synthetic_mcap

from dbc import contract
from loaderbus.viz import blueprint, live, rerun_log, screenshot


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    assert port != live.VIEWER_PORT
    return port


def _script(path: Path, body: str) -> Path:
    path.write_text(f"#!{sys.executable}\n{body}\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> list[can.Message]:
    """The synthetic V-cycle's frames in bus order (its first 20 s)."""
    from mcap.reader import make_reader

    from bus.mcaplog.schema import RAW_TOPIC, frame_from_json

    mcap = tmp_path_factory.mktemp("live") / "cycle.mcap"
    write_synthetic_mcap(mcap)
    out: list[can.Message] = []
    with open(mcap, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[RAW_TOPIC]):
            frame = frame_from_json(message.data)
            assert isinstance(frame, can.Message)
            out.append(frame)
    return out


def test_the_viewer_is_rerun_sdks_own_binary() -> None:
    exe = rerun_log.viewer_binary()
    assert exe.is_file() and exe.stat().st_mode & stat.S_IXUSR
    assert "rerun_cli" in exe.parts  # shipped with rerun-sdk, found without PATH


@pytest.mark.parametrize(
    "make_viewer, reason",
    [
        (lambda tmp: tmp / "no-such-rerun", "cannot run"),
        (
            lambda tmp: _script(
                tmp / "dies", "import sys; print('no display', file=sys.stderr); sys.exit(3)"
            ),
            "exited with 3: no display",
        ),
    ],
    ids=["absent", "exits"],
)
def test_a_viewer_that_cannot_start_is_a_warning_and_the_bus_goes_on(
    make_viewer: object,
    reason: str,
    tmp_path: Path,
    frames: list[can.Message],
    caplog: pytest.LogCaptureFixture,
) -> None:
    exe = make_viewer(tmp_path)  # type: ignore[operator]
    with caplog.at_level(logging.WARNING, logger="loaderbus.viz.live"):
        listener = live.RerunLiveListener(
            viewer={"executable": exe, "port": _free_port(), "timeout_s": 10.0}
        )
    assert not listener.active and listener.viewer_process is None
    (record,) = [r for r in caplog.records if r.name == "loaderbus.viz.live"]
    assert record.levelno == logging.WARNING and reason in record.getMessage()
    for frame in frames[:2000]:  # a listener without a viewer takes frames and drops them
        listener(frame)
    listener.stop()
    assert listener.frames == 0


def test_a_viewer_that_never_listens_is_stopped(tmp_path: Path) -> None:
    exe = _script(tmp_path / "mute", "import time; time.sleep(60)")
    rec = rr.RecordingStream("loaderbus-test")
    with pytest.raises(live.ViewerNotStarted, match="did not listen"):
        live.spawn_viewer(rec, port=_free_port(), executable=exe, timeout_s=0.5)
    # the conftest fixture fails the test if the sleeping process were left running


@pytest.fixture
def headless(tmp_path: Path) -> Iterator[tuple[live.RerunLiveListener, int]]:
    """A live listener whose viewer is the real binary, headless, on a free port."""
    port = _free_port()
    listener = live.RerunLiveListener(
        viewer={"port": port, "headless": True, "env": screenshot.viewer_env(tmp_path / "home")}
    )
    try:
        if not listener.active:
            pytest.skip("the headless viewer cannot start here (no Vulkan driver?)")
        yield listener, port
    finally:
        proc = listener.viewer_process
        if proc is not None:
            live._stop(proc)


def _skip_if_it_cannot_render(proc: subprocess.Popen[bytes]) -> None:
    """The viewer listens before it renders: without a Vulkan driver it exits with
    ``screenshot.NO_RENDER_CONTEXT`` once it first draws (as the screenshot tests skip)."""
    try:
        code = proc.wait(1.0)
    except subprocess.TimeoutExpired:
        return
    if code == screenshot.NO_RENDER_CONTEXT:
        pytest.skip("the headless viewer cannot render here (no Vulkan driver)")


def test_frames_reach_the_real_viewer_headless(
    headless: tuple[live.RerunLiveListener, int], frames: list[can.Message]
) -> None:
    from rerun.experimental import ViewerClient

    listener, port = headless
    assert listener.viewer_process is not None and listener.viewer_process.poll() is None
    for frame in frames[:3000]:
        listener(frame)
    listener.stop()
    assert listener.frames == 3000
    client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
    import time

    deadline = time.monotonic() + 20.0
    _skip_if_it_cannot_render(listener.viewer_process)
    state = client.get_state()
    while time.monotonic() < deadline and not (
        state.recordings and not state.loading and len(state.views) == len(blueprint.VIEW_NAMES)
    ):
        time.sleep(0.2)
        state = client.get_state()
    assert state.recordings, "the viewer got no recording"
    # the documented entities arrived, over the simulated time the frames cover
    schema = client.get_recording_schema(state.recordings[0].store_id, paths_only=True)
    paths = {e.entity_path for e in schema.entities}
    assert {"/can/EEC1/EngineSpeed", "/paper/location/machine/front", "/log/phase"} <= paths
    (sim,) = [t for t in schema.timelines if t.name == blueprint.TIMELINE]
    last_tick = max(listener._ticks.last or 0, 1)
    assert sim.end is not None and sim.end >= 0.9 * last_tick * contract.tick_period_s() * 1e9
    assert {v.name for v in state.views} == set(blueprint.VIEW_NAMES)


def test_flushes_keep_their_share_of_time_and_the_last_one_logs_everything(
    frames: list[can.Message], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every flush redraws the static views from the whole run; with flushes that take
    1 s of (injected) wall time and a busy fraction of 1/4, the next may start 3 s later,
    however much simulated time passed; stop() logs the rest."""
    now = [0.0]
    logged_until: list[float] = []
    real_log = rerun_log.log_recording

    def slow_log(decoded: object, rec: object, **kw: object) -> dict[str, int]:
        now[0] += 1.0  # this flush costs 1 s
        ends = [float(s.t_s[-1]) for s in decoded.messages.values() if s.t_s.size]  # type: ignore[attr-defined]
        logged_until.append(max(ends, default=0.0))
        return real_log(decoded, rec, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(rerun_log, "log_recording", slow_log)
    rec = rr.RecordingStream("loaderbus-test", recording_id="throttle")
    rec.save(str(tmp_path / "throttle.rrd"))
    listener = live.RerunLiveListener(
        recording=rec, flush_every_s=0.5, busy_fraction=0.25, clock=lambda: now[0]
    )
    half = len(frames) // 2
    for frame in frames[:half]:
        listener(frame)
    assert listener.flushes == 1  # the wall clock stood still after the first flush
    now[0] += 2.9
    for frame in frames[half : half + 200]:
        listener(frame)
    assert listener.flushes == 1  # 3.9 s after its start: its 1 s plus 2.9 s idle < 4 s
    now[0] += 0.2
    for frame in frames[half + 200 :]:
        listener(frame)
    assert listener.flushes == 2
    listener.stop()
    rec.disconnect()
    assert listener.flushes == 3
    assert logged_until == sorted(logged_until)
    assert logged_until[-1] == pytest.approx((listener._ticks.last or 0) * contract.tick_period_s())


def test_the_view_shows_only_frames_the_codec_accepts(
    frames: list[can.Message], tmp_path: Path
) -> None:
    """A frame with a bad CRC (or of the wrong length) is what no ECU would use: the live
    view skips it as the parser does."""
    rec = rr.RecordingStream("loaderbus-test", recording_id="codec")
    rec.save(str(tmp_path / "codec.rrd"))
    listener = live.RerunLiveListener(recording=rec, flush_every_s=1e9)
    pose_id = contract.load_database().get_message_by_name("VEHICLE_POSE").frame_id
    bad = 0
    for frame in frames[:400]:
        if frame.arbitration_id == pose_id and bad < 3:
            broken = can.Message(
                arbitration_id=frame.arbitration_id,
                data=bytes([frame.data[0] ^ 0x5A, *frame.data[1:]]),
                timestamp=frame.timestamp,
            )
            listener.on_message_received(broken)
            bad += 1
        listener.on_message_received(frame)
    poses = sum(1 for f in frames[:400] if f.arbitration_id == pose_id)
    assert bad == 3 and len(listener._series["VEHICLE_POSE"].t) == poses
    assert listener._parser.stats.total["bad_crc"] == 3
    listener.stop()
