"""Units of FMU variables: what each one is in SI, and the conversion between two.

One small table, :data:`UNITS`, holds the units the DBC and the parameter files use and
the usual alternatives a foreign FMU declares (``rad`` for ``deg``, ``km/h`` for ``m/s``,
``1`` for ``%``, ...), each as FMI 2.0 states it in ``<UnitDefinitions>``: the exponents
of the SI base units (kg, m, s, A, K, mol, cd, rad) and ``value_SI = factor * value +
offset``. :func:`convert` gives the linear map between two units of the same dimension;
:func:`base_unit` the ``<BaseUnit>`` an exported FMU declares for one (a unit not in
the table is declared by name only, which FMI allows).

An FMU's own ``<UnitDefinitions>`` can add units: :func:`unit_from_fmi` reads one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from xml.etree.ElementTree import Element

from dbc.errors import BadInput

#: FMI 2.0's base unit exponents, in the order of the ``BaseUnit`` attributes.
BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class UnitError(BadInput):
    """Two units that cannot be converted into each other (or an unknown one)."""


@dataclass(frozen=True)
class Unit:
    """A unit as FMI 2.0 defines it: ``value_SI = factor * value + offset``."""

    exponents: tuple[int, ...]  # over BASE
    factor: float = 1.0
    offset: float = 0.0


def _u(factor: float = 1.0, offset: float = 0.0, **exp: int) -> Unit:
    return Unit(tuple(exp.get(b, 0) for b in BASE), factor, offset)


_DEG = math.pi / 180.0
_RPM = 2.0 * math.pi / 60.0

#: Known units, by the name FMUs and our files give them.
UNITS: dict[str, Unit] = {
    "1": _u(),
    "%": _u(0.01),
    "ratio": _u(),
    "m": _u(m=1),
    "cm": _u(0.01, m=1),
    "mm": _u(0.001, m=1),
    "km": _u(1000.0, m=1),
    "s": _u(s=1),
    "ms": _u(0.001, s=1),
    "min": _u(60.0, s=1),
    "h": _u(3600.0, s=1),
    "rad": _u(rad=1),
    "deg": _u(_DEG, rad=1),
    "m/s": _u(m=1, s=-1),
    "km/h": _u(1.0 / 3.6, m=1, s=-1),
    "m/s^2": _u(m=1, s=-2),
    "m/s2": _u(m=1, s=-2),
    "rad/s": _u(rad=1, s=-1),
    "deg/s": _u(_DEG, rad=1, s=-1),
    "rpm": _u(_RPM, rad=1, s=-1),
    "1/min": _u(_RPM, rad=1, s=-1),
    "rev/min": _u(_RPM, rad=1, s=-1),
    "kg": _u(kg=1),
    "t": _u(1000.0, kg=1),
    "Pa": _u(kg=1, m=-1, s=-2),
    "kPa": _u(1e3, kg=1, m=-1, s=-2),
    "MPa": _u(1e6, kg=1, m=-1, s=-2),
    "bar": _u(1e5, kg=1, m=-1, s=-2),
    "N": _u(kg=1, m=1, s=-2),
    "kN": _u(1e3, kg=1, m=1, s=-2),
    "N*m": _u(kg=1, m=2, s=-2),
    "N.m": _u(kg=1, m=2, s=-2),
    "Nm": _u(kg=1, m=2, s=-2),
    "W": _u(kg=1, m=2, s=-3),
    "kW": _u(1e3, kg=1, m=2, s=-3),
    "m^3": _u(m=3),
    "m3": _u(m=3),
    "l": _u(1e-3, m=3),
    "L": _u(1e-3, m=3),
    "m3/s": _u(m=3, s=-1),
    "l/min": _u(1e-3 / 60.0, m=3, s=-1),
    "L/min": _u(1e-3 / 60.0, m=3, s=-1),
    "l/h": _u(1e-3 / 3600.0, m=3, s=-1),
    "L/h": _u(1e-3 / 3600.0, m=3, s=-1),
    "kg/m^3": _u(kg=1, m=-3),
    "K": _u(K=1),
    "degC": _u(1.0, 273.15, K=1),
}


@dataclass(frozen=True)
class Linear:
    """``to = scale * from + offset``."""

    scale: float = 1.0
    offset: float = 0.0

    def __call__(self, value: float) -> float:
        return self.scale * value + self.offset

    def inverse(self) -> Linear:
        return Linear(1.0 / self.scale, -self.offset / self.scale)

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0


def lookup(name: str, extra: Mapping[str, Unit] | None = None) -> Unit | None:
    """The unit called ``name`` (an FMU's own definitions first), or None."""
    if extra and name in extra:
        return extra[name]
    return UNITS.get(name)


def convert(src: str, dst: str, extra: Mapping[str, Unit] | None = None) -> Linear:
    """The map from a value in ``src`` to the same quantity in ``dst``; :class:`UnitError`
    when they differ in dimension or one of them is unknown (the same name always
    converts, as the identity)."""
    if src == dst:
        return Linear()
    a, b = lookup(src, extra), lookup(dst, extra)
    if a is None or b is None:
        unknown = src if a is None else dst
        raise UnitError(f"unknown unit {unknown!r} (cannot convert {src!r} to {dst!r})")
    if a.exponents != b.exponents:
        raise UnitError(f"{src!r} cannot be converted to {dst!r} (different quantities)")
    # SI = fa * x + oa = fb * y + ob  ->  y = (fa / fb) x + (oa - ob) / fb
    return Linear(a.factor / b.factor, (a.offset - b.offset) / b.factor)


def unit_from_fmi(element: Element) -> Unit | None:
    """A unit from an FMI 2.0 ``<Unit>`` element (None when it has no ``<BaseUnit>``)."""
    base = element.find("BaseUnit")
    if base is None:
        return None
    return Unit(
        tuple(int(base.get(b, "0")) for b in BASE),
        float(base.get("factor", "1")),
        float(base.get("offset", "0")),
    )


def base_unit(name: str) -> dict[str, str]:
    """The ``<BaseUnit>`` attributes of a known unit ({} for an unknown one, which an FMU
    then declares by name only)."""
    known = UNITS.get(name)
    if known is None:
        return {}
    attrs = {b: str(e) for b, e in zip(BASE, known.exponents, strict=True) if e}
    if known.factor != 1.0:
        attrs["factor"] = repr(known.factor)
    if known.offset != 0.0:
        attrs["offset"] = repr(known.offset)
    return attrs
