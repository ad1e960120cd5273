"""Driveline and longitudinal vehicle dynamics: wheels, tyres, brakes, resistances.

Two degrees of freedom: the wheel speed ``w`` (rad/s, all wheels rigidly coupled: no
inter-axle differential, typical of wheel loaders; the turbine and gearbox inertia are
reflected onto it when a gear is engaged) and the vehicle speed ``v`` (m/s, front axle).
The tyre force is linear in the slip speed ``r*w - v`` up to the traction limit
``mu * (N_front + N_rear)`` (each axle's normal load, clamped at 0), then saturates.
Brakes (on the wheels) and rolling resistance / penetration resistance (on the vehicle)
are Coulomb forces, regularised within a small speed band around standstill; within
that band the brakes hold the wheels exactly (static friction) when their torque
suffices.

Integration: linearly implicit (backward) Euler of the coupled pair, so the stiff tyre
and the Coulomb bands are stable at any step; a Coulomb term outside its band is taken
explicitly and a speed that would cross zero in one step is stopped at zero.
"""

from __future__ import annotations


def solve(
    dt: float,
    w: float,
    v: float,
    inertia: float,
    mass: float,
    radius: float,
    drive_torque: float,
    brake_torque: float,
    resist_forward: float,
    resist_backward: float,
    traction_limit: float,
    slip_stiffness: float,
    band: float,
) -> tuple[float, float, float]:
    """One step of the wheel/vehicle pair: ``(w', v', tyre force)``.

    ``drive_torque`` acts on the wheels (N*m), ``brake_torque`` >= 0 opposes wheel
    rotation, ``resist_forward``/``resist_backward`` >= 0 oppose the vehicle moving
    forward/backward (N), ``slip_stiffness`` is N per m/s of slip speed.
    """
    wband = band / radius
    # Coulomb terms: (implicit coefficient, explicit force)
    if w > wband:
        bw, tw = 0.0, brake_torque
    elif w < -wband:
        bw, tw = 0.0, -brake_torque
    else:
        bw, tw = brake_torque / wband, 0.0
    if v > band:
        bv, fv = 0.0, resist_forward
    elif v < -band:
        bv, fv = 0.0, -resist_backward
    else:
        bv, fv = (resist_forward if v >= 0.0 else resist_backward) / band, 0.0
    c = slip_stiffness
    if bw != 0.0:
        # static brake: try the wheels held (w' = 0); accept if the brake can hold them
        v1 = (mass * v - dt * fv) / (mass + dt * (bv + c))
        f = -c * v1
        if f > traction_limit or f < -traction_limit:
            f = traction_limit if f > 0.0 else -traction_limit
            v1 = (mass * v + dt * (f - fv)) / (mass + dt * bv)
        hold = drive_torque - radius * f + inertia * w / dt
        if -brake_torque <= hold <= brake_torque:
            return 0.0, v1, f
    a11 = inertia + dt * (bw + c * radius * radius)
    a12 = -dt * c * radius
    a21 = -dt * c * radius
    a22 = mass + dt * (bv + c)
    b1 = inertia * w + dt * (drive_torque - tw)
    b2 = mass * v - dt * fv
    det = a11 * a22 - a12 * a21
    w1 = (b1 * a22 - a12 * b2) / det
    v1 = (a11 * b2 - a21 * b1) / det
    f = c * (radius * w1 - v1)
    if f > traction_limit or f < -traction_limit:
        f = traction_limit if f > 0.0 else -traction_limit
        w1 = (inertia * w + dt * (drive_torque - tw - radius * f)) / (inertia + dt * bw)
        v1 = (mass * v + dt * (f - fv)) / (mass + dt * bv)
    # an explicit Coulomb term must not reverse the motion within one step
    if tw != 0.0 and (w1 > 0.0) != (w > 0.0):
        w1 = 0.0
    if fv != 0.0 and (v1 > 0.0) != (v > 0.0):
        v1 = 0.0
    return w1, v1, f
