"""Powershift transmission: direction, gear selection, shifts with a shift time.

- Direction: the selector's direction is engaged through a shift (clutches open for
  ``shift_time``) also while moving: a forward shift while rolling backwards is allowed
  and forces the converter's turbine backwards (the paper's phase 4).
- Gear: automatic by vehicle speed with hysteresis (upshift at ``upshift_speed``,
  downshift ``downshift_hysteresis`` below), between ``auto_lowest_gear`` and the top
  gear; ``gear_request`` 1..4 caps the highest gear (an operator-held gear, which also
  lowers the lowest automatic gear to it when below); kick-down forces first gear below
  ``kickdown_max_speed`` and holds it while pressed.
- A shift is clutch-to-clutch: during ``shift_time`` no gear is engaged (no torque), then
  the new gear engages with the clutch slip idealised as instantaneous.
- Neutral (direction 0) opens the clutches at once.

:meth:`Transmission.step` reports the engaged ratio from the turbine to the wheels
(gearbox x axles), signed with the direction.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.vectors import Controls
from plant_ecu.machine import TransmissionParams


@dataclass(slots=True)
class GearOut:
    """What the engaged gear couples in one step."""

    ratio: float = 0.0  # turbine speed per wheel speed (gearbox x axle, signed); 0: none
    was_engaged: bool = False  # a gear was engaged before the step (turbine coupled)


class Transmission:
    __slots__ = (
        "_axle",
        "_down",
        "_eff",
        "_fwd",
        "_kick_max",
        "_lowest",
        "_rev",
        "_shift_time",
        "_timer",
        "_up",
        "commanded",
        "direction",
        "gear",
        "out",
        "target_direction",
        "target_gear",
    )

    def __init__(self, p: TransmissionParams, axle_ratio: float) -> None:
        self._fwd = list(p.forward_ratios)
        self._rev = list(p.reverse_ratios)
        self._eff = p.efficiency
        self._shift_time = p.shift_time
        self._up = [s / 3.6 for s in p.upshift_speed]  # m/s
        hyst = p.downshift_hysteresis / 3.6
        self._down = [s - hyst for s in self._up]
        self._lowest = p.auto_lowest_gear
        self._kick_max = p.kickdown_max_speed / 3.6
        self._axle = axle_ratio
        self.direction = 0  # engaged: -1, 0, +1
        self.gear = 0  # engaged gear number, 0 = none (neutral or shifting)
        self.target_direction = 0
        self.target_gear = 0
        self._timer = 0.0
        self.out = GearOut()
        #: (direction, gear) an external transmission controller selected (a TCU on the
        #: bus, ``plant-ecu --without TRANSMISSION``); None: the built-in shift logic
        self.commanded: tuple[int, int] | None = None

    def step(self, c: Controls, speed: float, dt: float) -> GearOut:
        """Select and engage for the controls at vehicle ``speed`` (m/s, signed)."""
        out = self.out
        out.was_engaged = self.gear != 0
        if self.commanded is None:
            self.update(dt, c.direction, c.gear_request, c.kickdown, speed)
        else:
            self.engage(dt, *self.commanded)
        out.ratio = self.signed_ratio() * self._axle
        return out

    @property
    def efficiency(self) -> float:
        return self._eff

    def gears(self, direction: int) -> int:
        return len(self._fwd) if direction > 0 else len(self._rev)

    def ratio(self, direction: int, gear: int) -> float:
        """Gearbox ratio (input/output, positive) of a direction and gear; 0 for none."""
        if gear <= 0 or direction == 0:
            return 0.0
        table = self._fwd if direction > 0 else self._rev
        return table[min(gear, len(table)) - 1]

    def signed_ratio(self) -> float:
        """The engaged ratio with the direction's sign (turbine/output), 0 if none."""
        r = self.ratio(self.direction, self.gear)
        return r if self.direction > 0 else -r

    def _auto_gear(self, direction: int, current: int, speed: float, cap: int) -> int:
        top = self.gears(direction)
        if cap > 0:
            top = min(top, cap)
        lowest = min(self._lowest, top)
        g = current if current > 0 else lowest
        # shift as many steps as the speed asks, one threshold at a time (hysteresis)
        while g < top and g - 1 < len(self._up) and speed > self._up[g - 1]:
            g += 1
        while g > lowest and speed < self._down[g - 2]:
            g -= 1
        return max(lowest, min(g, top))

    def update(
        self, dt: float, direction: int, gear_request: int, kickdown: bool, speed: float
    ) -> None:
        """Select and engage; ``speed`` is the vehicle speed in m/s (signed)."""
        if direction == 0:
            self.target_direction = 0
            self.target_gear = 0
            self.direction = 0
            self.gear = 0
            self._timer = 0.0
            return
        v = abs(speed)
        if kickdown and v < self._kick_max:
            want = 1
        else:
            current = self.target_gear if self.target_direction == direction else 0
            if current == 1 and not kickdown and (gear_request == 0 or gear_request > 1):
                current = max(1, min(self._lowest, self.gears(direction)))
            want = self._auto_gear(direction, current, v, gear_request)
        self._select(dt, direction, want)

    def engage(self, dt: float, direction: int, gear: int) -> None:
        """Shift to what a transmission controller selected (direction -1/0/+1, gear
        1..n, clamped to the gearbox's): no automatic shifting, the same shift time."""
        if direction == 0 or gear <= 0:
            self.update(dt, 0, 0, False, 0.0)
            return
        direction = 1 if direction > 0 else -1
        self._select(dt, direction, min(gear, self.gears(direction)))

    def _select(self, dt: float, direction: int, want: int) -> None:
        """Go to ``want`` in ``direction``: a change starts a shift (neutral meanwhile)."""
        if want != self.target_gear or direction != self.target_direction:
            self.target_direction = direction
            self.target_gear = want
            self.direction = 0
            self.gear = 0
            self._timer = self._shift_time
        if self._timer > 0.0:
            self._timer -= dt
            if self._timer <= 1e-12:
                self._timer = 0.0
                self.direction = self.target_direction
                self.gear = self.target_gear

    @property
    def shifting(self) -> bool:
        return self._timer > 0.0
