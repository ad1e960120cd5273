"""Issue 13: after the operator was killed, replaying its last frames in a loop (one full
alive-counter cycle, CRCs good) kept the plant acting without its watchdog tripping. In
lock-step the tick number is the freshness value the counter cannot give: controls count
only for a tick the operator answered (SIM_TICK_ACK of that tick), and a stale ACK no
longer ends the plant's degraded ticking; in real time the ACKs must name one of the
plant's recent ticks. Judged from the bus."""

from __future__ import annotations

import itertools

import can
from helpers.dm1 import BusReader

from bus.codec import Parser
from bus.ecu import REALTIME_ACK_WINDOW_S, EcuRunner, Mode, Role
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.signals import signal_of
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
PERIOD_NS = round(contract.tick_period_s(DB) * 1e9)
OPERATOR_SA = contract.source_address("OPERATOR", DB)
_channels = itertools.count()


def test_a_replayed_loop_of_the_operators_frames_is_not_obeyed() -> None:
    site = Workplace.from_values(workplace.load_values())
    channel = f"replayed-loop-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    plant_bus, operator_bus, attacker, listener = buses
    wall = [0]  # a clock the test moves: one tick period per round

    def clock() -> int:
        return wall[0]

    speed_msg, speed_sig = signal_of("speed_mps")
    parser = Parser(DB, [speed_msg, "DM1_VEHICLE"])
    try:
        plant_app = PlantApplication(load_machine(), site, tick_period_s=PERIOD_NS / 1e9)
        plant = EcuRunner(plant_bus, plant_app, role=Role.MASTER, mode=Mode.LOCKSTEP,
                          clock=clock, db=DB, lockstep_timeout_s=0.1)  # fmt: skip
        operator = EcuRunner(
            operator_bus, OperatorApplication(load_operator(), site, db=DB),
            role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=clock, db=DB,
        )  # fmt: skip
        recorded: list[list[can.Message]] = []
        trace: list[tuple[float, int]] = []  # speed, DM1_VEHICLE SPN per round

        def observe() -> list[can.Message]:
            got = []
            while (msg := listener.recv(0.0)) is not None:
                parser.update(plant.ticks_run * PERIOD_NS, msg)
                got.append(msg)
            dm1 = parser.values("DM1_VEHICLE")
            spn = int(dm1["DTC1_SPN_Low"]) | (int(dm1["DTC1_SPN_High"]) << 16)
            trace.append((float(parser.values(speed_msg)[speed_sig]), spn))
            return got

        for _ in range(500):  # 10 s: filling, then reversing out of the pile
            wall[0] += PERIOD_NS
            plant.step()
            operator.step()
            recorded.append([m for m in observe() if m.arbitration_id & 0xFF == OPERATOR_SA])
        assert trace[-1][1] != int(Dtc.CONTROLS_LOST) and abs(trace[-1][0]) > 0.3  # moving
        loop = [m for tick in recorded[-15:] for m in tick]  # a full counter cycle
        assert loop
        # the operator is killed; an attacker replays its last frames, a tick's worth a round
        replay = itertools.cycle(recorded[-15:])
        start = len(trace)
        for _ in range(300):  # 6 s
            wall[0] += PERIOD_NS
            for m in next(replay):
                attacker.send(m)
            plant.step()
            observe()
        after = trace[start:]
        assert any(spn == int(Dtc.CONTROLS_LOST) for _, spn in after)
        assert max(abs(v) for v, _ in after[-100:]) < 0.05  # stopped, not driven on
        assert plant.stats.ack_timeouts > 0  # it ticked on without an answer, not obeying
    finally:
        for b in buses:
            b.shutdown()


def test_in_real_time_a_replayed_loop_is_caught_by_its_old_tick_numbers() -> None:
    """The same attack on real-time ECUs (a clock the test moves one period a round, so
    that no share of the CPU changes it): the replayed SIM_TICK_ACKs name ticks ever
    further back, and once none of the last REALTIME_ACK_WINDOW_S comes the plant takes no
    controls: CONTROLS_LOST, the machine stopped."""
    site = Workplace.from_values(workplace.load_values())
    channel = f"replayed-loop-rt-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    plant_bus, operator_bus, attacker, listener = buses
    wall = [10**12]

    def clock() -> int:
        return wall[0]

    speed_msg, speed_sig = signal_of("speed_mps")
    parser = Parser(DB, [speed_msg, "DM1_VEHICLE"])
    reader = BusReader(parser, DB)
    try:
        plant_app = PlantApplication(load_machine(), site, tick_period_s=PERIOD_NS / 1e9)
        plant = EcuRunner(
            plant_bus, plant_app, role=Role.MASTER, mode=Mode.REALTIME, clock=clock, db=DB
        )
        operator = EcuRunner(
            operator_bus, OperatorApplication(load_operator(), site, db=DB),
            role=Role.FOLLOWER, mode=Mode.REALTIME, clock=clock, db=DB,
        )  # fmt: skip
        recorded: list[list[can.Message]] = []
        trace: list[tuple[float, set[int]]] = []

        def observe() -> list[can.Message]:
            got = []
            while (msg := listener.recv(0.0)) is not None:
                reader.update(wall[0], msg)
                got.append(msg)
            spns = {f.spn for f in reader.faults("DM1_VEHICLE")}
            trace.append((float(parser.values(speed_msg)[speed_sig]), spns))
            return got

        for _ in range(500):  # 10 s
            wall[0] += PERIOD_NS
            plant.step()
            operator.step()
            recorded.append([m for m in observe() if m.arbitration_id & 0xFF == OPERATOR_SA])
        lost = int(Dtc.CONTROLS_LOST)
        assert lost not in trace[-1][1] and abs(trace[-1][0]) > 0.3  # moving, obeying
        replay = itertools.cycle(recorded[-15:])
        start = len(trace)
        for _ in range(300):  # 6 s of the loop
            wall[0] += PERIOD_NS
            for m in next(replay):
                attacker.send(m)
            plant.step()
            observe()
        after = trace[start:]
        first = next(i for i, (_, spns) in enumerate(after) if lost in spns)
        window = round(REALTIME_ACK_WINDOW_S * 1e9 / PERIOD_NS)
        assert first <= window + 15 + 10  # the loop's newest ACK, the window, the watchdog
        assert max(abs(v) for v, _ in after[-100:]) < 0.05  # stopped, not driven on
        assert plant.stats.stale_acks > 0
    finally:
        for b in buses:
            b.shutdown()
