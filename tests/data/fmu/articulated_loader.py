"""A small plant FMU that is not loaderbus's: a kinematic articulated wheel loader with a
first-order lift (for ``plant-ecu --fmu``; built with ``pythonfmu build``).

Its own names and units, as a foreign machine team's model would have them: speed in
km/h, heading and articulation in rad, payload in t; commands as fractions (-1..1).
The front axle drives the position (x, z) in the paper's frame (heading 0 = facing -x,
+90 deg = facing -z); the articulated frames follow the usual kinematics
theta' = (v sin g + Lr g') / (Lf cos g + Lr).
"""

import math

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real

OUT = {
    "causality": Fmi2Causality.output,
    "variability": Fmi2Variability.discrete,
    "initial": Fmi2Initial.exact,
}
IN = {"causality": Fmi2Causality.input, "variability": Fmi2Variability.discrete}
PAR = {
    "causality": Fmi2Causality.parameter,
    "variability": Fmi2Variability.fixed,
    "initial": Fmi2Initial.exact,
}


class ArticulatedLoader(Fmi2Slave):
    author = "a machine team"
    description = "kinematic articulated wheel loader, first-order lift"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # inputs
        self.throttle = 0.0
        self.brake = 1.0
        self.gear_dir = 0
        self.steer_cmd = 0.0
        self.lift_cmd = 0.0
        self.tilt_cmd = 0.0
        # parameters
        self.x0 = 2.6
        self.z0 = 10.0
        self.lf = 1.775
        self.lr = 1.775
        self.v_max = 4.0
        self.tau_drive = 1.2
        self.decel_brake = 5.0
        self.gamma_max = 0.663
        self.steer_rate = 0.35
        self.h_min = 0.3
        self.h_max = 4.35
        self.tau_lift = 2.0
        self.tilt_rate = 50.0
        self.payload0 = 7.6
        self.dump_rate = 4.0
        self.receiver_height = 3.1
        # outputs
        self.pos_x = self.x0
        self.pos_z = self.z0
        self.heading = 0.0
        self.v = 0.0
        self.gamma = 0.0
        self.pin_height = 0.6
        self.bucket_pitch = 15.0
        self.engine_rpm = 800.0
        self.load = self.payload0
        self.load_receiver = 0.0
        self.brake_on = True
        for name in ("throttle", "brake", "steer_cmd", "lift_cmd", "tilt_cmd"):
            self.register_variable(Real(name, **IN))
        self.register_variable(Integer("gear_dir", **IN))
        for name in (
            "x0",
            "z0",
            "lf",
            "lr",
            "v_max",
            "tau_drive",
            "decel_brake",
            "gamma_max",
            "steer_rate",
            "h_min",
            "h_max",
            "tau_lift",
            "tilt_rate",
            "payload0",
            "dump_rate",
            "receiver_height",
        ):
            self.register_variable(Real(name, **PAR))
        for name in (
            "pos_x",
            "pos_z",
            "heading",
            "v",
            "gamma",
            "pin_height",
            "bucket_pitch",
            "engine_rpm",
            "load",
            "load_receiver",
        ):
            self.register_variable(Real(name, **OUT))
        self.register_variable(Boolean("brake_on", **OUT))

    def exit_initialization_mode(self):
        self.pos_x, self.pos_z, self.load = self.x0, self.z0, self.payload0

    def do_step(self, current_time, step_size):
        n = max(1, round(step_size / 0.005))
        for _ in range(n):
            self._substep(step_size / n)
        return True

    def _substep(self, dt):
        clamp = lambda x, lo, hi: min(max(x, lo), hi)  # noqa: E731
        throttle = clamp(self.throttle, 0.0, 1.0)
        brake = clamp(self.brake, 0.0, 1.0)
        rpm_target = 750.0 + 1400.0 * throttle
        self.engine_rpm += (rpm_target - self.engine_rpm) * dt / 0.4
        v = self.v / 3.6  # km/h -> m/s
        direction = (self.gear_dir > 0) - (self.gear_dir < 0)
        target = direction * throttle * self.v_max
        accel = (target - v) / self.tau_drive if direction else -0.3 * v
        if direction and target == 0.0:
            accel = -0.3 * v
        v_new = v + accel * dt
        if brake > 0.0:
            slow = self.decel_brake * brake * dt
            v_new = 0.0 if abs(v_new) <= slow else v_new - math.copysign(slow, v_new)
        g_rate = clamp(self.steer_cmd, -1.0, 1.0) * self.steer_rate
        gamma = clamp(self.gamma + g_rate * dt, -self.gamma_max, self.gamma_max)
        g_dot = (gamma - self.gamma) / dt
        theta_dot = (v_new * math.sin(gamma) + self.lr * g_dot) / (
            self.lf * math.cos(gamma) + self.lr
        )
        self.heading += theta_dot * dt
        self.pos_x += -v_new * math.cos(self.heading) * dt
        self.pos_z += -v_new * math.sin(self.heading) * dt
        self.gamma = gamma
        self.v = v_new * 3.6
        lift = clamp(self.lift_cmd, -1.0, 1.0)
        if lift > 0:
            self.pin_height += lift * (self.h_max - self.pin_height) * dt / self.tau_lift
        elif lift < 0:
            self.pin_height += lift * (self.pin_height - self.h_min) * dt / self.tau_lift
        self.bucket_pitch = clamp(
            self.bucket_pitch + clamp(self.tilt_cmd, -1.0, 1.0) * self.tilt_rate * dt, -45.0, 45.0
        )
        if self.bucket_pitch < -10.0 and self.pin_height > self.receiver_height and self.load > 0:
            moved = min(self.load, self.dump_rate * dt * (-self.bucket_pitch - 10.0) / 35.0)
            self.load -= moved
            self.load_receiver += moved * 1000.0
        self.brake_on = brake >= 0.1
