"""The bus-less co-simulation master: both ECU applications in lock-step, their frames
handed over directly (no bus, no runner, no threads) — the studies' fast path.

Per tick k (docs/DESIGN.md, "Time and lock-step"), exactly as the two
:class:`~bus.ecu.EcuRunner` s of a lock-step session do it over a bus::

    plant:    tick(k) with the controls received so far -> state frames due at k, SIM_TICK(k)
    operator: parses them at t = k*T -> tick(k) -> control frames due at k, SIM_TICK_ACK(k)
    plant:    parses those at t = k*T (they count as received for tick k + 1)

The frames are packed and parsed by the same codec (E2E, scaling, quantisation, the DBC's
cycle times), so a co-simulated session gives the same frames, bit for bit, as
:func:`loaderbus.session.run_session` over the in-process virtual bus (the golden test
checks it) — only faster. Every frame reaches the listeners in bus order.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import can
from cantools.database.can import Database

from bus.codec import Packer, Parser, Value
from bus.ecu import TICK_MODULO, Application, RunnerStats, TickInput
from bus.j1939 import NetworkLayer, is_network_frame
from bus.schedule import Schedule
from dbc import contract
from dbc.workplace import Workplace
from loaderbus.session import FrameRecord, SessionResult
from operator_ecu.ecu import OperatorApplication
from plant_ecu.ecu import PlantApplication


class _Side:
    """One application with the codec and schedule its runner would give it."""

    def __init__(self, app: Application, own: str, peer: str, db: Database) -> None:
        self.app = app
        self.own = own
        self.schedule = Schedule(app.nodes, db=db)
        self.packer = Packer(db)
        self.parser = Parser(db, messages=[*app.receives, peer])
        senders = db.get_message_by_name(own).senders
        self.network = NetworkLayer(dict.fromkeys([*app.nodes, *senders]), db=db)
        self.received: Counter[str] = Counter()
        self.stats = RunnerStats()

    def tick(
        self, k: int, t_s: float, t_ns: int, handshake: Mapping[str, Value]
    ) -> list[can.Message]:
        """Run tick ``k``: the frames due at ``k`` (after the address claims at tick 0),
        the BAM packets due, then the handshake frame, as the runner sends them."""
        frames = self.network.claims(t_s) if k == 0 else []
        received = dict(self.received)
        self.received.clear()
        values = self.app.tick(TickInput(k, t_s, t_ns, self.parser, received))
        due = self.schedule.due(k)
        for name in due:
            signals = values.get(name)
            if signals is None:
                raise RuntimeError(f"application gave no values for {name}, due at tick {k}")
            frames += self.network.frames_of(self.packer, name, signals, t_s)
        for name in self.network.dm1_on_change(values, due, t_s):
            frames += self.network.frames_of(self.packer, name, values[name], t_s)
        frames += self.network.due(t_s)
        self.network.expire(t_s)
        frames += self.network.frames_of(self.packer, self.own, handshake, t_s)
        self.stats.ticks += 1
        self.stats.frames_sent += len(frames)
        return frames

    def receive(self, frames: Sequence[can.Message], t_ns: int) -> None:
        for f in frames:
            self.stats.frames_received += 1
            if is_network_frame(f):
                # nothing in a closed session asks for an answer; a BAM is reassembled
                for source, pgn, payload in self.network.on_frame(f, t_ns / 1e9).received:
                    whole = self.network.delivered(source, pgn, payload, t_ns / 1e9)
                    if whole is not None:
                        self._parse(t_ns, whole)
                continue
            self._parse(t_ns, f)

    def _parse(self, t_ns: int, f: can.Message) -> None:
        name = self.parser.update(t_ns, f)
        if name is not None:
            self.received[name] += 1


class CoSimulation:
    """A lock-step session of the plant and operator applications without a bus."""

    def __init__(
        self,
        machine: Mapping[str, Any],
        operator: Mapping[str, Any],
        workplace: Mapping[str, Any],
        *,
        cycles: int,
        db: Database | None = None,
    ) -> None:
        self.db = db or contract.load_database()
        self.period_s = contract.tick_period_s(self.db)
        site = Workplace.from_values(workplace)
        self.plant_app = PlantApplication(machine, site, tick_period_s=self.period_s)
        self.operator_app = OperatorApplication(operator, site, cycles=cycles, db=self.db)
        self.plant = _Side(self.plant_app, contract.SIM_TICK, contract.SIM_TICK_ACK, self.db)
        self.operator = _Side(self.operator_app, contract.SIM_TICK_ACK, contract.SIM_TICK, self.db)
        self.cycles = cycles
        self.tick = 0  # the next tick to run

    @property
    def done(self) -> bool:
        """The operator completed its cycles."""
        return self.operator_app.done

    def step(self) -> tuple[list[can.Message], list[can.Message]]:
        """One tick: the plant's frames and the operator's, each in bus order."""
        k = self.tick
        t_s = self.plant.schedule.tick_time_s(k)
        t_ns = k * self.plant.schedule.tick_period_ns
        number = k % TICK_MODULO
        machine = self.plant.tick(k, t_s, t_ns, {"TickNumber": number, "SimTime": t_s})
        self.operator.receive(machine, t_ns)
        answer = self.operator.tick(k, t_s, t_ns, {"TickNumber": number})
        self.plant.receive(answer, t_ns)
        self.tick += 1
        return machine, answer

    def run(self, max_sim_time_s: float, listeners: Sequence[can.Listener] = ()) -> SessionResult:
        """Tick until the operator is done or ``max_sim_time_s``; the result is shaped as
        :func:`loaderbus.session.run_session`'s (frames with their ticks, status, stats)."""
        max_ticks = math.floor(max_sim_time_s / self.period_s + 1e-9) + 1
        frames: list[FrameRecord] = []
        wall0 = time.perf_counter()
        while self.tick < max_ticks and not self.done:
            k = self.tick
            machine, answer = self.step()
            for msg in (*machine, *answer):
                frames.append(
                    FrameRecord(
                        k, msg.arbitration_id, msg.is_extended_id, bytes(msg.data), msg.timestamp
                    )
                )
                for listener in listeners:
                    listener.on_message_received(msg)
        last = max(self.tick - 1, 0)
        return SessionResult(
            frames=frames,
            status=self.operator_app.status,
            ticks=self.tick,
            sim_time_s=last * self.period_s,
            wall_time_s=time.perf_counter() - wall0,
            plant=self.plant.stats,
            operator=self.operator.stats,
            cycles_target=self.cycles,
        )


def run_cosim(
    machine: Mapping[str, Any],
    operator: Mapping[str, Any],
    workplace: Mapping[str, Any],
    *,
    cycles: int,
    max_sim_time_s: float,
    listeners: Sequence[can.Listener] = (),
) -> SessionResult:
    """:func:`loaderbus.session.run_session` without a bus: the same frames, faster."""
    sim = CoSimulation(machine, operator, workplace, cycles=cycles)
    return sim.run(max_sim_time_s, listeners)
