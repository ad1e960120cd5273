"""Hydrodynamic torque converter: capacity factor and torque ratio over speed ratio.

``SR = n_turbine / n_impeller``. Impeller torque ``T_i = C(SR) * (n_i / 1000 rpm)^2``,
turbine torque ``T_t = TR(SR) * T_i``. The curves cover SR < 0 (turbine forced backwards,
the paper's phase 4: shifting to forward while rolling backwards; C and TR rise above
their stall values, so impeller load and fuel rise) and SR > 1 (the turbine drives the
impeller: C < 0, engine braking through the converter). Outside the table the end values
are held. No lock-up clutch (stated: loaders of this class often run without one in the
short loading cycle's speed range).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from plant_ecu.engine import RPM
from plant_ecu.tables import Table1D


class TorqueConverter:
    __slots__ = ("_c", "_tr", "inertia_turbine")

    def __init__(self, p: Mapping[str, Any]) -> None:
        self._c = Table1D(p["speed_ratio"], p["capacity"], name="converter capacity")
        self._tr = Table1D(p["speed_ratio"], p["torque_ratio"], name="converter torque ratio")
        self.inertia_turbine = float(p["turbine_inertia"])

    def torques(self, omega_i: float, omega_t: float) -> tuple[float, float, float]:
        """``(impeller torque, turbine torque, speed ratio)`` in N*m for shaft speeds in
        rad/s (impeller = engine). The impeller speed is floored at 1 rad/s for SR."""
        wi = omega_i if omega_i > 1.0 else 1.0
        sr = omega_t / wi
        k = omega_i * RPM * 0.001
        t_i = self._c(sr) * k * k
        return t_i, self._tr(sr) * t_i, sr
