"""The ECU applications that step an FMU instead of loaderbus's own model (``--fmu``).

:class:`FmuPlant` stands behind the machine-side nodes as :class:`plant_ecu.ecu.
PlantApplication` does, with the same watchdog (``[ecu]`` of the machine file: on lost
controls the FMU gets the safe controls and DM1_VEHICLE reports CONTROLS_LOST): per tick
it sets the FMU's inputs from the controls, advances it one tick
(``steps_per_tick`` doStep calls) and reports its outputs as the state frames.

:class:`FmuOperator` stands behind the OPERATOR node as :class:`operator_ecu.ecu.
OperatorApplication` does: per tick it sets the FMU's inputs from the state it parsed
(and the FMU's state-valid input, when it has one), runs one doStep from ``t = k T`` and
sends the outputs as the controls and status. While a state once seen is missing or
invalid it reports MACHINE_STATE_LOST in DM1_OPERATOR (the rule of
:class:`operator_ecu.ecu.MachineStateWatch`); an FMU without a state-valid input then has
its controls replaced by holding the machine (neutral, brakes on).

:func:`plant_from_files` / :func:`operator_from_files` check everything and start the FMU
before any bus is opened.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bus.ecu import FrameValues, TickInput
from dbc import contract
from dbc.diagnostics import Dtc, Fault
from dbc.signals import (
    CONTROL_MESSAGES,
    checked_levers,
    controls_from_values,
    controls_to_messages,
    lever_echo_step,
    machine_nodes,
    operator_nodes,
    state_from_values,
    state_to_messages,
    status_to_messages,
)
from dbc.vectors import Controls, MachineState
from loaderbus.fmu.importer import Fmu, open_fmu
from loaderbus.fmu.mapping import Binding, bind, load_mapping
from operator_ecu.ecu import MachineStateWatch, machine_state_messages
from operator_ecu.skills import hold
from plant_ecu.ecu import WATCHDOG_NODE, ControlsWatchdog, safe_controls
from plant_ecu.params import machine_params

log = logging.getLogger(__name__)

#: Our operator FMU's parameter for the cycles after which it stops (FINISHED).
SESSION_CYCLES = "operator.session.cycles"


class _FmuApp:
    """What both have: the FMU, its binding, the FMU's own time."""

    def __init__(self, fmu: Fmu, binding: Binding, tick_period_s: float) -> None:
        self.fmu = fmu
        self.binding = binding
        self.period_s = tick_period_s
        self.inputs = fmu.access([link.variable.name for link in binding.inputs])
        self.outputs = fmu.access([link.variable.name for link in binding.outputs])
        self.t_fmu = 0.0

    def advance(self, duration_s: float) -> None:
        """doStep over ``duration_s`` in ``steps_per_tick`` steps per tick period."""
        n = max(1, round(duration_s / self.period_s)) * self.binding.steps_per_tick
        h = duration_s / n
        for _ in range(n):
            self.fmu.do_step(self.t_fmu, h)
            self.t_fmu += h

    def close(self) -> None:
        self.fmu.close()


class FmuPlant(_FmuApp):
    """A plant FMU as the runner's application (:class:`bus.ecu.Application`)."""

    nodes = machine_nodes()
    receives = CONTROL_MESSAGES

    def __init__(
        self, fmu: Fmu, binding: Binding, machine: Mapping[str, Any], tick_period_s: float
    ) -> None:
        super().__init__(fmu, binding, tick_period_s)
        ecu = machine_params(machine).ecu
        self.watchdog = ControlsWatchdog(
            timeout_ns=round(ecu.watchdog_timeout * 1e9), fresh_frames=ecu.fresh_frames
        )
        self.safe = safe_controls(ecu.safe_brake)
        self.controls = self.safe
        self._echo_step = lever_echo_step()
        self._last_tick: int | None = None

    @property
    def done(self) -> bool:
        return False

    def take_controls(self, inp: TickInput) -> Controls:
        valid = inp.rx.all_valid(inp.now_ns, CONTROL_MESSAGES)
        new = int(inp.received.get("MACHINE_CONTROLS", 0))
        clean = inp.rx.counter_faults("MACHINE_CONTROLS") == 0
        if self.watchdog.update(inp.now_ns, valid, new, clean):
            # BJM1's levers only while they agree with their echo (no CRC of their own)
            controls, _ = checked_levers(
                controls_from_values(inp.rx.values), inp.rx.values, self._echo_step
            )
            return controls
        return self.safe

    def tick(self, inp: TickInput) -> FrameValues:
        if self._last_tick is not None:
            self.controls = self.take_controls(inp)
            self.inputs.set(self.binding.inputs_of(self.controls))
            self.advance((inp.tick - self._last_tick) * self.period_s)
        else:
            self.watchdog.update(inp.now_ns, False, 0)
        self._last_tick = inp.tick
        return state_to_messages(self.report(), inp.t_s)

    def report(self) -> MachineState:
        state = self.binding.state(self.outputs.get())
        if not self.watchdog.fault_active:
            return state
        lost = Dtc.CONTROLS_LOST.fault(occurrences=min(self.watchdog.occurrences, 126))
        faults: dict[str, list[Fault]] = {k: list(v) for k, v in state.faults.items()}
        faults[WATCHDOG_NODE] = [lost, *faults.get(WATCHDOG_NODE, [])]
        return dataclasses.replace(state, faults=faults)


class FmuOperator(_FmuApp):
    """An operator FMU as the runner's application (:class:`bus.ecu.Application`)."""

    nodes = operator_nodes()

    def __init__(
        self, fmu: Fmu, binding: Binding, tick_period_s: float, *, cycles: int | None = None
    ) -> None:
        super().__init__(fmu, binding, tick_period_s)
        self.receives = machine_state_messages()
        self.cycles = cycles
        self.valid_input = fmu.access([binding.state_valid]) if binding.state_valid else None
        self.state = MachineStateWatch()
        self.controls = Controls()
        self.status = binding.status(self.outputs.get())
        self._done = False

    @property
    def done(self) -> bool:
        return self._done

    def faults(self) -> list[Fault]:
        return self.state.faults()

    def tick(self, inp: TickInput) -> FrameValues:
        valid = inp.rx.all_valid(inp.now_ns, self.receives)
        self.state.update(valid, inp.t_s)
        if valid:
            self.inputs.set(self.binding.inputs_of(state_from_values(inp.rx.values)))
        if self.valid_input is not None:
            self.valid_input.set([valid])
        if self.t_fmu + self.period_s / 2 < inp.t_s:  # ticks skipped: catch up first
            self.advance(inp.t_s - self.t_fmu)
        self.advance(self.period_s)
        values = self.outputs.get()
        self.controls = self.binding.controls(values)
        if not valid and self.valid_input is None:
            self.controls = hold()
        self.status = self.binding.status(values)
        reached = self.cycles is not None and self.status.cycle_count >= self.cycles
        if reached or self.status.phase == "FINISHED":
            self._done = True
        return {
            **controls_to_messages(self.controls),
            **status_to_messages(self.status, self.faults()),
        }


def _start(
    path: str | Path,
    role: str,
    mapping_file: str | Path | None,
    extra: Mapping[str, Any] | None = None,
) -> tuple[Fmu, Binding]:
    fmu = open_fmu(path, instance_name=role)
    try:
        binding = bind(fmu, role, load_mapping(mapping_file))
        for name, value in (extra or {}).items():
            if name in fmu.variables and name not in binding.parameters:
                binding.parameters[name] = value
        fmu.start(binding.parameters)
    except BaseException:
        fmu.close()
        raise
    return fmu, binding


def plant_from_files(
    path: str | Path, mapping_file: str | Path | None, machine: Mapping[str, Any]
) -> FmuPlant:
    """``plant-ecu --fmu PATH --map MAPPING``: checked and started, before any bus."""
    fmu, binding = _start(path, "plant", mapping_file)
    log.info("plant FMU %s: %s", fmu.name, "; ".join(binding.describe()))
    return FmuPlant(fmu, binding, machine, contract.tick_period_s())


def operator_from_files(
    path: str | Path, mapping_file: str | Path | None, *, cycles: int | None = None
) -> FmuOperator:
    """``operator-ecu --fmu PATH [--map MAPPING]``: checked and started, before any bus
    (``cycles`` also sets our operator FMU's ``operator.session.cycles``, as
    ``OperatorApplication`` sets the model's)."""
    extra = {SESSION_CYCLES: cycles} if cycles else {}
    fmu, binding = _start(path, "operator", mapping_file, extra)
    log.info("operator FMU %s: %s", fmu.name, "; ".join(binding.describe()))
    return FmuOperator(fmu, binding, contract.tick_period_s(), cycles=cycles)
