"""The legs of the cycle: one V-manoeuvre each, in its own frame.

The outbound leg (phases 2-5, bank to receiver) and the return leg (phases 7-10,
receiver to bank) are the same V-manoeuvre; the return leg is computed in a mirrored
frame ``(x', z', theta') = (z, x, 90 deg - theta)`` where it becomes an outbound leg with
``a' = b_k``, ``b' = a`` (mirroring flips the steering sign).

**Where the V ends.** The paper's path ends on the receiver line (z = 0). The machine
stops short of it (the bucket reaches over the body; at the bank, the bucket's reach and
the roll into the pile), and must be straight and square a little before that: on the
line ``z' = line`` of the leg's frame. The V is therefore planned for the bank line at
``a - line`` above that line (:func:`operator_ecu.geometry.plan_v`): the paper's Eq. 5-7
path, aiming while reversing at O shifted onto that line, or, where that path's forward
arc is tighter than the machine can turn (a bank close to the receiver, small ``a``), the
Eq. 1-2 path with the forward arc at the turning limit, aiming at the point where its
shared tangent crosses that line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.vectors import MachineState
from operator_ecu import geometry


@dataclass(frozen=True)
class Leg:
    """One V-manoeuvre in its own frame: leave along z' = a, arrive along x' = b."""

    mirrored: bool
    a: float
    b: float
    stop: float  # z' of the line where the front axle stops
    r_reverse: float  # radius of the reversing arc (Eq. 5, or Eq. 1 when limited)
    r_forward: float  # radius of the forward arc (Eq. 6, or the turning limit)
    line: float = 0.0  # z' of the line where the machine is to be square
    alpha: float = math.pi / 4.0  # rad, the arcs' shared tangent (Eq. 7)
    aim_x: float = 0.0  # x' of the point on z' = line aimed at while reversing
    limited: bool = False  # the Eq. 5-7 path is not drivable: Eq. 1-2 at the limit
    straight: float = 0.0  # m, of the run square before the stop line (within line)

    @classmethod
    def make(
        cls,
        mirrored: bool,
        a: float,
        b: float,
        stop: float,
        line: float = 0.0,
        r_min: float = 0.0,
        limit_margin: float = 1.0,
        straight: float = 0.0,
        start: float | None = None,
    ) -> Leg:
        """``line`` includes the final ``straight``. ``start``: the x' on the bank line
        where the hinge begins the V, when the operator plans a limited V from there.
        It then gives up as much of the straight as it must for such a V, with the
        forward arc at the turning limit, to have a reversing arc ``limit_margin`` wider
        than that limit (:func:`operator_ecu.geometry.drivable_drop`): close to the
        receiver line (small b) the V from the bank pose is otherwise not drivable."""
        r_a, r_b, alpha, aim_x, limited = geometry.plan_v(a - line, b, r_min, limit_margin)
        if limited and start is not None:
            bank, receiver = a - line, b - start
            drop = geometry.drivable_drop(bank, receiver, r_min, limit_margin * r_min, straight)
            line, straight = line - drop, straight - drop
            r_a, r_b, alpha = geometry.forward_limited(bank + drop, receiver, r_min)
            aim_x = start + geometry.tangent_crossing(bank + drop, receiver, r_a, alpha)
        return cls(mirrored, a, b, stop, r_a, r_b, line, alpha, aim_x, limited, straight)

    @property
    def planned_length(self) -> float:
        """Length of the planned V from the bank line to the square point, m."""
        return self.r_reverse * self.alpha + self.r_forward * (geometry.HALF_PI - self.alpha)

    def pose(self, s: MachineState) -> tuple[float, float, float]:
        """``(x', z', theta')`` in the leg's frame, theta' in radians."""
        theta = math.radians(s.theta_deg)
        if self.mirrored:
            return s.z_m, s.x_m, geometry.angle_difference(geometry.HALF_PI - theta, 0.0)
        return s.x_m, s.z_m, theta

    def from_aim(self, x: float, z: float) -> tuple[float, float]:
        """A leg-frame point relative to the aim point (where the bearing is judged)."""
        return x - self.aim_x, z - self.line

    @property
    def steer_sign(self) -> float:
        """Real articulation = ``steer_sign`` x leg-frame articulation."""
        return -1.0 if self.mirrored else 1.0
