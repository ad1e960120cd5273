"""Contact with the ground, the pile and the receiver: a step that would enter is undone.

Checked after the motion of every step (:meth:`Contact.step`), on the tentative pose and
implement position against the ones at the step's start:

1. Ground: while lowering or dumping, the bucket's cutting edge and heel must stay above
   the ground, else the implement's motion is undone (it stands on the ground).
2. Collisions (:meth:`Contact.kind`): the body (the front tyres' fronts and the rear
   corners) inside the receiver's footprint below its side boards; the bucket (its
   outline pin - heel - cutting edge at both bucket corners) through a side or end board
   below its top, or inside the body below its floor (a bucket may reach into the open
   body over the boards); the body against the pile. A step
   that would enter is undone: (a) keep the implement's motion and undo the vehicle's
   (stopped), else (b) keep the vehicle's and undo the implement's, else (c) undo both
   (stopped). The machine is physically stopped, never passes through, and reports
   ``collision`` (plus a DM1 fault, see :mod:`plant_ecu.loader`) for at least
   ``collision.hold_time``.

A machine placed in a collision (scenario set-up) may move until it is free: collisions
count only once its pose touches nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from plant_ecu.environment import Site
from plant_ecu.hydraulics import HydraulicsOut
from plant_ecu.kinematics import Pose
from plant_ecu.linkage import ArmPose, Linkage
from plant_ecu.machine import MachineParams

Kind = Literal["NONE", "RECEIVER", "PILE"]

#: Added to the bucket's reach in the cheap "far from the receiver" test (m): never lets a
#: rounding difference skip a check that would have found a contact.
BUCKET_REACH_MARGIN = 0.05


@dataclass(slots=True)
class ContactOut:
    """What the step may keep."""

    vehicle_moves: bool = True  # keep the vehicle's motion (else back to its start pose)
    vehicle_stopped: bool = False  # wheels and vehicle at standstill
    implement_moves: bool = True  # keep the implement's motion
    implement_stopped: bool = False  # cylinders stopped


class Contact:
    """The checks, and what the machine reports: ``collision`` and its occurrences."""

    __slots__ = (
        "_back",
        "_body_pile",
        "_body_y",
        "_bucket_half_width",
        "_bucket_points",
        "_bucket_reach_sq",
        "_edge",
        "_half_width",
        "_heel",
        "_hold",
        "_l_f",
        "_reach_hinge",
        "_site",
        "_start_collides",
        "_timer",
        "_tyre_d",
        "_tyre_s",
        "collision",
        "occurrences",
        "out",
    )

    def __init__(self, p: MachineParams, linkage: Linkage, site: Site) -> None:
        ch, bk = p.chassis, p.bucket
        self._site = site
        self._l_f = ch.front_to_hinge
        self._back = ch.hinge_to_rear + ch.rear_overhang  # hinge to the rear corners
        self._tyre_d = p.driveline.wheel_radius  # tyre front ahead of the axle
        self._tyre_s = 0.5 * ch.track + 0.5 * ch.tyre_width
        self._half_width = 0.5 * ch.width
        self._body_y = ch.body_point_height
        self._body_pile = p.digging.body_in_pile_depth
        self._hold = p.collision.hold_time
        self._edge = (bk.edge_d, bk.edge_y)
        self._heel = (bk.heel_d, bk.heel_y)
        self._bucket_half_width = 0.5 * bk.width
        self._bucket_points = (self._edge, self._heel, (0.0, 0.0))
        # every checked bucket point lies within this of the pin, seen from above (plus a
        # margin that keeps the cheap test below on the safe side of rounding)
        reach = max(math.hypot(d, y) for d, y in self._bucket_points) + self._bucket_half_width
        self._bucket_reach_sq = (reach + BUCKET_REACH_MARGIN) ** 2
        # reach of every checked point from the hinge (for the cheap "near" tests)
        front = self._l_f + linkage.pivot_d + linkage.length
        front += max(math.hypot(d, y) for d, y in self._bucket_points)
        self._reach_hinge = math.hypot(
            max(front, ch.hinge_to_rear + ch.rear_overhang),
            max(self._bucket_half_width, self._half_width, self._tyre_s),
        )
        self.collision: Kind = "NONE"
        self.occurrences = {"RECEIVER": 0, "PILE": 0}
        self._timer = 0.0
        self._start_collides = False
        self.out = ContactOut()

    def place(self, pose: Pose, arm: ArmPose) -> None:
        """The machine was put at ``pose``/``arm``: is it starting inside a collision?"""
        self._start_collides = self.kind(pose, arm) != "NONE"

    def step(
        self,
        pose0: Pose,
        pose1: Pose,
        arm0: ArmPose,
        arm1: ArmPose,
        hyd: HydraulicsOut,
        dt: float,
    ) -> ContactOut:
        """The step from ``pose0``/``arm0`` to the tentative ``pose1``/``arm1`` (the
        implement moving at the hydraulics' cylinder speeds): what it may keep."""
        out = self.out
        out.vehicle_moves = out.implement_moves = True
        out.vehicle_stopped = out.implement_stopped = False
        arm = arm1
        if (hyd.lift_speed < 0.0 or hyd.tilt_speed < 0.0) and self._in_ground(arm1):
            arm = arm0
            out.implement_moves = False
            out.implement_stopped = True
        kind = "NONE" if self._start_collides else self.kind(pose1, arm)
        if kind != "NONE":
            if self.kind(pose0, arm) != "NONE":
                out.implement_moves = False  # (a) failed: (b) undo the implement's motion
                out.implement_stopped = True
                if self.kind(pose1, arm0) != "NONE":
                    out.vehicle_moves = False  # (c) undo both
                    out.vehicle_stopped = True
            else:
                out.vehicle_moves = False  # (a) undo the vehicle's motion
                out.vehicle_stopped = True
            if self.collision != kind:
                self.occurrences[kind] += 1
            self.collision = kind
            self._timer = self._hold
        elif self._timer > 0.0:
            self._timer -= dt
            if self._timer <= 0.0:
                self._timer = 0.0
                self.collision = "NONE"
        if self._start_collides and self.kind(pose1, arm) == "NONE":
            self._start_collides = False
        return out

    def _in_ground(self, arm: ArmPose) -> bool:
        """The cutting edge or the heel below the ground."""
        _, edge_y = arm.local(self._edge[0], self._edge[1])
        _, heel_y = arm.local(self._heel[0], self._heel[1])
        return min(edge_y, heel_y) < -1e-9

    def kind(self, pose: Pose, arm: ArmPose) -> Kind:
        """What the machine at ``pose``/``arm`` touches: "RECEIVER", "PILE" or "NONE"."""
        site = self._site
        x, z, th = pose.x, pose.z, pose.theta
        ct, st = math.cos(th), math.sin(th)
        # hinge point; everything lies within _reach_hinge of it
        hx, hz = x + self._l_f * ct, z + self._l_f * st
        rr = self._reach_hinge
        near_rec = site.rx_min - rr <= hx <= site.rx_max + rr and site.rz_min - rr <= hz <= rr
        near_pile = hx - rr < 0.0
        if not near_rec and not near_pile:
            return "NONE"
        # front frame: forward u = (-ct, -st), left n = (st, -ct)
        thr = th - pose.gamma
        cr, sr = math.cos(thr), math.sin(thr)
        back = self._back
        rx, rz = hx + back * cr, hz + back * sr
        hw = self._half_width
        dt_ = self._tyre_d
        ts = self._tyre_s
        body = (
            (x - dt_ * ct + ts * st, z - dt_ * st - ts * ct),
            (x - dt_ * ct - ts * st, z - dt_ * st + ts * ct),
            (rx + hw * sr, rz - hw * cr),
            (rx - hw * sr, rz + hw * cr),
        )
        if near_rec and self._touches_receiver(body, pose, arm, ct, st):
            return "RECEIVER"
        if near_pile:
            lim = self._body_pile
            for px, _pz in body:
                if site.pile_surface(px) > lim:
                    return "PILE"
        return "NONE"

    def _touches_receiver(
        self,
        body: tuple[tuple[float, float], ...],
        pose: Pose,
        arm: ArmPose,
        ct: float,
        st: float,
    ) -> bool:
        """The body inside the receiver's footprint below its boards; the bucket (its
        outline pin - heel - cutting edge at both corners) crossing a side board below
        its top, or inside the body below its floor."""
        site = self._site
        h = site.receiver_height
        if self._body_y < h:
            for px, pz in body:
                if site.over_receiver(px, pz):
                    return True
        # the bucket's outline lies within its reach of the pin: when that disc misses the
        # footprint, no point is over the body and no segment crosses a board
        pin_x, pin_z = pose.x - arm.pin_d * ct, pose.z - arm.pin_d * st
        dx = max(site.rx_min - pin_x, pin_x - site.rx_max, 0.0)
        dz = max(site.rz_min - pin_z, pin_z, 0.0)
        if dx * dx + dz * dz > self._bucket_reach_sq:
            return False
        bw = self._bucket_half_width
        floor = site.receiver_floor
        for side in (1.0, -1.0):
            points = []
            for bd, by in self._bucket_points:
                d, y = arm.local(bd, by)
                cx, cz = pose.x - d * ct + side * bw * st, pose.z - d * st - side * bw * ct
                if y < floor and site.over_receiver(cx, cz):
                    return True
                points.append((cx, cz, y))
            for i in range(len(points)):
                if _crosses_board(site, points[i - 1], points[i], h):
                    return True
        return False


def _crosses_board(
    site: Site, p0: tuple[float, float, float], p1: tuple[float, float, float], h: float
) -> bool:
    """Whether the segment p0-p1 (x, z, height) passes through one of the receiver's
    boards (the sides z = 0 and z = -width, the ends x = x_min and x = x_max) below its
    top."""
    (x0, z0, y0), (x1, z1, y1) = p0, p1
    if min(y0, y1) >= h:
        return False
    for at, i, lo, hi in (
        (0.0, 1, site.rx_min, site.rx_max),
        (site.rz_min, 1, site.rx_min, site.rx_max),
        (site.rx_min, 0, site.rz_min, 0.0),
        (site.rx_max, 0, site.rz_min, 0.0),
    ):
        a0, a1 = (z0, z1) if i == 1 else (x0, x1)
        if (a0 - at) * (a1 - at) >= 0.0:
            continue  # both on one side (or touching)
        u = (at - a0) / (a1 - a0)
        other = (x0 + u * (x1 - x0)) if i == 1 else (z0 + u * (z1 - z0))
        if lo <= other <= hi and y0 + u * (y1 - y0) < h:
            return True
    return False
