"""O(1) curve tables against plain piecewise-linear interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from plant_ecu.tables import Table1D, Table2D

XS = [600.0, 800.0, 1000.0, 1200.0, 1400.0, 1600.0, 1800.0, 2000.0, 2100.0, 2250.0]
YS = [650.0, 1050.0, 1420.0, 1600.0, 1560.0, 1380.0, 1210.0, 1040.0, 900.0, 300.0]


@given(st.floats(min_value=0.0, max_value=3000.0, allow_nan=False))
def test_uniform_breakpoints_are_exact(x: float) -> None:
    xs = [0.0, 500.0, 1000.0, 1500.0, 2000.0]
    ys = [3.0, -1.0, 4.0, 1.0, 5.0]
    t = Table1D(xs, ys, n=8)
    assert t(x) == pytest.approx(float(np.interp(x, xs, ys)), abs=1e-9)


@given(st.floats(min_value=600.0, max_value=2250.0, allow_nan=False))
def test_resampled_curve_is_close(x: float) -> None:
    t = Table1D(XS, YS)
    # resampling error is bounded by the slope change over one cell (1650/512 rpm)
    assert t(x) == pytest.approx(float(np.interp(x, XS, YS)), abs=5.0)


def test_ends_are_held() -> None:
    t = Table1D(XS, YS)
    assert t(0.0) == YS[0]
    assert t(1e6) == YS[-1]


def test_bad_breakpoints_are_refused() -> None:
    with pytest.raises(ValueError, match="increase"):
        Table1D([1.0, 1.0, 2.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="values"):
        Table1D([1.0, 2.0], [0.0])


@given(
    st.floats(min_value=800.0, max_value=2200.0, allow_nan=False),
    st.floats(min_value=0.1, max_value=1.0, allow_nan=False),
)
def test_bilinear_on_grid_matches_plane(x: float, y: float) -> None:
    # a bilinear function is reproduced exactly by bilinear interpolation
    xs = [800.0, 1500.0, 2200.0]
    ys = [0.1, 0.55, 1.0]
    zs = [[2.0 * a + 300.0 * b + 0.01 * a * b for b in ys] for a in xs]
    t = Table2D(xs, ys, zs, nx=14, ny=18)
    assert t(x, y) == pytest.approx(2.0 * x + 300.0 * y + 0.01 * x * y, rel=1e-9)
