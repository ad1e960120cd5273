"""Two loaderbus FMUs in a closed loop with fmpy, and the same cycle from the bus-less
session, as comparable traces (for the tests, the bench and the README's figures).

The loop is a fixed-step Gauss-Seidel master at the DBC tick, in the order the ECUs'
lock-step gives (docs/DESIGN.md, "Time and lock-step")::

    t = k T:  plant outputs (state at t) -> operator inputs; operator doStep(t, T)
              operator outputs (its decision at t) -> plant inputs; plant doStep(t, T)

so the controls decided on the state at ``t`` drive the plant over ``[t, t + T]``, as in
:class:`loaderbus.cosim.CoSimulation`. What still differs from the session is what the
bus does: quantisation to the DBC's resolutions and the slower state messages (CCVS1,
ETC2, LFE1 and PAYLOAD every 100 ms).

:func:`cycle_marks` reduces a trace to what the paper's cycle is judged by: the reversing
point, the arrival at the receiver and the payload delivered.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dbc import contract
from dbc.errors import RunError
from dbc.vectors import MachineState, OperatorStatus
from loaderbus.analysis import reversing_points
from loaderbus.cosim import CoSimulation
from loaderbus.fmu import interface
from loaderbus.fmu.importer import Fmu, open_fmu
from loaderbus.fmu.slave import state_of

#: Phases that mean "at the receiver" (the arrival).
ARRIVAL_PHASES = ("P5A_LIFT_AT_RECEIVER", "P6_BUCKET_EMPTYING")


@dataclass
class Trace:
    """One sample per tick: time, the state the operator saw, its status after it."""

    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    z_m: list[float] = field(default_factory=list)
    theta_deg: list[float] = field(default_factory=list)
    speed_mps: list[float] = field(default_factory=list)
    receiver_payload_kg: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    cycle_count: list[int] = field(default_factory=list)
    wall_s: float = 0.0

    def add(self, t: float, s: MachineState, st: OperatorStatus) -> None:
        self.t_s.append(t)
        self.x_m.append(s.x_m)
        self.z_m.append(s.z_m)
        self.theta_deg.append(s.theta_deg)
        self.speed_mps.append(s.speed_mps)
        self.receiver_payload_kg.append(s.receiver_payload_kg)
        self.phase.append(st.phase)
        self.cycle_count.append(st.cycle_count)


@dataclass(frozen=True)
class CycleMarks:
    """The first cycle's reversing point (reverse -> forward), arrival at the receiver
    (first tick in :data:`ARRIVAL_PHASES`) and the payload the receiver holds when the
    cycle is counted complete."""

    reversing_t_s: float
    reversing_x_m: float
    reversing_z_m: float
    arrival_t_s: float
    arrival_x_m: float
    arrival_z_m: float
    arrival_theta_deg: float
    payload_kg: float
    cycle_end_t_s: float


def cycle_marks(trace: Trace) -> CycleMarks:
    """:class:`CycleMarks` of a trace; RunError when the trace holds no complete cycle."""
    t = np.asarray(trace.t_s)
    done = [i for i, n in enumerate(trace.cycle_count) if n >= 1]
    if not done:
        raise RunError(f"no completed cycle within {t[-1] if t.size else 0:.1f} s")
    end = done[0]
    rev = [p for p in reversing_points(t[:end], np.asarray(trace.speed_mps[:end])) if p.to_forward]
    arrive = [i for i, ph in enumerate(trace.phase[:end]) if ph in ARRIVAL_PHASES]
    if not rev or not arrive:
        raise RunError("the cycle has no reversing point or no arrival at the receiver")
    r, a = rev[0].index, arrive[0]
    return CycleMarks(
        reversing_t_s=rev[0].t_s,
        reversing_x_m=trace.x_m[r],
        reversing_z_m=trace.z_m[r],
        arrival_t_s=trace.t_s[a],
        arrival_x_m=trace.x_m[a],
        arrival_z_m=trace.z_m[a],
        arrival_theta_deg=trace.theta_deg[a],
        payload_kg=trace.receiver_payload_kg[end],
        cycle_end_t_s=trace.t_s[end],
    )


def session_trace(
    machine: Mapping[str, Any],
    operator: Mapping[str, Any],
    workplace: Mapping[str, Any],
    *,
    cycles: int,
    max_sim_time_s: float,
) -> Trace:
    """The bus-less session (:class:`~loaderbus.cosim.CoSimulation`, the same frames as
    ``run_session``) as a trace: the plant's state at each tick and the operator's status
    after it."""
    sim = CoSimulation(machine, operator, workplace, cycles=cycles)
    period = sim.period_s
    trace = Trace()
    wall = time.perf_counter()
    while sim.tick * period <= max_sim_time_s + 1e-9 and not sim.done:
        t = sim.tick * period
        sim.step()
        trace.add(t, sim.plant_app.loader.state(), sim.operator_app.status)
    trace.wall_s = time.perf_counter() - wall
    return trace


class FmuLoop:
    """Our operator FMU against a plant FMU with our variable names (both started)."""

    def __init__(
        self,
        operator_fmu: str | Path,
        plant_fmu: str | Path,
        *,
        operator_parameters: Mapping[str, Any] | None = None,
        plant_parameters: Mapping[str, Any] | None = None,
    ) -> None:
        self.period_s = contract.tick_period_s()
        op_in, op_out = interface.operator_ports()
        pl_in, _ = interface.plant_ports()
        self.state_ports = list(op_in)
        self.control_ports = list(pl_in)
        self.status_ports = [p for p in op_out if p.vector == "status"]
        self.fmus: list[Fmu] = []
        try:
            self.operator = self._start(operator_fmu, "operator", operator_parameters)
            self.plant = self._start(plant_fmu, "plant", plant_parameters)
            names = [p.name for p in self.state_ports]
            self.plant_state = self.plant.access(names)
            self.operator_state = self.operator.access(names)
            controls = [p.name for p in self.control_ports]
            self.operator_controls = self.operator.access(controls)
            self.plant_controls = self.plant.access(controls)
            self.operator_status = self.operator.access([p.name for p in self.status_ports])
        except BaseException:
            self.close()
            raise
        self.tick = 0

    def _start(self, path: str | Path, name: str, parameters: Mapping[str, Any] | None) -> Fmu:
        fmu = open_fmu(path, instance_name=name)
        self.fmus.append(fmu)
        return fmu.start(parameters)

    def step(self) -> tuple[float, list[Any], list[Any]]:
        """One tick: (t, the state values the operator saw, its status values after)."""
        t = self.tick * self.period_s
        state = self.plant_state.get()
        self.operator_state.set(state)
        self.operator.do_step(t, self.period_s)
        self.plant_controls.set(self.operator_controls.get())
        self.plant.do_step(t, self.period_s)
        self.tick += 1
        return t, state, self.operator_status.get()

    def run(self, *, cycles: int, max_sim_time_s: float) -> Trace:
        trace = Trace()
        wall = time.perf_counter()
        count = 0
        while self.tick * self.period_s <= max_sim_time_s + 1e-9 and count < cycles:
            t, state, status = self.step()
            names = (p.name for p in self.state_ports)
            seen = state_of(self.state_ports, dict(zip(names, state, strict=True)))
            st = OperatorStatus(
                **{p.field: p.from_fmu(v) for p, v in zip(self.status_ports, status, strict=True)}
            )
            count = st.cycle_count
            trace.add(t, seen, st)
        trace.wall_s = time.perf_counter() - wall
        return trace

    def close(self) -> None:
        for fmu in reversed(self.fmus):
            fmu.close()
        self.fmus.clear()

    def __enter__(self) -> FmuLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
