"""Bucket contents: filling in the pile, emptying by bucket angle, receiver and spill.

- Filling (``[digging]``): material enters while the cutting edge is below the pile
  surface, at a volume rate ``eta * W * d * (v_in + k_curl * v_curl + k_lift * v_up)``
  (submerged depth d, the edge's speed into the pile, and the scooping by curling and
  lifting), up to the heaped capacity.
- Emptying (``[emptying]``): past ``start_angle`` the material slides out at a rate
  (fraction of the content per second) rising linearly to ``full_rate`` at
  ``full_rate_angle``. It falls from the cutting edge: the share of the edge's width over
  the receiver's body lands in the receiver (it accumulates over cycles), the rest is
  spilled (a bucket placed half past the body's end spills half of what it drops).
"""

from __future__ import annotations

import math

from plant_ecu.environment import Site
from plant_ecu.machine import EmptyingParams


class Payload:
    """Where the material is: in the bucket, in the receiver, spilled (kg)."""

    __slots__ = (
        "_full_angle",
        "_full_rate",
        "_half_width",
        "_residual",
        "_site",
        "_start_angle",
        "bucket_kg",
        "capacity_kg",
        "capacity_m3",
        "receiver_kg",
        "spilled_kg",
    )

    def __init__(
        self, emptying: EmptyingParams, capacity_m3: float, site: Site, width: float = 0.0
    ) -> None:
        self._start_angle = math.radians(emptying.start_angle)
        self._full_angle = math.radians(emptying.full_rate_angle)
        self._full_rate = emptying.full_rate
        self._residual = emptying.residual_mass
        self._site = site
        self._half_width = 0.5 * width
        self.capacity_m3 = capacity_m3
        self.capacity_kg = capacity_m3 * site.density  # heaped, of the site's material
        self.bucket_kg = 0.0
        self.receiver_kg = 0.0
        self.spilled_kg = 0.0

    def discharge_rate(self, beta: float) -> float:
        """Fraction of the content leaving per second at bucket angle beta (rad)."""
        if beta >= self._start_angle:
            return 0.0
        f = (self._start_angle - beta) / (self._start_angle - self._full_angle)
        return self._full_rate * (f if f < 1.0 else 1.0)

    def step(self, beta: float, edge_x: float, edge_z: float, theta: float, dt: float) -> None:
        """Emptying for ``dt`` at bucket angle beta (rad), the cutting edge centred at
        ``(edge_x, edge_z)`` and square to the heading ``theta``: the share of it over the
        receiver's body goes in, the rest is spilled."""
        if self.bucket_kg > 0.0 and self.discharge_rate(beta) > 0.0:
            share = self._site.receiver_share(edge_x, edge_z, theta, self._half_width)
            self.empty(dt, beta, share)

    def empty(self, dt: float, beta: float, over_receiver: float) -> float:
        """Discharge for ``dt`` at bucket angle beta, ``over_receiver`` (0..1, or a bool)
        of it into the receiver; returns the mass moved (kg)."""
        if self.bucket_kg <= 0.0:
            return 0.0
        rate = self.discharge_rate(beta)
        if rate == 0.0:
            return 0.0
        out = self.bucket_kg * rate * dt
        if self.bucket_kg - out < self._residual:  # the last crumbs go with it
            out = self.bucket_kg
        self.bucket_kg -= out
        share = float(over_receiver)
        self.receiver_kg += share * out
        self.spilled_kg += (1.0 - share) * out
        return out

    def fill(self, mass: float, capacity_kg: float) -> None:
        """Add material (kg) up to the heaped capacity (kg)."""
        room = capacity_kg - self.bucket_kg
        if room > 0.0:
            self.bucket_kg += mass if mass < room else room
