"""Articulated steering: steering cylinders, flow-limited rate, end stops, frame kinematics.

Hydraulics: a load-sensing steering pump (flow ``D * n * eta_v``) feeds the steering
valve; the lever commands a flow ``|lever| * valve_max_flow`` (capped by the pump), and
the articulation rate is ``flow / volume_per_radian``. The resisting moment is the tyre
scrub moment, highest at standstill, halving at ``rolling_moment_speed``; the pump
pressure is that moment over the volume per radian plus the standby margin. At an end
stop (``articulation_max``) the rate is zero and the pump sits at the relief pressure
(pressure cut-off) with standby flow. Lever 0 holds the articulation.

Kinematics (no lateral tyre slip, one axle per frame): with the front axle speed ``v``
along the front frame's heading, articulation ``gamma`` (front relative to rear, + makes
theta increase when driving forward), front axle to hinge ``l_f``, hinge to rear axle
``l_r``::

    dtheta/dt = (v sin(gamma) + l_r dgamma/dt) / (l_f cos(gamma) + l_r)

and the front axle moves along ``(-cos theta, -sin theta)`` in the paper's frame. The
steady turning radius of the front axle centre is ``(l_f cos(gamma) + l_r)/sin(gamma)``,
and the rear axle's is ``(l_f + l_r cos(gamma))/sin(gamma)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

BAR = 1e5


def front_axle_radius(gamma: float, l_f: float, l_r: float) -> float:
    """Steady-state turning radius (m) of the front axle centre at articulation gamma
    (rad, != 0)."""
    return (l_f * math.cos(gamma) + l_r) / math.sin(abs(gamma))


def rear_axle_radius(gamma: float, l_f: float, l_r: float) -> float:
    return (l_f + l_r * math.cos(gamma)) / math.sin(abs(gamma))


def heading_rate(v: float, gamma: float, gamma_dot: float, l_f: float, l_r: float) -> float:
    """dtheta/dt (rad/s) of the front frame."""
    return (v * math.sin(gamma) + l_r * gamma_dot) / (l_f * math.cos(gamma) + l_r)


class Steering:
    __slots__ = (
        "_disp",
        "_eta",
        "_eta_v",
        "_leak",
        "_m0",
        "_relief",
        "_standby",
        "_v0",
        "_valve",
        "_vrad",
        "flow",
        "gamma_max",
        "pressure",
        "pump_torque",
    )

    def __init__(self, p: Mapping[str, Any], articulation_max_deg: float) -> None:
        self._disp = float(p["pump_displacement"]) * 1e-6 / (2.0 * math.pi)  # m^3/rad
        self._eta_v = float(p["pump_volumetric_efficiency"])
        self._eta = float(p["pump_total_efficiency"])
        self._leak = float(p["leakage_fraction"])
        self._valve = float(p["valve_max_flow"]) / 60000.0
        self._vrad = float(p["volume_per_radian"])
        self._m0 = float(p["standstill_moment"])
        self._v0 = float(p["rolling_moment_speed"])
        self._relief = float(p["relief_pressure"]) * BAR
        self._standby = float(p["standby_pressure"]) * BAR
        self.gamma_max = math.radians(articulation_max_deg)
        self.flow = 0.0
        self.pressure = self._standby
        self.pump_torque = 0.0

    def rate(self, lever: float, omega_e: float, gamma: float, speed: float) -> float:
        """Articulation rate (rad/s) for a lever -1..1; sets flow, pressure, pump torque."""
        q_pump = self._disp * omega_e * self._eta_v
        if lever == 0.0:
            self.flow = 0.0
            self.pressure = self._standby
            q = 0.0
            rate = 0.0
        elif (lever > 0.0 and gamma >= self.gamma_max) or (
            lever < 0.0 and gamma <= -self.gamma_max
        ):
            self.flow = 0.0
            self.pressure = self._relief
            q = 0.0
            rate = 0.0
        else:
            q = abs(lever) * self._valve
            if q > q_pump:
                q = q_pump
            self.flow = q
            moment = self._m0 / (1.0 + abs(speed) / self._v0)
            p = moment / self._vrad + self._standby
            self.pressure = p if p < self._relief else self._relief
            rate = q / self._vrad if lever > 0.0 else -q / self._vrad
        # pump torque: delivered flow (plus leakage, a fraction of the pump's flow) at the
        # pump pressure
        q_del = q + self._leak * q_pump
        self.pump_torque = self.pressure * q_del / (max(omega_e, 1.0) * self._eta)
        return rate
