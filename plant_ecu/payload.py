"""Bucket contents: filling in the pile, emptying by bucket angle, receiver and spill.

- Filling (``[digging]``): material enters while the cutting edge is below the pile
  surface, at a volume rate ``eta * W * d * (v_in + k_curl * v_curl + k_lift * v_up)``
  (submerged depth d, the edge's speed into the pile, and the scooping by curling and
  lifting), up to the heaped capacity.
- Emptying (``[emptying]``): past ``start_angle`` the material slides out at a rate
  (fraction of the content per second) rising linearly to ``full_rate`` at
  ``full_rate_angle``. It falls from the cutting edge: the share of the edge's width over
  the receiver's body lands in the receiver (it accumulates over cycles), the rest is
  spilled (a bucket placed half past the body's end spills half of what it drops). Below
  ``tail_fraction`` of the heaped capacity the loose material leaves at the mass rate it
  would at that content: the last layer slides off in a finite time.
- Sticking (workplace ``pile.sticky_fraction``): that share of every fill clings to the
  bucket (``stuck_kg``, part of ``bucket_kg``) and does not slide out by angle. A jolt
  tears it loose: while the bucket is tipped past ``start_angle``, each step in which
  its angular velocity changes faster than ``release_acceleration`` releases
  ``1 - exp(-dw / release_speed_change)`` of it, ``dw`` being the step's change of the
  angular velocity less ``release_acceleration * dt``. Released material falls from the
  cutting edge like the rest. A bucket only tipped keeps it (carry-back into the next
  fill); hitting the dump stop releases part of it, shaking (roll back and dump again,
  on/off) the rest. The split of a step's velocity change over steps does not change
  what a jolt releases, beyond the threshold's ``dt`` share.
"""

from __future__ import annotations

import math

from plant_ecu.environment import Site
from plant_ecu.machine import EmptyingParams


class Payload:
    """Where the material is: in the bucket, in the receiver, spilled (kg)."""

    __slots__ = (
        "_beta",
        "_full_angle",
        "_full_rate",
        "_half_width",
        "_omega",
        "_release_accel",
        "_release_dw",
        "_residual",
        "_site",
        "_start_angle",
        "_sticky",
        "_tail_kg",
        "bucket_kg",
        "capacity_kg",
        "capacity_m3",
        "receiver_kg",
        "spilled_kg",
        "stuck_kg",
    )

    def __init__(
        self, emptying: EmptyingParams, capacity_m3: float, site: Site, width: float = 0.0
    ) -> None:
        self._start_angle = math.radians(emptying.start_angle)
        self._full_angle = math.radians(emptying.full_rate_angle)
        self._full_rate = emptying.full_rate
        self._residual = emptying.residual_mass
        self._release_accel = emptying.release_acceleration
        self._release_dw = emptying.release_speed_change
        self._sticky = site.sticky_fraction
        self._beta: float | None = None  # bucket angle and angular velocity, last step
        self._omega = 0.0
        self._site = site
        self._half_width = 0.5 * width
        self.capacity_m3 = capacity_m3
        self.capacity_kg = capacity_m3 * site.density  # heaped, of the site's material
        self._tail_kg = emptying.tail_fraction * self.capacity_kg
        self.bucket_kg = 0.0
        self.receiver_kg = 0.0
        self.spilled_kg = 0.0
        self.stuck_kg = 0.0

    def load(self, mass: float) -> None:
        """Put ``mass`` (kg) in the bucket at once, in place of what was there (the
        paper's full start, scenario set-up)."""
        self.bucket_kg = mass
        self.stuck_kg = self._sticky * mass

    def settle(self) -> None:
        """Forget the bucket's motion (it was put somewhere, not moved there)."""
        self._beta = None
        self._omega = 0.0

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
        prev, self._beta = self._beta, beta
        omega = 0.0 if prev is None else (beta - prev) / dt
        jolt = abs(omega - self._omega) - self._release_accel * dt
        self._omega = omega
        if self.bucket_kg <= 0.0 or beta >= self._start_angle:
            return
        share = self._site.receiver_share(edge_x, edge_z, theta, self._half_width)
        if jolt > 0.0 and self.stuck_kg > 0.0:
            self.release(1.0 - math.exp(-jolt / self._release_dw), share)
        self.empty(dt, beta, share)

    def release(self, fraction: float, over_receiver: float) -> float:
        """Shake ``fraction`` of the clinging material loose, ``over_receiver`` (0..1) of
        it into the receiver; returns the mass moved (kg)."""
        out = self.stuck_kg * fraction
        if self.stuck_kg - out < self._residual:
            out = self.stuck_kg
        self.stuck_kg -= out
        self._drop(out, over_receiver)
        return out

    def empty(self, dt: float, beta: float, over_receiver: float) -> float:
        """Discharge of the loose material for ``dt`` at bucket angle beta,
        ``over_receiver`` (0..1, or a bool) of it into the receiver; returns the mass
        moved (kg)."""
        loose = self.bucket_kg - self.stuck_kg
        if loose <= 0.0:
            return 0.0
        rate = self.discharge_rate(beta)
        if rate == 0.0:
            return 0.0
        out = (loose if loose > self._tail_kg else self._tail_kg) * rate * dt
        if loose - out < self._residual:  # the last crumbs go with it
            out = loose
        self._drop(out, over_receiver)
        return out

    def _drop(self, out: float, over_receiver: float) -> None:
        """``out`` kg leave the bucket, ``over_receiver`` of it into the receiver."""
        self.bucket_kg -= out
        if self.bucket_kg < self.stuck_kg:  # rounding: what clings is in the bucket
            self.stuck_kg = self.bucket_kg
        share = float(over_receiver)
        self.receiver_kg += share * out
        self.spilled_kg += (1.0 - share) * out

    def fill(self, mass: float, capacity_kg: float) -> None:
        """Add material (kg) up to the heaped capacity (kg); ``pile.sticky_fraction`` of
        it clings."""
        room = capacity_kg - self.bucket_kg
        if room > 0.0:
            add = mass if mass < room else room
            self.bucket_kg += add
            self.stuck_kg += self._sticky * add
