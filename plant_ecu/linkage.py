"""Lift arm and bucket linkage geometry (the paper's Fig. 5 axes) and its load moments.

Local coordinates of the front frame: ``d`` forward of the front axle centre, ``y`` up
from the ground. The lift arm is one rigid link of length ``L`` rotating about the pivot
``P = (arm_pivot_d, arm_pivot_y)``; its angle ``phi`` (0 = horizontal, + = up) sets the
bucket hinge pin ``P + L (cos phi, sin phi)``. The two lift cylinders join a frame anchor
at distance ``a`` from P (direction ``cylinder_frame_angle``) and an arm anchor at ``b``
along the arm, so their length is ``l = sqrt(a^2 + b^2 - 2ab cos(phi - alpha))`` and the
moment arm (virtual work ``F dl = M dphi``) is ``dl/dphi = ab sin(phi - alpha) / l``.

The bucket (simplified Z-bar): the tilt cylinder sets an angle ``delta`` (its stroke over
an effective lever), and the bucket floor's angle to the ground is
``beta = delta + k1 (phi - phi0) + k2 (phi - phi0)^2``: the small non-parallelism of a
real Z-bar (the bucket angle changes a little while raising, Fig. 5). Bucket points
(cutting edge, heel, centres of mass) are given relative to the pin with the floor flat
and rotate with ``beta`` (+ = rolled back, edge up).

Load moments: the lift cylinders carry the whole attachment's weight moment about P
(stated simplification: in a real Z-bar the tilt link shares a small part); the tilt
cylinder carries the bucket's and payload's weight moment about the pin.

:class:`ArmPose` is the implement's position (cylinder length and tilt angle) with the
geometry they give, filled by :meth:`Linkage.set_pose`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_ecu.machine import BucketParams, LinkageParams

G = 9.81


@dataclass(slots=True)
class ArmPose:
    """Lift cylinder length and tilt angle, and the linkage geometry they give."""

    lift_length: float = 0.0  # m
    delta: float = 0.0  # tilt angle (rad)
    phi: float = 0.0  # arm angle (rad)
    beta: float = 0.0  # bucket floor angle to the ground (rad)
    arm_d: float = 0.0  # L cos(phi): the pin ahead of the arm pivot (m)
    pin_d: float = 0.0  # bucket hinge pin, front-frame coordinates (m)
    pin_y: float = 0.0
    cb: float = 1.0  # cos(beta), sin(beta)
    sb: float = 0.0

    def local(self, d: float, y: float) -> tuple[float, float]:
        """A bucket point (relative to the pin, floor flat) in front-frame coordinates."""
        cb, sb = self.cb, self.sb
        return self.pin_d + d * cb - y * sb, self.pin_y + d * sb + y * cb


class Linkage:
    __slots__ = (
        "_a",
        "_alpha",
        "_b",
        "_cg_d",
        "_cg_y",
        "_edge_d",
        "_edge_y",
        "_k1",
        "_k2",
        "_pay_d",
        "_pay_y",
        "_phi0",
        "arm_mass",
        "bucket",
        "bucket_mass",
        "delta_max",
        "delta_min",
        "length",
        "length_max",
        "length_min",
        "phi_max",
        "phi_min",
        "pivot_d",
        "pivot_y",
    )

    def __init__(self, lk: LinkageParams, bucket: BucketParams) -> None:
        self.pivot_d = lk.arm_pivot_d
        self.pivot_y = lk.arm_pivot_y
        self.length = lk.arm_length
        self.phi_min = math.radians(lk.arm_angle_min)
        self.phi_max = math.radians(lk.arm_angle_max)
        self._a = lk.cylinder_frame_arm
        self._b = lk.cylinder_arm_arm
        self._alpha = math.radians(lk.cylinder_frame_angle)
        self.arm_mass = lk.arm_mass
        self._k1 = lk.parallel_error_linear
        self._k2 = lk.parallel_error_quadratic
        self._phi0 = lk.parallel_reference_angle
        self.delta_min = math.radians(lk.tilt_angle_min)
        self.delta_max = math.radians(lk.tilt_angle_max)
        self.bucket = bucket
        self._cg_d, self._cg_y = bucket.cg_d, bucket.cg_y
        self._pay_d, self._pay_y = bucket.payload_cg_d, bucket.payload_cg_y
        self._edge_d, self._edge_y = bucket.edge_d, bucket.edge_y
        self.bucket_mass = bucket.mass
        self.length_min = self.cylinder_length(self.phi_min)
        self.length_max = self.cylinder_length(self.phi_max)
        if not self.length_max > self.length_min:
            raise ValueError("linkage: the lift cylinder must extend when the arm rises")

    def cylinder_length(self, phi: float) -> float:
        a, b = self._a, self._b
        return math.sqrt(a * a + b * b - 2.0 * a * b * math.cos(phi - self._alpha))

    def arm_angle(self, length: float) -> float:
        """phi (rad) for a lift cylinder length (m); inverse of :meth:`cylinder_length`."""
        a, b = self._a, self._b
        c = (a * a + b * b - length * length) / (2.0 * a * b)
        c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
        return math.acos(c) + self._alpha

    def moment_arm(self, phi: float, length: float) -> float:
        """dl/dphi (m): lift cylinder force times this is the moment about the pivot."""
        return self._a * self._b * math.sin(phi - self._alpha) / length

    def set_pose(self, a: ArmPose, length: float, delta: float) -> ArmPose:
        """Put ``a`` at lift cylinder ``length`` (m) and tilt angle ``delta`` (rad)."""
        phi = self.arm_angle(length)
        beta = self.bucket_angle(phi, delta)
        arm_d = self.length * math.cos(phi)
        a.lift_length = length
        a.delta = delta
        a.phi = phi
        a.beta = beta
        a.arm_d = arm_d
        a.pin_d = self.pivot_d + arm_d  # = pin(phi)
        a.pin_y = self.pivot_y + self.length * math.sin(phi)
        a.cb = math.cos(beta)
        a.sb = math.sin(beta)
        return a

    def pin(self, phi: float) -> tuple[float, float]:
        return (
            self.pivot_d + self.length * math.cos(phi),
            self.pivot_y + self.length * math.sin(phi),
        )

    def bucket_angle(self, phi: float, delta: float) -> float:
        """Bucket floor angle to the ground (rad) from arm angle and tilt angle (rad)."""
        e = math.degrees(phi) - self._phi0
        return delta + math.radians(self._k1 * e + self._k2 * e * e)

    def delta_for(self, phi: float, beta: float) -> float:
        """Tilt angle that gives the bucket angle beta at arm angle phi (rad)."""
        return beta - (self.bucket_angle(phi, 0.0))

    def dump_clearance(self, dump_angle_deg: float = -45.0) -> float:
        """Height (m) of the cutting edge with the arms fully raised and the bucket floor at
        ``dump_angle_deg`` to the ground: the spec sheet's "dump clearance at 45 deg"
        (ISO 7131), the highest receiver side board this loader can dump over."""
        _, pin_y = self.pin(self.phi_max)
        beta = math.radians(dump_angle_deg)
        _, y = self.rotate(self._edge_d, self._edge_y, math.cos(beta), math.sin(beta))
        return pin_y + y

    def phi_for_pin_height(self, height: float) -> float:
        s = (height - self.pivot_y) / self.length
        s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
        return min(max(math.asin(s), self.phi_min), self.phi_max)

    @staticmethod
    def rotate(d: float, y: float, cb: float, sb: float) -> tuple[float, float]:
        """A bucket point (relative to the pin, floor flat) rotated by beta (cos, sin)."""
        return d * cb - y * sb, d * sb + y * cb

    def moments(self, a: ArmPose, payload: float, dig_force_up: float) -> tuple[float, float]:
        """``(lift moment about the arm pivot, dump moment about the pin)`` in N*m from the
        weights (arm, bucket, payload) and a downward digging reaction on the cutting
        edge of ``dig_force_up`` N (material resisting the raise), at pose ``a``."""
        cb, sb = a.cb, a.sb
        pin_rel = a.arm_d
        cg_b = self._cg_d * cb - self._cg_y * sb
        cg_p = self._pay_d * cb - self._pay_y * sb
        edge = self._edge_d * cb - self._edge_y * sb
        dump = G * (self.bucket_mass * cg_b + payload * cg_p)
        lift = (
            G * (self.arm_mass * 0.5 * pin_rel + (self.bucket_mass + payload) * pin_rel)
            + dump
            + dig_force_up * (pin_rel + edge)
        )
        return lift, dump
