"""The physical site (from ``dbc.workplace.Workplace``): ground, pile, load receiver.

- Ground: flat, height 0.
- Pile: the bank face is the line x = 0 and the material lies at x < 0; its surface rises
  at the repose angle from the face up to the pile height: ``h(x) = min(H, -x tan(rep))``.
- Receiver: a truck body at z in [-width, 0] and x in [b - length/2, b + length/2] with
  side boards of ``receiver.height``: open at the top (a bucket may reach into it over the
  boards), closed by its boards (the machine's body inside the footprint below the board
  height, or the bucket crossing the near board z = 0 below its top, is a collision; see
  :mod:`plant_ecu.contact`). Material falls where the cutting edge is: the share of the
  edge over the body lands in it (:meth:`Site.receiver_share`), the rest is spilled.
- Digging: the penetration resistance on the bucket is the Rankine passive earth force
  over the bucket width for the submerged depth d: ``0.5 Kp rho g W d^2`` with
  ``Kp = (1 + sin rep) / (1 - sin rep)``, scaled by ``[digging]`` factors.
"""

from __future__ import annotations

import math

from dbc.workplace import Workplace

G = 9.81


class Site:
    __slots__ = (
        "_tan",
        "density",
        "kp",
        "pile_height",
        "receiver_floor",
        "receiver_height",
        "rx_max",
        "rx_min",
        "rz_min",
        "sticky_fraction",
        "workplace",
    )

    def __init__(self, workplace: Workplace) -> None:
        self.workplace = workplace
        rep = math.radians(workplace.pile_repose_angle)
        self._tan = math.tan(rep)
        self.kp = (1.0 + math.sin(rep)) / (1.0 - math.sin(rep))
        self.pile_height = workplace.pile_height
        self.density = workplace.pile_density
        self.sticky_fraction = workplace.pile_sticky_fraction
        self.rx_min = workplace.receiver_x_min
        self.rx_max = workplace.receiver_x_max
        self.rz_min = -workplace.receiver_width
        self.receiver_height = workplace.receiver_height
        self.receiver_floor = workplace.receiver_floor

    def pile_surface(self, x: float) -> float:
        """Height (m) of the pile surface at x (0 outside the pile)."""
        if x >= 0.0:
            return 0.0
        h = -x * self._tan
        return h if h < self.pile_height else self.pile_height

    def over_receiver(self, x: float, z: float) -> bool:
        """Whether (x, z) lies inside the receiver's footprint."""
        return self.rx_min <= x <= self.rx_max and self.rz_min <= z <= 0.0

    def receiver_share(self, x: float, z: float, theta: float, half_width: float) -> float:
        """Share (0..1) of a cutting edge centred at ``(x, z)``, ``2 half_width`` wide and
        square to the heading ``theta`` (rad), that lies over the receiver's body."""
        if half_width <= 0.0:
            return 1.0 if self.over_receiver(x, z) else 0.0
        # the edge runs along (sin theta, -cos theta): clip its parameter u in [-1, 1]
        lo, hi = -1.0, 1.0
        for p0, dp, a, b in (
            (x, half_width * math.sin(theta), self.rx_min, self.rx_max),
            (z, -half_width * math.cos(theta), self.rz_min, 0.0),
        ):
            if abs(dp) < 1e-12:
                if not a <= p0 <= b:
                    return 0.0
                continue
            u0, u1 = (a - p0) / dp, (b - p0) / dp
            if u0 > u1:
                u0, u1 = u1, u0
            lo, hi = max(lo, u0), min(hi, u1)
        return max(0.0, hi - lo) / 2.0

    def near_receiver(self, x: float, z: float, reach: float) -> bool:
        """Cheap test: could anything within ``reach`` of (x, z) touch the receiver?"""
        return self.rx_min - reach <= x <= self.rx_max + reach and self.rz_min - reach <= z <= reach

    def passive_force(self, depth: float, width: float) -> float:
        """Rankine passive earth force (N) on a blade of ``width`` submerged ``depth``."""
        return 0.5 * self.kp * self.density * G * width * depth * depth
