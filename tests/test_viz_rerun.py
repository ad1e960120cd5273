"""`loaderbus view`: the .rrd passes `rerun rrd verify`, holds the documented entity paths
with the expected sample counts, and the real viewer (headless, Mesa lavapipe) draws every
view of the default blueprint. Also the live listener, fed the same frames."""

from __future__ import annotations

import re
import subprocess
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_viz_derive import write_synthetic_mcap

from bus.mcaplog.reader import load_log
from loaderbus import cli
from loaderbus.viz import blueprint, derive, layout, rerun_log, screenshot


def _env(tmp: Path) -> dict[str, str]:
    return screenshot.viewer_env(tmp / "home")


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
    write_synthetic_mcap(mcap, gap_at_tick=100)  # with a gap in the bus link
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
    # the gap the logger recorded, placed at the last frame before it
    assert [e.event for e in decoded.events] == ["lost", "restored"]
    assert entries("/log/bus_link") == 1


#: Windows of the screenshot tests: the README's, and a narrow, tall one (the diagram
#: views then are taller than their bounds: fitted by width) and a wide, low one (fitted
#: by height, centred).
WINDOWS = [(1400, 900), (1000, 1100), (1800, 800)]


@pytest.fixture(scope="module", params=WINDOWS, ids=lambda w: f"{w[0]}x{w[1]}")
def shots(
    request: pytest.FixtureRequest,
    converted: tuple[Path, Path, Path],
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[screenshot.Shots]:
    """Screenshots of the real viewer (headless, on a free loopback port, always stopped)
    at 17 s, the moment after the reversing point the README's picture shows."""
    _, rrd, _ = converted
    window: tuple[int, int] = request.param
    out = tmp_path_factory.mktemp(f"shots{window[0]}x{window[1]}")
    try:
        with screenshot.headless_viewer(out / "home", window=window) as client:
            yield screenshot.capture(client, rrd, out, 17.0)
    except screenshot.ViewerUnavailable as e:
        pytest.skip(f"{e} (install mesa-vulkan-drivers)")


def _pixels(png: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return (np.asarray(mpimg.imread(png))[..., :3] * 255).astype(np.int32)


def _drawn_fraction(png: Path) -> float:
    """Fraction of pixels that differ clearly from the view's most common (background) colour."""
    flat = _pixels(png).reshape(-1, 3)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[np.argmax(counts)]
    return float(np.mean(np.abs(flat - background).sum(axis=1) > 60))


def _coloured(png: Path) -> np.ndarray:
    """Mask of the clearly coloured pixels: the phase-coloured lines and labels (the
    background, axes, tick labels and the 'now' marker are grey or white)."""
    img = _pixels(png)
    return (img.max(axis=2) - img.min(axis=2)) > 45


def test_viewer_draws_every_view_of_the_default_blueprint(shots: screenshot.Shots) -> None:
    assert set(shots.views) == set(blueprint.VIEW_NAMES)
    assert _drawn_fraction(shots.window) > 0.05
    for name, png in shots.views.items():
        assert not shots.reports[name], f"{name}: {shots.reports[name]}"
        assert _drawn_fraction(png) > 0.01, f"{name} looks blank"


@pytest.mark.parametrize("view", [blueprint.HARMONY, blueprint.FIG5])
def test_diagram_fits_its_view(
    shots: screenshot.Shots, converted: tuple[Path, Path, Path], view: str
) -> None:
    """The plotted curve lies where the layout puts it and nothing is cut at the edges.

    Expected columns: the visual bounds (plotted area + margins, view units) fitted into
    the view keeping the aspect ratio and centred, as Rerun draws them; the curve's
    leftmost and rightmost coloured columns must be there (within the line and label
    width), inside the view, and no coloured pixel may touch the view's edges.
    """
    cs = derive.cycle_series(load_log(converted[0]))
    xs = cs.distance if view == blueprint.HARMONY else cs.bucket_angle
    d = layout.Diagram.of(xs, cs.bucket_height)
    u = d.to_view(xs, cs.bucket_height)[:, 0]
    mask = _coloured(shots.views[view])
    h, w = mask.shape
    (bx0, bx1), (by0, by1) = layout.view_bounds()
    scale = min(w / (bx1 - bx0), h / (by1 - by0))  # px per view unit
    offset = (w - scale * (bx1 - bx0)) / 2
    expect_left = offset + scale * (np.nanmin(u) - bx0)
    expect_right = offset + scale * (np.nanmax(u) - bx0)
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    assert cols.size and rows.size, f"{view}: no curve drawn"
    tolerance = 0.04 * w + 4  # line width and the phase label drawn on the curve's end
    assert abs(cols[-1] - expect_right) <= tolerance, (cols[-1], expect_right, w)
    assert abs(cols[0] - expect_left) <= tolerance, (cols[0], expect_left, w)
    fitted = scale * (bx1 - bx0)  # the view's width, or less when the view is wider
    assert cols[-1] - cols[0] >= 0.5 * fitted  # spans most of it
    edge = max(2, int(0.01 * w))
    assert cols[0] >= edge and cols[-1] < w - edge, f"{view}: curve cut at a side"
    assert rows[0] >= edge and rows[-1] < h - edge, f"{view}: curve cut at the top/bottom"


def test_location_plot_shows_the_machine_at_its_pose(
    shots: screenshot.Shots, converted: tuple[Path, Path, Path]
) -> None:
    """The machine's frames (yellow) are drawn, and nowhere near the view's edges."""
    img = _pixels(shots.views[blueprint.LOCATION])
    yellow = np.abs(img - np.array([250, 200, 40])).sum(axis=2) < 60
    assert yellow.sum() > 100
    rows, cols = np.flatnonzero(yellow.any(axis=1)), np.flatnonzero(yellow.any(axis=0))
    h, w = yellow.shape
    assert rows[0] > 0 and rows[-1] < h - 1 and cols[0] > 0 and cols[-1] < w - 1


def test_live_listener_logs_the_same_samples(
    converted: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """Feed the logged frames, in order, to the live listener writing to a file."""
    import can
    import rerun as rr
    from mcap.reader import make_reader

    from bus.mcaplog.schema import RAW_TOPIC, frame_from_json
    from loaderbus.viz.live import RerunLiveListener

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


def test_location_bounds_hold_the_site_and_the_machine_at_every_pose(
    converted: tuple[Path, Path, Path],
) -> None:
    decoded = load_log(converted[0])
    cs = derive.cycle_series(decoded)
    (x0, x1), (y0, y1) = rerun_log.location_bounds(decoded, cs)
    geo = derive.frame_geometry(decoded.config.get("plant"))
    site = rerun_log.site_of(decoded)
    for i in range(0, len(cs), 25):
        outlines = derive.frame_outlines(cs.x[i], cs.z[i], cs.theta[i], cs.articulation[i], geo)
        for pts in [*outlines.values(), *site.outlines()]:
            # view space: x as is, y = -z
            assert np.all((x0 < pts[:, 0]) & (pts[:, 0] < x1))
            assert np.all((y0 < -pts[:, 1]) & (-pts[:, 1] < y1))
    # before a run (live): the site widened by the machine's length
    (lx0, lx1), (ly0, ly1) = rerun_log.location_bounds(decoded)
    site_pts = np.vstack(site.outlines())
    reach = geo.front_overhang + geo.hinge_to_front_axle + geo.hinge_to_rear_axle
    assert lx0 <= site_pts[:, 0].min() - reach and lx1 >= site_pts[:, 0].max() + reach
    assert ly0 <= -site_pts[:, 1].max() - reach and ly1 >= -site_pts[:, 1].min() + reach


def test_screenshot_of_a_recording(converted: tuple[Path, Path, Path], tmp_path: Path) -> None:
    """`loaderbus view --screenshot`'s library call: one PNG of the window size asked for."""
    _, rrd, _ = converted
    png = tmp_path / "shot.png"
    try:
        screenshot.screenshot(rrd, png, 17.0, window=(1000, 700), settle_s=0.3)
    except screenshot.ViewerUnavailable as e:
        pytest.skip(str(e))
    assert _pixels(png).shape[:2] in ((700, 1000), (1400, 2000))  # 1x or HiDPI 2x
    assert _drawn_fraction(png) > 0.05
