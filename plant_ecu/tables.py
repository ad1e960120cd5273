"""Fast curve lookup: piecewise-linear curves resampled onto uniform grids.

The physics step calls these tens of thousands of times per simulated second, so a
lookup must be O(1) and pure Python floats: the breakpoints of a TOML curve are
resampled once (at construction) onto a uniform grid of ``n`` cells, and a lookup is one
multiply, one ``int()`` and one linear interpolation. Outside the breakpoint range the
end values are held (no extrapolation). Resampling keeps every breakpoint value exact
when the breakpoints fall on the grid; otherwise the error is bounded by the curvature
of the curve over one cell (``n`` defaults to 512 cells).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence


def _interp(xs: Sequence[float], ys: Sequence[float], x: float) -> float:
    """Plain piecewise-linear interpolation with held ends (used only when building)."""
    if x <= xs[0]:
        return float(ys[0])
    if x >= xs[-1]:
        return float(ys[-1])
    lo, hi = 0, len(xs) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    f = (x - xs[lo]) / (xs[hi] - xs[lo])
    return float(ys[lo]) + f * (float(ys[hi]) - float(ys[lo]))


def _check_axis(name: str, xs: Sequence[float]) -> None:
    if len(xs) < 2:
        raise ValueError(f"{name}: a curve needs at least two breakpoints")
    for a, b in itertools.pairwise(xs):
        if not b > a:
            raise ValueError(f"{name}: breakpoints must increase strictly ({a} then {b})")


class Table1D:
    """``y(x)`` from breakpoints, O(1) lookup by calling the table."""

    __slots__ = ("_inv_dx", "_n", "_slope", "_x0", "_y", "x_max", "x_min")

    def __init__(
        self, xs: Sequence[float], ys: Sequence[float], n: int = 512, name: str = "curve"
    ) -> None:
        if len(xs) != len(ys):
            raise ValueError(f"{name}: {len(xs)} breakpoints but {len(ys)} values")
        _check_axis(name, xs)
        self.x_min = float(xs[0])
        self.x_max = float(xs[-1])
        dx = (self.x_max - self.x_min) / n
        self._x0 = self.x_min
        self._inv_dx = 1.0 / dx
        self._n = n
        self._y = [_interp(xs, ys, self.x_min + i * dx) for i in range(n + 1)]
        self._slope = [self._y[i + 1] - self._y[i] for i in range(n)] + [0.0]

    def __call__(self, x: float) -> float:
        u = (x - self._x0) * self._inv_dx
        if u <= 0.0:
            return self._y[0]
        if u >= self._n:
            return self._y[self._n]
        i = int(u)
        return self._y[i] + (u - i) * self._slope[i]


class Table2D:
    """``z(x, y)`` from a rectilinear grid of breakpoints (``zs[i][j]`` at ``xs[i], ys[j]``),
    bilinear O(1) lookup on a uniform resampled grid, held at the edges."""

    __slots__ = ("_inv_dx", "_inv_dy", "_nx", "_ny", "_x0", "_y0", "_z")

    def __init__(
        self,
        xs: Sequence[float],
        ys: Sequence[float],
        zs: Sequence[Sequence[float]],
        nx: int = 128,
        ny: int = 64,
        name: str = "map",
    ) -> None:
        _check_axis(f"{name} (rows)", xs)
        _check_axis(f"{name} (columns)", ys)
        if len(zs) != len(xs) or any(len(row) != len(ys) for row in zs):
            raise ValueError(f"{name}: expected {len(xs)} rows of {len(ys)} values")
        dx = (xs[-1] - xs[0]) / nx
        dy = (ys[-1] - ys[0]) / ny
        self._x0, self._y0 = float(xs[0]), float(ys[0])
        self._inv_dx, self._inv_dy = 1.0 / dx, 1.0 / dy
        self._nx, self._ny = nx, ny
        # resample each row along y, then each resampled column along x
        rows = [[_interp(ys, row, self._y0 + j * dy) for j in range(ny + 1)] for row in zs]
        self._z = [
            [
                _interp(xs, [rows[k][j] for k in range(len(xs))], self._x0 + i * dx)
                for j in range(ny + 1)
            ]
            for i in range(nx + 1)
        ]

    def __call__(self, x: float, y: float) -> float:
        u = (x - self._x0) * self._inv_dx
        v = (y - self._y0) * self._inv_dy
        if u <= 0.0:
            u = 0.0
        elif u >= self._nx:
            u = self._nx - 1e-9
        if v <= 0.0:
            v = 0.0
        elif v >= self._ny:
            v = self._ny - 1e-9
        i = int(u)
        j = int(v)
        fu = u - i
        fv = v - j
        r0 = self._z[i]
        r1 = self._z[i + 1]
        a = r0[j] + fv * (r0[j + 1] - r0[j])
        b = r1[j] + fv * (r1[j + 1] - r1[j])
        return a + fu * (b - a)
