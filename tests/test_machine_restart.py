"""A machine restarted under the operator is never driven on in the interrupted phase.

Issue 13's runaway: a plant restarted mid-session in lock-step starts its ticks at 0
again, the operator's clock ran back, its levers froze and the machine reversed at full
throttle past x = 500 m. Judged from the bus frames: the operator holds neutral and the
brakes, reports MACHINE_RESTARTED in DM1, then completes a cycle on the new machine.
"""

from __future__ import annotations

import itertools

import can
from helpers.dm1 import BusReader

from bus import e2e
from bus.codec import Packer, Parser
from bus.ecu import EcuRunner, Mode, Role
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.signals import signal_of
from dbc.vectors import MachineState
from dbc.workplace import Workplace
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
_channels = itertools.count()


def _plant(bus: can.BusABC, site: Workplace) -> EcuRunner:
    app = PlantApplication(load_machine(), site, tick_period_s=contract.tick_period_s(DB))
    return EcuRunner(bus, app, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB)


def test_a_plant_restarted_in_lockstep_does_not_run_the_machine_away() -> None:
    site = Workplace.from_values(workplace.load_values())
    channel = f"restart-{next(_channels)}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    operator_bus = can.Bus(interface="virtual", channel=channel)
    observer = can.Bus(interface="virtual", channel=channel)
    second_bus = None
    x_msg, x_sig = signal_of("x_m")
    parser = Parser(DB, [x_msg, "MACHINE_CONTROLS", "DM1_OPERATOR", "OPERATOR_STATUS"])
    seen: list[tuple[int, float, float, float, int, int]] = []  # n, x, throttle, brake, spn, cyc
    try:
        plant = _plant(plant_bus, site)
        app = OperatorApplication(load_operator(), site, cycles=1, db=DB)
        operator = EcuRunner(
            operator_bus, app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
        )
        n = 0  # frames observed, as the observer's own clock

        def observe() -> None:
            nonlocal n
            while (msg := observer.recv(0.0)) is not None:
                n += 1
                parser.update(n * 1_000_000, msg)  # 1 ms per frame: nothing goes stale
                v = parser.values
                dm1 = v("DM1_OPERATOR")
                spn = int(dm1["DTC1_SPN_Low"]) | (int(dm1["DTC1_SPN_High"]) << 16)
                mc = v("MACHINE_CONTROLS")
                seen.append(
                    (
                        n,
                        float(v(x_msg)[x_sig]),
                        float(mc["ThrottleRequest"]),
                        float(mc["ServiceBrake"]),
                        spn,
                        int(v("OPERATOR_STATUS")["CycleCount"]),
                    )
                )

        def run(runner: EcuRunner, ticks: int) -> None:
            for _ in range(ticks):
                progressed = runner.step()
                progressed = operator.step() or progressed
                observe()
                assert progressed, "lock-step stalled"
                if app.done:
                    return

        run(plant, 700)  # 14 s in: on the way to the receiver
        assert app.status.cycle_count == 0 and app.restarts == 0
        restart_at = len(seen)
        plant_bus.shutdown()
        second_bus = can.Bus(interface="virtual", channel=channel)
        run(_plant(second_bus, site), 6000)  # a fresh plant: ticks from 0, at the start pose
        assert app.restarts == 1
        after = seen[restart_at:]
        held = [s for s in after if s[4] == int(Dtc.MACHINE_RESTARTED)]
        assert held, "MACHINE_RESTARTED never reported in DM1_OPERATOR"
        # while it is reported the operator holds: no throttle, full brake
        hold = [s for s in after[: after.index(held[0]) + 30] if s[4] == int(Dtc.MACHINE_RESTARTED)]
        assert all(s[2] == 0.0 and s[3] == 100.0 for s in hold[5:]), hold[:10]
        assert after[-1][4] != int(Dtc.MACHINE_RESTARTED)  # and it clears
        # the machine stays on the site (the runaway passed x = 500 m) and a cycle is done
        assert max(abs(s[1]) for s in after) < 40.0
        assert app.done and after[-1][5] >= 1
    finally:
        for b in (plant_bus, operator_bus, observer, second_bus):
            if b is not None:
                b.shutdown()


def test_a_pose_that_jumps_further_than_the_machine_can_move_is_a_restart() -> None:
    site = Workplace.from_values(workplace.load_values())
    app = OperatorApplication(load_operator(), site, db=DB)
    sup = app.supervision
    assert app._restarted(0.00, MachineState(x_m=10.0, z_m=2.0)) is None
    # 40 km/h for one tick is nothing unusual
    assert app._restarted(0.02, MachineState(x_m=10.22, z_m=2.0)) is None
    # 8 m in one tick (a real-time plant back at its start pose) is not this machine
    why = app._restarted(0.04, MachineState(x_m=2.22, z_m=2.0))
    assert why is not None and "jumped 8.0 m" in why
    # after a long gap the allowance grows with the time passed
    far = sup.max_speed * 10.0 + sup.position_margin - 1.0
    assert app._restarted(10.04, MachineState(x_m=2.22 + far, z_m=2.0)) is None
    # time running back is a restart whatever the pose
    assert "ran back" in (app._restarted(5.0, MachineState(x_m=2.22 + far, z_m=2.0)) or "")


def test_a_forged_sim_tick_ahead_is_refused_and_lockstep_goes_on() -> None:
    """Issue 13: one forged SIM_TICK with a future tick number froze the operator for up
    to 93 h of simulated time. Lock-step ticks advance by one; the forged one is refused."""
    site = Workplace.from_values(workplace.load_values())
    channel = f"forged-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, operator_bus, impostor = buses
    try:
        plant = _plant(plant_bus, site)
        app = OperatorApplication(load_operator(), site, db=DB)
        operator = EcuRunner(
            operator_bus, app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
        )
        forger = Packer(DB)

        def run(ticks: int) -> None:
            for _ in range(ticks):
                progressed = plant.step()
                assert operator.step() or progressed, "lock-step stalled"

        run(100)
        k = operator.last_tick
        assert k is not None
        forged = forger.pack(contract.SIM_TICK, {"TickNumber": k + 1000, "SimTime": 0.0})
        impostor.send(forged)
        run(100)
        assert operator.stats.ticks_refused == 1
        assert operator.last_tick == plant.last_tick  # still in step, one tick at a time
        assert app.restarts == 0 and app.status.phase != "WAITING_FOR_MACHINE"
    finally:
        for b in buses:
            b.shutdown()


def test_a_second_controller_following_the_counter_is_obeyed_by_neither() -> None:
    """Issue 13: an impostor MACHINE_CONTROLS sender that follows the alive counter was
    obeyed. One counter value with two payloads is two senders: the plant obeys neither
    (safe state) and reports SECOND_CONTROLLER, judged from the bus."""
    site = Workplace.from_values(workplace.load_values())
    channel = f"impostor-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    plant_bus, operator_bus, impostor, observer = buses
    mc = DB.get_message_by_name("MACHINE_CONTROLS")
    data_id = contract.e2e_data_id(mc)
    assert data_id is not None
    speed_msg, speed_sig = signal_of("speed_mps")
    parser = Parser(DB, [speed_msg, "DM1_VEHICLE"])
    reader = BusReader(parser, DB)  # two faults at once make DM1 a BAM
    forged = Packer(DB).pack(
        "MACHINE_CONTROLS",
        {"Direction": "FORWARD", "KickDown": "OFF", "ThrottleRequest": 100.0,
         "ServiceBrake": 0.0, "SteeringLever": 0.0, "GearRequest": "GEAR_2",
         "LiftLeverEcho": 0.0, "TiltLeverEcho": 0.0},
    )  # fmt: skip
    try:
        plant = _plant(plant_bus, site)
        app = OperatorApplication(load_operator(), site, db=DB)
        operator = EcuRunner(
            operator_bus, app, role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB
        )
        trace: list[tuple[int, float, set[int]]] = []  # tick, speed, DM1_VEHICLE SPNs

        def run(ticks: int, forge: bool) -> None:
            for _ in range(ticks):
                plant.step()
                operator.step()
                forged_now = False
                while (msg := observer.recv(0.0)) is not None:
                    k = plant.ticks_run
                    reader.update(k * 20_000_000, msg)
                    if forge and not forged_now and msg.arbitration_id == mc.frame_id:
                        forged_now = True  # once a tick, after the operator's frame
                        # the operator's next counter, sent before the operator sends it
                        data = bytearray(forged.data)
                        e2e.protect(data_id, data, e2e.next_counter(e2e.read_counter(msg.data)))
                        impostor.send(can.Message(arbitration_id=mc.frame_id, data=data))
                spns = {f.spn for f in reader.faults("DM1_VEHICLE")}
                trace.append((plant.ticks_run, float(parser.values(speed_msg)[speed_sig]), spns))

        run(400, forge=False)  # 8 s: digging, then leaving the bank
        start = len(trace)
        run(300, forge=True)  # 6 s of an impostor demanding full throttle forward
        forged_part = trace[start:]
        assert any(int(Dtc.SECOND_CONTROLLER) in spns for _, _, spns in forged_part)
        # the machine is in its safe state, not driven forward at full throttle
        assert max(v for _, v, _ in forged_part[150:]) < 0.3
        run(500, forge=False)  # the impostor is gone: the operator's controls again
        assert int(Dtc.SECOND_CONTROLLER) not in trace[-1][2]
        assert plant.app.second_controllers == 1  # type: ignore[attr-defined]
    finally:
        for b in buses:
            b.shutdown()
