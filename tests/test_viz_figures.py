"""`loaderbus report` / `write_report`: every figure is written, is not blank, and the
plotted data are the log's."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from test_viz_derive import synthetic_log, write_synthetic_mcap

from bus.mcaplog.reader import load_log
from loaderbus import cli
from loaderbus.envelope import run_point
from loaderbus.summary import summarize
from loaderbus.viz import derive, figures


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


def _with_layout(b: float) -> derive.LogLike:
    """The synthetic V-cycle in a workplace whose receiver is centred at x = b."""
    log = synthetic_log()
    log.config["workplace"]["layout"]["b"] = b
    return log


def test_a_two_layout_comparison_draws_both_receivers_and_both_theoretical_paths() -> None:
    """Paper Fig. 15 compares b = 10 m with b = 14 m: each run's receiver and Eq. 5-7
    path are drawn, in the colour of that run's driven path."""
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Rectangle

    logs = [_with_layout(10.0), _with_layout(14.0)]
    fig = figures.build_compare14(logs, names=["b = 10", "b = 14"])
    location = fig.axes[0]
    receivers = [
        p
        for p in location.patches
        if isinstance(p, Rectangle) and str(p.get_label()).startswith(figures.RECEIVER_LABEL)
    ]
    paths = [ln for ln in location.lines if str(ln.get_label()).startswith(figures.PATH_LABEL)]
    driven = {
        str(ln.get_label()): ln for ln in location.lines if ln.get_label() in ("b = 10", "b = 14")
    }
    assert len(receivers) == 2 and len(paths) == 2 and len(driven) == 2
    for b, name, receiver, path in zip(
        (10.0, 14.0), ("b = 10", "b = 14"), receivers, paths, strict=True
    ):
        wp = derive.workplace_of(_with_layout(b))
        # the receiver's outline is this layout's: centred on x = b
        assert receiver.get_x() == pytest.approx(wp.receiver_x_min)
        assert receiver.get_x() + receiver.get_width() / 2 == pytest.approx(b)
        # the dashed path is Eq. 5-7 for (a, b) of this run
        expected = derive.theoretical_path(wp.a, wp.b)
        assert expected is not None
        np.testing.assert_allclose(path.get_xdata(), expected[:, 0])
        np.testing.assert_allclose(path.get_ydata(), expected[:, 1])
        colour = to_rgba(driven[name].get_color())
        assert to_rgba(receiver.get_edgecolor()) == colour
        assert to_rgba(path.get_color()) == colour
        assert name in str(receiver.get_label()) and name in str(path.get_label())
    # two runs, two colours
    assert to_rgba(receivers[0].get_edgecolor()) != to_rgba(receivers[1].get_edgecolor())
    # the paths end at their receivers' centres (x = b), 4 m apart
    assert paths[1].get_xdata()[-1] - paths[0].get_xdata()[-1] == pytest.approx(4.0)


def test_names_go_before_the_logs_and_name_the_per_run_files(
    logs: list[Path], tmp_path: Path
) -> None:
    args = ["report", "--names", "b=10, steep a", str(logs[0]), str(logs[1]), "-o", str(tmp_path)]
    assert cli.main(args) == 0
    written = {p.name for p in tmp_path.glob("*.png")}
    assert {"fig13_controls_b_10.png", "fig14_location_harmony_steep_a.png"} <= written
    assert {figures.COMPARE14, figures.COMPARE5} <= written
    assert not any(n.endswith(("_1.png", "_2.png")) for n in written)


def test_names_must_match_the_logs(logs: list[Path], tmp_path: Path) -> None:
    assert cli.main(["report", *map(str, logs), "--names", "only-one", "-o", str(tmp_path)]) == 2
    assert not list(tmp_path.glob("*.png"))


@pytest.fixture(scope="module")
def session_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 3-cycle default session (bus-less, the same frames as over the bus)."""
    path = tmp_path_factory.mktemp("session") / "bus.mcap"
    run_point((), cycles=3, log=path)
    return path


def test_report_of_one_cycle_shows_that_pass(session_log: Path, tmp_path: Path) -> None:
    decoded = load_log(session_log)
    summary = summarize(decoded)
    assert len(summary.cycles) == 3
    assert figures.steady_cycle(summary) == 1  # the default run's figures: a steady cycle
    assert cli.main(["report", "--cycle", "1", str(session_log), "-o", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.glob("*.png")} == {figures.FIG13, figures.FIG14, figures.FIG5}
    c = summary.cycles[1]
    assert c.arrival is not None
    fig = figures.build_figure14(decoded, cycle=1)
    location, harmony = fig.axes[0], fig.axes[1]
    # the theoretical path is that pass's: from (0, a) to its aim point on the receiver line
    (path,) = [ln for ln in location.lines if ln.get_linestyle() == "--"]
    assert f"b = {c.arrival.aim_x_m:.2f} m" in str(path.get_label())
    assert np.asarray(path.get_xdata())[-1] == pytest.approx(c.arrival.aim_x_m)
    # the harmony diagram is that cycle's: its distance from 0 to the cycle's
    xs = np.concatenate([ln.get_xdata() for ln in harmony.lines if len(ln.get_xdata()) > 1])
    assert np.nanmin(xs) == pytest.approx(0.0, abs=0.1)
    assert np.nanmax(xs) == pytest.approx(c.distance_m, rel=0.02)


def test_report_refuses_a_cycle_the_log_does_not_have(
    session_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["report", "--cycle", "7", str(session_log), "-o", str(tmp_path)]) == 2
    assert "cycle 7 not in the log" in capsys.readouterr().err
