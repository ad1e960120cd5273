"""`loaderbus report` / `write_report`: every figure is written, is not blank, and the
plotted data are the log's."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from test_viz_derive import synthetic_log, write_synthetic_mcap

from bus import cli
from bus.mcaplog.reader import load_log
from bus.viz import derive, figures


def _ink(png: Path) -> float:
    """Fraction of non-white pixels."""
    img = np.asarray(mpimg.imread(png))[..., :3]
    return float(np.mean(img.min(axis=2) < 0.9))


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    tmp = tmp_path_factory.mktemp("report")
    a, b = tmp / "a.mcap", tmp / "b.mcap"
    write_synthetic_mcap(a)
    write_synthetic_mcap(b, synthetic_log(a=15.0, start_height=2.0))
    return [a, b]


def test_report_of_one_run_writes_every_figure(logs: list[Path], tmp_path: Path) -> None:
    assert cli.main(["report", str(logs[0]), "-o", str(tmp_path)]) == 0
    names = {figures.FIG13, figures.FIG14, figures.FIG5}
    assert {p.name for p in tmp_path.glob("*.png")} == names
    for name in names:
        png = tmp_path / name
        assert 0.03 < _ink(png) < 0.9, name  # drawn, not a black or empty canvas


def test_report_of_several_runs_adds_overlays(logs: list[Path], tmp_path: Path) -> None:
    paths = figures.write_report([load_log(p) for p in logs], tmp_path)
    assert {p.name for p in paths} >= {figures.COMPARE14, figures.COMPARE5, "fig13_controls_2.png"}
    assert all(p.exists() and _ink(p) > 0.03 for p in paths)


def test_harmony_and_location_plot_the_logged_data(logs: list[Path]) -> None:
    decoded = load_log(logs[0])
    cs = derive.cycle_series(decoded)
    fig = figures.build_figure14(decoded)
    location, harmony = fig.axes[0], fig.axes[1]
    # the phase-coloured pieces together are the logged path / harmony curve
    xs = np.concatenate([ln.get_xdata() for ln in harmony.lines if len(ln.get_xdata()) > 1])
    ys = np.concatenate([ln.get_ydata() for ln in harmony.lines if len(ln.get_xdata()) > 1])
    assert xs.max() == pytest.approx(np.nanmax(cs.distance))
    assert ys.max() == pytest.approx(np.nanmax(cs.bucket_height))
    # the reversing point marker sits at the cusp of the a = b = 10 m path
    markers = [ln for ln in location.lines if ln.get_marker() == "v"]
    assert len(markers) == 1
    assert float(markers[0].get_xdata()[0]) == pytest.approx(17.07, abs=0.1)
    assert float(markers[0].get_ydata()[0]) == pytest.approx(17.07, abs=0.1)
    labels = {t.get_text() for t in location.get_legend().get_texts()}
    assert {"pile", "load receiver"} <= labels
    fig13 = figures.build_figure13(decoded)
    lift_axis = fig13.axes[list(derive.CONTROL_SIGNALS).index("lift")]
    (line,) = lift_axis.lines
    np.testing.assert_allclose(line.get_ydata(), cs.lift, atol=1e-9)
