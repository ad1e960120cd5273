"""Diesel engine: full-load curve, all-speed droop governor, rotating inertia, fuel map.

Choices (numbers in ``machine.toml`` ``[engine]``):

- Governor: all-speed, proportional (droop). The throttle sets the governed no-load speed
  ``n_set = low_idle + throttle * (high_idle - low_idle)``; the fuel command is
  ``u_cmd = clamp((n_set - n) / droop, 0, 1)``, so full fuel is reached ``droop`` rpm
  below the set speed and a loaded engine settles on its full-load curve below that.
  The delivered fuel fraction ``u`` follows ``u_cmd`` with a first-order lag
  (``torque_lag``: fuel/boost build-up).
- Torque: ``T = u * (T_full(n) + T_fric(n)) - T_fric(n)``: ``u = 1`` gives the full-load
  (net) curve (``torque_curve_nm`` times ``torque_scale``: a weaker engine), ``u = 0``
  the motoring (friction and pumping) torque, which is the engine braking when the drive
  train pushes the engine.
- Fuel: zero-torque consumption ``f0(n)`` (idle consumption) and a BSFC map over speed
  and torque fraction: ``fuel = max(f0(n), bsfc(n, T/T_full) * P)`` for ``T >= 0``;
  below zero net torque the fuel falls linearly with ``u`` to zero (overrun fuel cut).
- Inertia: engine and torque converter impeller together (one rigid shaft).
- Stall and restart: a running engine dragged below ``stall_speed`` stalls (the ECU cuts
  fuel: no combustion torque, no fuel; ``running`` False, ``stalls`` counted) and stays
  stopped: friction brings it to rest. With ``crank`` the starter drives it with
  ``starter_torque`` until ``firing_speed``, where injection starts again (``running``);
  the stall check is armed again once the engine has passed ``stall_speed``.
- Start interlock (:class:`StartInterlock`): the DBC has no key switch, so the starter
  cranks once the controls have been in neutral with the service brake pressed, the
  throttle released (0) and every lever centred (no hydraulic load on the starter) for
  ``restart_hold``: these are the start interlock's conditions, and holding them is the
  operator's restart action.
- Accessories: fan (cube law in speed) and alternator load the shaft besides the loads
  the step is given (converter impeller, pumps).
"""

from __future__ import annotations

import math

from dbc.vectors import Controls
from plant_ecu.machine import EngineParams
from plant_ecu.tables import Table1D, Table2D

#: rad/s to rpm
RPM = 60.0 / (2.0 * math.pi)


class Engine:
    """The engine's state (``omega`` rad/s, fuel fraction ``u``) and its step."""

    __slots__ = (
        "_alt_min",
        "_alt_w",
        "_armed",
        "_bsfc",
        "_droop",
        "_f0",
        "_fan_k",
        "_firing",
        "_fric",
        "_full",
        "_inv_j",
        "_lag",
        "_stall",
        "_starter",
        "aux",
        "fuel_gps",
        "fuel_used_g",
        "high_idle",
        "low_idle",
        "omega",
        "reference_torque",
        "running",
        "stalls",
        "t_fric",
        "t_full",
        "torque",
        "u",
        "u_cmd",
    )

    def __init__(self, p: EngineParams, speed_rpm: float) -> None:
        scaled = tuple(p.torque_scale * t for t in p.torque_curve_nm)
        self._full = Table1D(p.torque_curve_rpm, scaled, name="torque curve")
        self._fric = Table1D(p.friction_rpm, p.friction_nm, name="friction torque")
        self._bsfc = Table2D(p.bsfc_rpm, p.bsfc_torque_fraction, p.bsfc_g_per_kwh, name="BSFC map")
        self._f0 = Table1D(p.zero_torque_fuel_rpm, p.zero_torque_fuel_g_per_h, name="f0")
        self.low_idle = p.low_idle
        self.high_idle = p.high_idle
        self._droop = p.governor_droop
        self._lag = p.torque_lag
        self._inv_j = 1.0 / p.inertia
        self.reference_torque = p.reference_torque
        # fan power ~ n^3: P = k * omega^3, torque = k * omega^2
        fan_w = p.fan_power_rated * 1000.0
        fan_omega = p.fan_rated_speed / RPM
        self._fan_k = fan_w / fan_omega**3
        self._alt_w = p.alternator_power * 1000.0
        self._alt_min = p.alternator_min_speed  # rad/s
        self._stall = p.stall_speed
        self._firing = p.firing_speed
        self._starter = p.starter_torque
        self.omega = speed_rpm / RPM
        self.running = speed_rpm > self._stall
        self._armed = self.running
        self.stalls = 0
        self.u = 0.0
        self.u_cmd = 0.0
        self.torque = 0.0
        self.t_full = 0.0
        self.t_fric = 0.0
        self.fuel_gps = 0.0
        self.fuel_used_g = 0.0
        self.aux = 0.0

    def set_speed(self, throttle: float) -> float:
        """The governed no-load speed (rpm) for a throttle 0..1."""
        return self.low_idle + throttle * (self.high_idle - self.low_idle)

    def aux_torque(self, omega: float) -> float:
        """Fan (cube law in speed) and alternator (constant power down to its regulation
        speed, constant torque below) torque, N*m."""
        return self._fan_k * omega * omega + self._alt_w / max(omega, self._alt_min)

    def step(self, dt: float, throttle: float, load_torque: float, crank: bool = False) -> None:
        """Advance by ``dt``: governor, torque, fuel, then the shaft speed (explicit Euler;
        the governor loop's time constant is tens of ms, dt is 1-2 ms). ``load_torque``:
        what the driven machinery takes (N*m), the accessories' :meth:`aux_torque` is
        added here; ``crank``: the starter is engaged (it only acts on a stopped engine)."""
        omega = self.omega
        aux = self.aux_torque(omega)
        self.aux = aux
        load_torque = load_torque + aux
        n = omega * RPM
        if self.running:
            if n >= self._stall:
                self._armed = True
            elif self._armed:
                self.running = False
                self._armed = False
                self.stalls += 1
                self.u = 0.0
        elif crank and n >= self._firing:
            self.running = True
        if not self.running:
            t_fric = self._fric(n) if n > 1.0 else 0.0
            starter = self._starter if crank else 0.0
            self.u_cmd = self.u = 0.0
            self.t_full = self._full(n)
            self.t_fric = t_fric
            self.torque = -t_fric
            self.fuel_gps = 0.0
            omega += dt * (starter - t_fric - load_torque) * self._inv_j
            self.omega = omega if omega > 0.0 else 0.0
            return  # no fuel: fuel_used_g stays
        u_cmd = (self.low_idle + throttle * (self.high_idle - self.low_idle) - n) / self._droop
        if u_cmd < 0.0:
            u_cmd = 0.0
        elif u_cmd > 1.0:
            u_cmd = 1.0
        self.u_cmd = u_cmd
        u = self.u + (u_cmd - self.u) * (dt / (self._lag + dt))
        self.u = u
        t_full = self._full(n)
        t_fric = self._fric(n)
        torque = u * (t_full + t_fric) - t_fric
        self.torque = torque
        self.t_full = t_full
        self.t_fric = t_fric
        f0 = self._f0(n) / 3600.0
        if torque >= 0.0:
            fuel = torque * omega * self._bsfc(n, torque / t_full) / 3.6e6
            self.fuel_gps = fuel if fuel > f0 else f0
        else:
            u0 = t_fric / (t_full + t_fric)
            self.fuel_gps = f0 * u / u0
        omega += dt * (torque - load_torque) * self._inv_j
        self.omega = omega if omega > 0.0 else 0.0
        self.fuel_used_g += self.fuel_gps * dt

    def demand_torque(self) -> float:
        """The governor's torque demand (N*m) from the commanded fuel fraction."""
        return self.u_cmd * (self.t_full + self.t_fric) - self.t_fric


class StartInterlock:
    """The operator's restart action (see the module doc): ``step`` says whether the
    starter cranks."""

    __slots__ = ("_brake_switch", "_hold", "timer")

    def __init__(self, restart_hold: float, brake_switch: float) -> None:
        self._hold = restart_hold
        self._brake_switch = brake_switch
        self.timer = 0.0  # how long the start conditions have been held (s)

    def step(self, c: Controls, running: bool, dt: float) -> bool:
        """True while the starter cranks a stopped engine (conditions held long enough)."""
        if running:
            self.timer = 0.0
        elif (
            c.direction == 0
            and c.throttle == 0.0
            and c.brake >= self._brake_switch
            and c.lift == 0.0
            and c.tilt == 0.0
            and c.steering == 0.0
        ):
            self.timer += dt
            return self.timer >= self._hold
        else:
            self.timer = 0.0
        return False
