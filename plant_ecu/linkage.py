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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

G = 9.81


class Linkage:
    __slots__ = (
        "_a",
        "_alpha",
        "_b",
        "_k1",
        "_k2",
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

    def __init__(self, lk: Mapping[str, Any], bucket: Mapping[str, Any]) -> None:
        self.pivot_d = float(lk["arm_pivot_d"])
        self.pivot_y = float(lk["arm_pivot_y"])
        self.length = float(lk["arm_length"])
        self.phi_min = math.radians(float(lk["arm_angle_min"]))
        self.phi_max = math.radians(float(lk["arm_angle_max"]))
        self._a = float(lk["cylinder_frame_arm"])
        self._b = float(lk["cylinder_arm_arm"])
        self._alpha = math.radians(float(lk["cylinder_frame_angle"]))
        self.arm_mass = float(lk["arm_mass"])
        self._k1 = float(lk["parallel_error_linear"])
        self._k2 = float(lk["parallel_error_quadratic"])
        self._phi0 = float(lk["parallel_reference_angle"])
        self.delta_min = math.radians(float(lk["tilt_angle_min"]))
        self.delta_max = math.radians(float(lk["tilt_angle_max"]))
        self.bucket = {
            k: float(bucket[k])
            for k in (
                "edge_d",
                "edge_y",
                "heel_d",
                "heel_y",
                "cg_d",
                "cg_y",
                "payload_cg_d",
                "payload_cg_y",
                "width",
            )
        }
        self.bucket_mass = float(bucket["mass"])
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

    def phi_for_pin_height(self, height: float) -> float:
        s = (height - self.pivot_y) / self.length
        s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
        return min(max(math.asin(s), self.phi_min), self.phi_max)

    @staticmethod
    def rotate(d: float, y: float, cb: float, sb: float) -> tuple[float, float]:
        """A bucket point (relative to the pin, floor flat) rotated by beta (cos, sin)."""
        return d * cb - y * sb, d * sb + y * cb

    def moments(
        self, phi: float, beta: float, payload: float, dig_force_up: float
    ) -> tuple[float, float]:
        """``(lift moment about the arm pivot, dump moment about the pin)`` in N*m from the
        weights (arm, bucket, payload) and a downward digging reaction on the cutting
        edge of ``dig_force_up`` N (material resisting the raise)."""
        bk = self.bucket
        cb, sb = math.cos(beta), math.sin(beta)
        pin_rel = self.length * math.cos(phi)
        cg_b = bk["cg_d"] * cb - bk["cg_y"] * sb
        cg_p = bk["payload_cg_d"] * cb - bk["payload_cg_y"] * sb
        edge = bk["edge_d"] * cb - bk["edge_y"] * sb
        dump = G * (self.bucket_mass * cg_b + payload * cg_p)
        lift = (
            G * (self.arm_mass * 0.5 * pin_rel + (self.bucket_mass + payload) * pin_rel)
            + dump
            + dig_force_up * (pin_rel + edge)
        )
        return lift, dump
