"""The plant ECU application: the wheel loader model behind the DBC's machine-side nodes.

Per runner tick k (see :mod:`bus.ecu`): take the controls the operator side sent for the
previous tick (only from valid MACHINE_CONTROLS + BJM1), advance the model one tick
period with ``WheelLoader.step(controls, T)`` (none at k = 0), and report the state at
``k * T`` as ENGINE, TRANSMISSION, IMPLEMENT and VEHICLE frames.

Watchdog (:class:`ControlsWatchdog`, parameters in ``machine.toml`` section ``[ecu]``):
controls are *good* at a tick when a new MACHINE_CONTROLS frame was accepted since the
previous tick, both MACHINE_CONTROLS and BJM1 are valid (CRC, alive counter, not stale)
and, in lock-step, the operator answered the previous tick (its SIM_TICK_ACK: frames an
impostor replays in a loop keep CRCs and counters good, not tick numbers). When no good
controls arrived for longer than ``ecu.watchdog_timeout`` the machine goes to its safe
state (throttle to idle, neutral, service brakes at ``ecu.safe_brake``, steering, lift
and tilt levers neutral so the hydraulics hold) and reports ``Dtc.CONTROLS_LOST`` in
DM1_VEHICLE. It leaves the safe state only on fresh controls: ``ecu.fresh_frames`` new
MACHINE_CONTROLS frames accepted with a good CRC and an advancing alive counter (no
outstanding counter fault in the parser) while both messages stay valid. Before the
first controls ever arrive the machine holds the same safe controls without a fault, and
takes the first good controls at once.

BJM1 has no CRC: its levers are obeyed only while they agree with their echo in the
E2E-protected MACHINE_CONTROLS (:func:`dbc.signals.checked_levers`); otherwise both
levers are neutral (the hydraulics hold), and after ``ecu.lever_check_ticks`` such ticks in a row
``Dtc.BJM1_IMPLAUSIBLE`` is reported in DM1_IMPLEMENT (an impostor's BJM1 lowers no
bucket).

Remaining-bus simulation (``external``, ``plant-ecu --without NODE``): the plant stops
being the named machine-side nodes: it sends none of their frames (nor claims their
addresses) and receives theirs from the bus instead, from the real ECU or firmware there.
What a node sends reaches the plant's model where that node is a controller with all its
inputs on the bus: an external TRANSMISSION's ETC2 ``TransmissionSelectedGear`` (signed:
reverse < 0 < forward) is the gear the gearbox shifts to, in place of the built-in shift
logic. ENGINE, IMPLEMENT and VEHICLE report measurements of the machine the plant still
simulates (a real node reads them from its sensors), so their frames go to the operator
side and nothing from them enters the physics. When an external node's cyclic messages
are not all valid for ``ecu.watchdog_timeout``, ``Dtc.EXTERNAL_NODE_LOST`` is reported (in
DM1_VEHICLE, when VEHICLE is still the plant's) and a lost transmission controller leaves
the gearbox in neutral. The plant's own codes of an external node's DM1 are not sent:
that node reports its own diagnostics.

One controller: when MACHINE_CONTROLS arrives twice with one alive counter and different
data, the machine is in its safe state at once and for one ``ecu.watchdog_timeout``
after; when the counter then goes on (a second sender following it: an impostor, a
second operator) ``Dtc.SECOND_CONTROLLER`` is reported meanwhile; the same counter a
third time is a stuck counter, which the counter check rejects (``CONTROLS_LOST``).

A controller whose node claims its address again unasked has restarted (J1939-81,
:mod:`bus.j1939`): the machine is held in its safe state for one ``ecu.watchdog_timeout``
at once, so nothing from before the restart carries over, and ``Dtc.OPERATOR_RESTARTED``
is reported meanwhile.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
from collections.abc import Mapping, Sequence
from typing import Any

from bus.ecu import FrameValues, TickInput
from dbc import contract
from dbc.diagnostics import Dtc, Fault, HeldFault, dm1_message_of
from dbc.signals import (
    CONTROL_MESSAGES,
    checked_levers,
    controls_from_values,
    lever_echo_step,
    machine_nodes,
    state_to_messages,
)
from dbc.vectors import Controls, MachineState
from dbc.workplace import Workplace
from plant_ecu.loader import WheelLoader
from plant_ecu.params import machine_params

log = logging.getLogger(__name__)

#: The node whose DM1 carries the watchdog's fault.
WATCHDOG_NODE = Dtc.CONTROLS_LOST.node


class WatchdogState(enum.Enum):
    WAITING = "waiting"  # no controls yet since the start: safe controls, no fault
    ACTIVE = "active"  # controls are used
    SAFE = "safe"  # controls were lost: safe state, CONTROLS_LOST active


class ControlsWatchdog:
    """Decides per tick whether the received controls may be used (no physics inside).

    ``timeout_ns``: longest time without good controls before the safe state;
    ``fresh_frames``: new valid frames needed to leave it. Time is passed in.
    """

    def __init__(self, timeout_ns: int, fresh_frames: int) -> None:
        if timeout_ns <= 0 or fresh_frames < 1:
            raise ValueError("watchdog: timeout must be > 0 and fresh_frames >= 1")
        self.timeout_ns = timeout_ns
        self.fresh_frames = fresh_frames
        self.state = WatchdogState.WAITING
        self.occurrences = 0
        self._last_good_ns: int | None = None
        self._start_ns: int | None = None
        self._fresh = 0

    def update(self, now_ns: int, valid: bool, new_frames: int, clean: bool = True) -> bool:
        """Feed one tick; True when the controls may be used at this tick.

        ``valid``: the control messages are valid now; ``new_frames``: new MACHINE_CONTROLS
        frames accepted since the previous tick; ``clean``: no outstanding alive-counter or
        CRC fault (only clean frames count as fresh for leaving the safe state).
        """
        if self._start_ns is None:
            self._start_ns = now_ns
        good = valid and new_frames > 0
        if good:
            self._last_good_ns = now_ns
        since = self._last_good_ns if self._last_good_ns is not None else self._start_ns
        if self.state is WatchdogState.SAFE:
            self._fresh = self._fresh + new_frames if valid and clean else 0
            if self._fresh >= self.fresh_frames:
                log.warning("fresh valid controls (%d frames): leaving the safe state", self._fresh)
                self.state = WatchdogState.ACTIVE
                self._fresh = 0
        elif self.state is WatchdogState.WAITING and good:
            log.info("first valid controls")
            self.state = WatchdogState.ACTIVE
        if self.state is not WatchdogState.SAFE and not good and now_ns - since > self.timeout_ns:
            log.warning(
                "no valid controls for %.3f s: safe state, CONTROLS_LOST", (now_ns - since) / 1e9
            )
            self.state = WatchdogState.SAFE
            self.occurrences += 1
            self._fresh = 0
        return self.state is WatchdogState.ACTIVE

    @property
    def fault_active(self) -> bool:
        return self.state is WatchdogState.SAFE


def safe_controls(brake: float) -> Controls:
    """The watchdog's safe state: idle, neutral, brakes applied, every lever neutral."""
    return Controls(
        throttle=0.0,
        brake=brake,
        steering=0.0,
        direction=0,
        gear_request=0,
        kickdown=False,
        lift=0.0,
        tilt=0.0,
    )


class ExternalNodes:
    """The machine-side nodes a remaining-bus simulation takes from the bus: which
    messages to receive, whether each node is present, and the gear an external
    transmission controller selected (no physics inside; time is passed in)."""

    def __init__(self, nodes: Sequence[str], timeout_ns: int) -> None:
        known = machine_nodes()
        unknown = [n for n in nodes if n not in known]
        if unknown:
            raise ValueError(
                f"--without {', '.join(unknown)}: not a machine-side node "
                f"(one of {', '.join(known)})"
            )
        self.nodes = tuple(n for n in known if n in nodes)
        #: every cyclic message of the external nodes (the plant's parser tracks them; not
        #: their SecOC authenticators, which bus.secoc takes before the parser)
        sent = [m for m in contract.messages_sent_by(*self.nodes) if contract.is_cyclic(m)]
        self.messages = tuple(m.name for m in sent)
        #: the cyclic ones that tell a node is there (its DM1 comes only with faults too)
        self._cyclic = {
            n: [m.name for m in sent if n in m.senders and m.name != dm1_message_of(n)]
            for n in self.nodes
        }
        self.timeout_ns = timeout_ns
        self._last_ok: dict[str, int] = {}
        self._start_ns: int | None = None
        self.lost = HeldFault(Dtc.EXTERNAL_NODE_LOST, 0)
        self.selection: tuple[int, int] | None = None  # the TCU's (direction, gear)

    def present(self, node: str, now_ns: int) -> bool:
        """Whether ``node``'s cyclic messages were all valid within the timeout."""
        last = self._last_ok.get(node, self._start_ns)
        return last is not None and now_ns - last <= self.timeout_ns

    def update(self, rx: Any, now_ns: int) -> tuple[int, int] | None:
        """Feed one tick (``rx``: the runner's parser); the gear selection the gearbox
        follows: the external TCU's, neutral once it is lost, None when TRANSMISSION is
        the plant's own."""
        if self._start_ns is None:
            self._start_ns = now_ns
        lost = []
        for node, names in self._cyclic.items():
            if rx.all_valid(now_ns, names):
                self._last_ok[node] = now_ns
            if not self.present(node, now_ns):
                lost.append(node)
        if lost and not self.lost.active:
            log.warning("external node(s) %s silent on the bus", ", ".join(lost))
        self.lost.update(now_ns, bool(lost))
        if "TRANSMISSION" not in self.nodes:
            return None
        if "TRANSMISSION" in lost:
            self.selection = (0, 0)
        elif rx.valid("ETC2", now_ns):
            selected = rx.values("ETC2")["TransmissionSelectedGear"]
            g = int(selected) if rx.available("ETC2", "TransmissionSelectedGear") else 0
            self.selection = (1 if g > 0 else -1 if g < 0 else 0, abs(g))
        return self.selection if self.selection is not None else (0, 0)


class PlantApplication:
    """The plant as a runner application (:class:`bus.ecu.Application`).

    ``machine`` is plain values (:func:`plant_ecu.params.load_machine`, a session's or a
    log's configuration), checked and typed here once. ``external``: machine-side nodes
    taken from the bus instead of simulated (see the module doc)."""

    def __init__(
        self,
        machine: Mapping[str, Any],
        workplace: Workplace,
        *,
        tick_period_s: float,
        loader: WheelLoader | None = None,
        external: Sequence[str] = (),
    ) -> None:
        params = machine_params(machine)
        ecu = params.ecu
        self.external = ExternalNodes(external, round(ecu.watchdog_timeout * 1e9))
        #: The DBC nodes the plant ECU transmits as (SIMULATOR's SIM_TICK is the runner's).
        self.nodes = tuple(n for n in machine_nodes() if n not in self.external.nodes)
        self.receives = (*CONTROL_MESSAGES, *self.external.messages)
        self._own_messages = frozenset(m.name for m in contract.messages_sent_by(*self.nodes))
        self._setup(params, workplace, tick_period_s, loader)

    def _setup(
        self,
        params: Any,
        workplace: Workplace,
        tick_period_s: float,
        loader: WheelLoader | None,
    ) -> None:
        ecu = params.ecu

        self.tick_period_s = tick_period_s
        self.loader = loader if loader is not None else WheelLoader(params, workplace)
        self.watchdog = ControlsWatchdog(
            timeout_ns=round(ecu.watchdog_timeout * 1e9), fresh_frames=ecu.fresh_frames
        )
        self.safe = safe_controls(ecu.safe_brake)
        self.controls = self.safe
        self._last_tick: int | None = None
        self._hold_ns = round(ecu.watchdog_timeout * 1e9)
        self._second_until: int | None = None  # no controls are good before this
        self._double_seen: int | None = None
        self._second_seen: int | None = None
        #: two senders of MACHINE_CONTROLS, reported a watchdog timeout after the last sign
        self.second_controller = HeldFault(Dtc.SECOND_CONTROLLER, self._hold_ns)
        #: frames from the machine's addresses by another sender, reported a timeout after
        self.foreign = HeldFault(Dtc.FOREIGN_SENDER_MACHINE, self._hold_ns)
        self._echo_step = lever_echo_step()
        self._lever_check_ticks = ecu.lever_check_ticks
        self._implausible_run = 0  # ticks in a row of BJM1 disagreeing with its echo
        self.implausible_levers = HeldFault(Dtc.BJM1_IMPLAUSIBLE, self._hold_ns)
        #: the controller's node claimed its address again (restarted): not obeyed for a
        #: watchdog timeout after, reported meanwhile
        self.operator_restarted = HeldFault(Dtc.OPERATOR_RESTARTED, self._hold_ns)
        db = contract.load_database()
        self._controller_sources = frozenset(
            contract.source_address(n, db)
            for name in CONTROL_MESSAGES
            for n in db.get_message_by_name(name).senders
        )

    @property
    def done(self) -> bool:
        return False

    def take_controls(self, inp: TickInput) -> Controls:
        """The controls to apply from this tick on (the watchdog decides)."""
        # fresh only for a tick the operator answered (lock-step: frames replayed in a
        # loop keep their CRCs and counters good, not their tick numbers)
        valid = inp.answered and inp.rx.all_valid(inp.now_ns, CONTROL_MESSAGES)
        # one counter with two payloads: a second sender or a stuck counter; either way
        # no controls are good for a watchdog timeout, from this tick on
        double = inp.rx.double_counter_ns("MACHINE_CONTROLS")
        if double is not None and double != self._double_seen:
            self._double_seen = double
            self._second_until = double + self._hold_ns
        # the counter went on after it: two senders (a stuck counter is CONTROLS_LOST)
        seen = inp.rx.second_sender_ns("MACHINE_CONTROLS")
        second = seen is not None and seen != self._second_seen
        if second:
            if not self.second_controller.active:
                log.warning("two senders of MACHINE_CONTROLS: obeying neither (safe state)")
            self._second_seen = seen
        self.second_controller.update(inp.now_ns, second)
        held = self._second_until is not None and inp.now_ns < self._second_until
        if held:
            valid = False
        new = int(inp.received.get("MACHINE_CONTROLS", 0))
        clean = inp.rx.counter_faults("MACHINE_CONTROLS") == 0
        obeyed = self.watchdog.update(inp.now_ns, valid, new, clean)
        if held or self.operator_restarted.active:
            return self.safe  # nothing from before the controller's restart carries over
        if obeyed:
            return self._check_levers(inp, controls_from_values(inp.rx.values))
        return self.safe

    def _check_levers(self, inp: TickInput, controls: Controls) -> Controls:
        """BJM1's levers if they agree with their echo, else neutral levers."""
        checked, plausible = checked_levers(controls, inp.rx.values, self._echo_step)
        self._implausible_run = 0 if plausible else self._implausible_run + 1
        if self._implausible_run == self._lever_check_ticks:
            log.warning("BJM1 disagrees with its echo in MACHINE_CONTROLS: levers held")
        self.implausible_levers.update(inp.now_ns, self._implausible_run >= self._lever_check_ticks)
        return checked

    @property
    def second_controllers(self) -> int:
        """Episodes of two senders of MACHINE_CONTROLS."""
        return self.second_controller.episodes

    @property
    def foreign_senders(self) -> int:
        """Episodes of another sender using one of the machine's source addresses."""
        return self.foreign.episodes

    def tick(self, inp: TickInput) -> FrameValues:
        self.foreign.update(inp.now_ns, inp.foreign > 0)
        restarted = self._controller_sources.intersection(inp.restarted)
        if restarted and not self.operator_restarted.active:
            log.warning("the operator's node restarted (a new address claim): safe state")
        self.operator_restarted.update(inp.now_ns, bool(restarted))
        if self.external.nodes:
            self.loader.select_gear(self.external.update(inp.rx, inp.now_ns))
        if self._last_tick is not None:
            self.controls = self.take_controls(inp)
            for _ in range(inp.tick - self._last_tick):
                self.loader.step(self.controls, self.tick_period_s)
        else:
            self.watchdog.update(inp.now_ns, False, 0)
        self._last_tick = inp.tick
        out = state_to_messages(self.report(), inp.t_s)
        if self.external.nodes:
            return {k: v for k, v in out.items() if k in self._own_messages}
        return out

    def report(self) -> MachineState:
        """The model's state with the watchdog's fault added to DM1_VEHICLE."""
        state = self.loader.state()
        ours = []
        levers = self.implausible_levers.fault()
        if (foreign := self.foreign.fault()) is not None:
            ours.append(foreign)
        if (lost := self.external.lost.fault()) is not None:
            ours.append(lost)
        if (restarted := self.operator_restarted.fault()) is not None:
            ours.append(restarted)
        if (second := self.second_controller.fault()) is not None:
            ours.append(second)
        if self.watchdog.fault_active:
            ours.append(Dtc.CONTROLS_LOST.fault(occurrences=min(self.watchdog.occurrences, 126)))
        if not ours and levers is None:
            return state
        faults: dict[str, list[Fault]] = {k: list(v) for k, v in state.faults.items()}
        if ours:
            faults[WATCHDOG_NODE] = [*ours, *faults.get(WATCHDOG_NODE, [])]
        if levers is not None:
            node = Dtc.BJM1_IMPLAUSIBLE.node
            faults[node] = [levers, *faults.get(node, [])]
        return dataclasses.replace(state, faults=faults)
