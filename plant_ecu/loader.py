"""The assembled wheel loader: the subsystems, and the wiring that couples them.

Every internal step ``dt`` (``[numerics] dt``, 5 ms by default) runs the wiring list of
:meth:`WheelLoader._substep`: one subsystem per line, in step order, each taking the
controls and the records of the subsystems before it and returning its own record
(reused from step to step: read it, do not keep it). In short: transmission ->
converter -> pile reaction and implement loads -> working hydraulics and steering ->
start interlock and engine -> axle loads and driveline -> kinematics and implement
motion (tentative) -> contact with ground, pile and receiver (what would enter is
undone) -> every subsystem accepts what the contact allows -> digging and filling ->
emptying. Each module's docstring states its physics.

``state()`` is what the machine reports on the bus (with DM1 faults: a collision as
``Dtc.RECEIVER_COLLISION`` / ``Dtc.MACHINE_IN_PILE`` in DM1_VEHICLE, a stalled engine as
``Dtc.ENGINE_STALLED`` in DM1_ENGINE), ``internals()`` what it does not. Only pure-Python
floats in the step; deterministic: the same controls give bit-identical states.
"""

from __future__ import annotations

import math

from dbc.diagnostics import Dtc, Fault
from dbc.parameters import ConfigError
from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace
from plant_ecu.axles import AxleLoads
from plant_ecu.contact import Contact
from plant_ecu.digging import Digging
from plant_ecu.driveline import Driveline
from plant_ecu.engine import RPM, Engine, StartInterlock
from plant_ecu.environment import Site
from plant_ecu.hydraulics import BAR, WorkingHydraulics
from plant_ecu.implement import Implement
from plant_ecu.kinematics import Kinematics, Pose
from plant_ecu.linkage import Linkage
from plant_ecu.machine import MachineParams
from plant_ecu.payload import Payload
from plant_ecu.steering import Steering
from plant_ecu.torque_converter import TorqueConverter
from plant_ecu.transmission import Transmission

#: DM1 node and DTC of each collision kind.
COLLISION_DTC = {"RECEIVER": Dtc.RECEIVER_COLLISION, "PILE": Dtc.MACHINE_IN_PILE}
COLLISION_NODE = Dtc.RECEIVER_COLLISION.node
#: DM1 node of the engine's faults (stall).
ENGINE_NODE = Dtc.ENGINE_STALLED.node


def check_site(params: MachineParams, workplace: Workplace) -> float:
    """Refuse a receiver this machine cannot dump into, before anything runs: its side
    boards must not be higher than the machine's dump clearance (cutting edge at full
    lift and 45 deg dump, :meth:`Linkage.dump_clearance`). Returns that clearance (m);
    :class:`~dbc.parameters.ConfigError` (one line) otherwise."""
    clearance = Linkage(params.linkage, params.bucket).dump_clearance()
    board = workplace.receiver_height
    if board > clearance + 1e-9:
        raise ConfigError(
            f"workplace: receiver.height = {board:g} m: this loader cannot dump over side "
            f"boards higher than its dump clearance, {clearance:.2f} m (cutting edge at "
            "full lift and 45 deg dump); use a lower truck or a machine with more reach"
        )
    return clearance


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


class WheelLoader:
    """A physical wheel loader on a workplace. ``step(controls, duration)`` advances it,
    ``state()`` is what it reports on the bus, ``internals()`` what it does not."""

    def __init__(self, params: MachineParams, workplace: Workplace) -> None:
        p = params
        check_site(p, workplace)
        self.params = p
        self.workplace = workplace
        self.dt = p.numerics.dt
        self._k = 0
        self.site = site = Site(workplace)
        self.engine = Engine(p.engine, p.initial_state.engine_speed)
        self.interlock = StartInterlock(p.engine.restart_hold, p.driveline.brake_pressed_threshold)
        self.transmission = Transmission(p.transmission, p.driveline.axle_ratio)
        self.converter = TorqueConverter(p.torque_converter, self.engine.omega)
        self.steering = Steering(p.steering, p.chassis.articulation_max)
        self.hydraulics = WorkingHydraulics(p.working_hydraulics, p.lift_control.scale)
        self.linkage = lk = Linkage(p.linkage, p.bucket)
        self.implement = Implement(lk, self.hydraulics, p.working_hydraulics)
        self.payload = Payload(p.emptying, p.bucket.heaped_capacity, site, p.bucket.width)
        self.digging = Digging(p.digging, p.bucket, site, self.implement.tilt_lever)
        self.axles = AxleLoads(p.chassis, p.driveline, lk)
        self.driveline = Driveline(
            p.driveline,
            p.numerics.coulomb_speed_band,
            self.transmission.efficiency,
            self.converter.inertia_turbine,
        )
        wp = workplace
        start = Pose(x=wp.start_x, z=wp.a, theta=math.radians(wp.start_theta))
        self.kinematics = Kinematics(p.chassis, start)
        self.contact = Contact(p, lk, site)
        self._gears = len(p.transmission.forward_ratios)  # highest gear request
        self._brake_switch = p.driveline.brake_pressed_threshold
        self._controls = Controls()
        phi0 = lk.phi_for_pin_height(p.initial_state.pin_height)
        self.implement.set(
            lk.cylinder_length(phi0),
            _clamp(
                lk.delta_for(phi0, math.radians(p.initial_state.bucket_angle)),
                lk.delta_min,
                lk.delta_max,
            ),
        )
        if wp.start_bucket_full:
            self.payload.load(self.payload.capacity_kg)
        self.contact.place(self.kinematics.pose, self.implement.now)

    # ------------------------------------------------------------------ the wiring
    def _substep(self, c: Controls) -> None:
        """One internal step: each line a subsystem, in step order (see the module doc)."""
        dt = self.dt
        drive = self.driveline  # w, v, accel at the step's start
        pose = self.kinematics.pose
        arm = self.implement.now
        omega_e = self.engine.omega
        # power flow: engine shaft, pumps, converter, at the step's start
        gear = self.transmission.step(c, drive.v, dt)
        conv = self.converter.step(gear, omega_e, drive.w, dt)
        pile = self.digging.reaction(c, pose)
        loads = self.implement.loads(c, pile, self.payload.bucket_kg)
        hyd = self.hydraulics.step(c, loads, omega_e)
        steer = self.steering.step(c, omega_e, pose.gamma, drive.v)
        crank = self.interlock.step(c, self.engine.running, dt)
        self.engine.step(
            dt, c.throttle, conv.impeller_torque + hyd.pump_torque + steer.pump_torque, crank
        )
        # motion: wheels and vehicle, frames, implement (tentative)
        axles = self.axles.step(arm, self.payload.bucket_kg, pile.raise_resist, drive.accel)
        wheels = drive.step(c, gear, conv, axles, pile, dt)
        pose1 = self.kinematics.step(steer.rate, drive.v, wheels.speed, dt)
        arm1 = self.implement.step(hyd, dt)
        # contact: keep what does not enter the ground, the pile or the receiver
        ok = self.contact.step(pose, pose1, arm, arm1, hyd, dt)
        pose = self.kinematics.accept(ok.vehicle_moves, dt)
        arm = self.implement.accept(ok.implement_moves, ok.implement_stopped)
        drive.accept(ok.vehicle_stopped, dt)
        # material: penetration and filling, emptying
        dig = self.digging.step(pose, arm, drive.v, self.implement.motion, self.payload, dt)
        self.payload.step(arm.beta, dig.edge_x, dig.edge_z, pose.theta, dt)

    # ------------------------------------------------------------------ public API
    @property
    def time_s(self) -> float:
        return self._k * self.dt

    @property
    def x(self) -> float:
        return self.kinematics.pose.x

    @property
    def z(self) -> float:
        return self.kinematics.pose.z

    @property
    def theta(self) -> float:
        return self.kinematics.pose.theta

    @property
    def gamma(self) -> float:
        return self.kinematics.pose.gamma

    @property
    def v(self) -> float:
        return self.driveline.v

    @property
    def lift_length(self) -> float:
        return self.implement.now.lift_length

    @property
    def delta(self) -> float:
        return self.implement.now.delta

    def step(self, controls: Controls, duration: float) -> None:
        """Advance by ``duration`` s (rounded to whole internal steps) with constant
        controls."""
        c = controls
        throttle = _clamp(float(c.throttle), 0.0, 1.0)
        brake = _clamp(float(c.brake), 0.0, 1.0)
        steer = _clamp(float(c.steering), -1.0, 1.0)
        lift = _clamp(float(c.lift), -1.0, 1.0)
        tilt = _clamp(float(c.tilt), -1.0, 1.0)
        direction = 1 if c.direction > 0 else (-1 if c.direction < 0 else 0)
        gear_req = int(c.gear_request) if 0 <= int(c.gear_request) <= self._gears else 0
        kick = bool(c.kickdown)
        self._controls = clamped = Controls(
            throttle, brake, steer, direction, gear_req, kick, lift, tilt
        )
        n = round(duration / self.dt)
        for _ in range(n):
            self._substep(clamped)
            self._k += 1

    def select_gear(self, selection: tuple[int, int] | None) -> None:
        """Let a transmission controller on the bus choose the gear: ``(direction, gear)``
        (direction -1/0/+1, gear 1..n; (0, 0) neutral) the gearbox shifts to from the next
        step on, instead of its shift logic following the controls; None: the built-in
        logic again."""
        self.transmission.commanded = selection

    def place(
        self,
        x: float | None = None,
        z: float | None = None,
        theta_deg: float | None = None,
        articulation_deg: float | None = None,
        pin_height: float | None = None,
        bucket_angle_deg: float | None = None,
        payload_kg: float | None = None,
    ) -> None:
        """Put the (standing) machine into a pose: for benches, tests and scenario set-up,
        never called by the ECU loop. Unchanged where None."""
        pose = self.kinematics.pose
        if x is not None:
            pose.x = float(x)
        if z is not None:
            pose.z = float(z)
        if theta_deg is not None:
            pose.theta = math.radians(theta_deg)
        if articulation_deg is not None:
            g = math.radians(articulation_deg)
            pose.gamma = _clamp(g, -self.steering.gamma_max, self.steering.gamma_max)
        beta = None if bucket_angle_deg is None else math.radians(bucket_angle_deg)
        self.implement.place(pin_height, beta)
        if payload_kg is not None:
            self.payload.load(_clamp(float(payload_kg), 0.0, self.payload.capacity_kg))
        self.payload.settle()
        self.contact.place(pose, self.implement.now)

    def set_arm_length(self, length: float) -> None:
        """Set the lift cylinder length directly (clamped to its stroke); bench use."""
        self.implement.set_length(length)
        self.payload.settle()

    def set_tilt(self, delta_deg: float) -> None:
        """Set the tilt (cylinder) angle directly (clamped to its stroke); bench use."""
        self.implement.set_tilt(math.radians(delta_deg))
        self.payload.settle()

    def state(self) -> MachineState:
        eng = self.engine
        tr = self.transmission
        ref = eng.reference_torque
        arm = self.implement.now
        contact = self.contact
        faults: dict[str, list[Fault]] = {}
        if contact.collision != "NONE":
            dtc = COLLISION_DTC[contact.collision]
            faults[COLLISION_NODE] = [dtc.fault(contact.occurrences[contact.collision])]
        if not eng.running:
            faults[ENGINE_NODE] = [Dtc.ENGINE_STALLED.fault(max(eng.stalls, 1))]
        hyd = self.hydraulics.out
        return MachineState(
            x_m=self.x,
            z_m=self.z,
            theta_deg=math.degrees(self.theta),
            speed_mps=self.v,
            articulation_deg=math.degrees(self.gamma),
            collision=contact.collision,
            bucket_height_m=arm.pin_y,
            bucket_angle_deg=math.degrees(arm.beta),
            lift_pressure_bar=hyd.lift_pressure / BAR,
            tilt_pressure_bar=hyd.tilt_pressure / BAR,
            bucket_payload_kg=self.payload.bucket_kg,
            receiver_payload_kg=self.payload.receiver_kg,
            engine_speed_rpm=eng.omega * RPM,
            # in % of the reference torque; the codec clips to the DBC's signal range
            engine_torque_pct=100.0 * eng.torque / ref,
            demand_torque_pct=100.0 * eng.demand_torque() / ref,
            fuel_rate_lph=eng.fuel_gps * 3.6 / self.params.engine.fuel_density,
            selected_gear=tr.target_direction * tr.target_gear,
            current_gear=tr.direction * tr.gear,
            gear_ratio=tr.ratio(tr.direction, tr.gear),
            brake_pressed=self._controls.brake >= self._brake_switch,
            faults=faults,
        )

    def internals(self) -> dict[str, float]:
        """Quantities a real machine does not put on the bus (bench, tests, analysis)."""
        eng = self.engine
        hy = self.hydraulics.out
        st = self.steering.out
        conv = self.converter.out
        i_s = self.transmission.out.ratio
        drive = self.driveline
        axles = self.axles.out
        dig = self.digging.out
        impl = self.implement
        edge_x, edge_z, edge_y = self.digging.edge(self.kinematics.pose, impl.now)
        density = self.params.engine.fuel_density
        return {
            "time_s": self.time_s,
            "engine_torque_nm": eng.torque,
            "engine_power_kw": eng.torque * eng.omega / 1000.0,
            "engine_fuel_fraction": eng.u,
            "engine_running": float(eng.running),
            "engine_stalls": float(eng.stalls),
            "pump_torque_limited": float(hy.torque_limited),
            "impeller_torque_nm": conv.impeller_torque,
            "turbine_torque_nm": conv.turbine_torque,
            "speed_ratio": conv.speed_ratio,
            "turbine_speed_rpm": (drive.w * i_s if i_s != 0.0 else self.converter.free_speed) * RPM,
            "pump_torque_nm": hy.pump_torque,
            "pump_flow_lpm": hy.pump_flow * 60000.0,
            "pump_flow_max_lpm": hy.pump_flow_max * 60000.0,
            "pump_pressure_bar": hy.pump_pressure / BAR,
            "lift_flow_lpm": hy.lift_flow * 60000.0,
            "tilt_flow_lpm": hy.tilt_flow * 60000.0,
            "hydraulic_power_kw": hy.pump_torque * eng.omega / 1000.0,
            "lift_relief": float(hy.lift_relief),
            "tilt_relief": float(hy.tilt_relief),
            "steering_torque_nm": st.pump_torque,
            "steering_flow_lpm": st.flow * 60000.0,
            "steering_pressure_bar": st.pressure / BAR,
            "aux_torque_nm": eng.aux,
            "wheel_speed_radps": drive.w,
            "wheel_drive_torque_nm": conv.turbine_torque * i_s * drive.eta,
            "slip_speed_mps": drive.radius * drive.w - drive.v,
            "tyre_force_n": drive.out.tyre_force,
            "traction_limit_n": axles.traction_limit,
            "front_axle_load_n": axles.front,
            "rear_axle_load_n": axles.rear,
            "penetration_force_n": dig.penetration,
            "dig_depth_m": dig.depth,
            "arm_angle_deg": math.degrees(impl.now.phi),
            "tilt_angle_deg": math.degrees(impl.now.delta),
            "lift_cylinder_speed_mps": impl.motion.lift,
            "tilt_cylinder_speed_mps": impl.motion.tilt,
            "articulation_rate_degps": math.degrees(self.kinematics.gamma_rate),
            "edge_x_m": edge_x,
            "edge_z_m": edge_z,
            "edge_height_m": edge_y,
            "spilled_kg": self.payload.spilled_kg,
            "stuck_kg": self.payload.stuck_kg,
            "fuel_used_kg": eng.fuel_used_g / 1000.0,
            "fuel_used_l": eng.fuel_used_g / 1000.0 / density,
            "distance_m": self.kinematics.distance,
            "shifting": float(self.transmission.shifting),
            "mass_kg": self.params.chassis.operating_mass + self.payload.bucket_kg,
        }
