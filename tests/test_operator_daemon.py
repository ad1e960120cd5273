"""The operator ECU application: stepping on valid state, safe behaviour when it is lost."""

from __future__ import annotations

from typing import Any

from bus import transports
from bus.codec import Packer, Parser
from bus.ecu import TickInput
from bus.schedule import Schedule
from dbc import contract
from dbc.diagnostics import Dtc, dm1_faults
from dbc.signals import machine_nodes, state_to_messages
from dbc.vectors import MachineState
from dbc.workplace import load_workplace
from operator_ecu.ecu import OperatorApplication, machine_state_messages
from operator_ecu.model import OperatorModel
from operator_ecu.params import load_operator

T_S = contract.tick_period_s()
T_NS = round(T_S * 1e9)
MACHINE_NODES = machine_nodes()


class SpyModel(OperatorModel):
    """The real model, recording what it was given."""

    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        self.given: list[MachineState | None] = []

    def step(self, t_s: float, seen: MachineState | None) -> Any:
        self.given.append(seen)
        return super().step(t_s, seen)


def make_app(cycles: int | None = None) -> tuple[OperatorApplication, SpyModel]:
    params, site = load_operator(), load_workplace()
    model = SpyModel(params, site)
    return OperatorApplication(params, site, cycles=cycles, model=model), model


def start_state() -> MachineState:
    site = load_workplace()
    return MachineState(
        x_m=site.start_x,
        z_m=site.a,
        theta_deg=site.start_theta,
        engine_speed_rpm=800.0,
        bucket_payload_kg=5000.0,
        bucket_height_m=0.5,
    )


def run_operator(
    app: OperatorApplication, ticks: int, sending: Any, corrupt: Any = lambda k: False
) -> list[dict[str, Any]]:
    packer = Packer()
    parser = Parser(messages=[*app.receives, contract.SIM_TICK])
    sched = Schedule(MACHINE_NODES)
    state = start_state()
    outputs = []
    for k in range(ticks):
        got: dict[str, int] = {}
        if sending(k):  # the plant's frames of tick k precede SIM_TICK(k)
            values = state_to_messages(state, k * T_S)
            for name in sched.due(k):
                msg = packer.pack(name, values[name])
                if corrupt(k) and packer.codec(name).protected:
                    msg.data[0] ^= 0x55
                if parser.update(k * T_NS, msg) is not None:
                    got[name] = got.get(name, 0) + 1
        outputs.append(app.tick(TickInput(k, k * T_S, k * T_NS, parser, got)))
    return outputs


def test_reads_every_machine_state_message_of_the_dbc() -> None:
    names = set(machine_state_messages())
    assert {"EEC1", "VEHICLE_POSE", "IMPLEMENT_STATE", "PAYLOAD", "ETC2", "CCVS1"} <= names
    assert not names & {"MACHINE_CONTROLS", "SIM_TICK", "OPERATOR_STATUS"}


def test_valid_state_is_seen_and_no_fault_reported() -> None:
    app, model = make_app()
    outputs = run_operator(app, 20, sending=lambda k: True)
    assert all(s is not None for s in model.given)
    assert model.given[-1] is not None and model.given[-1].z_m == load_workplace().a
    assert all(dm1_faults(o["DM1_OPERATOR"]) == [] for o in outputs)
    assert {"MACHINE_CONTROLS", "BJM1", "OPERATOR_STATUS", "DM1_OPERATOR"} <= set(outputs[0])


def test_lost_state_commands_neutral_brakes_and_reports_dm1() -> None:
    stop = 30
    app, model = make_app()
    outputs = run_operator(app, 60, sending=lambda k: k < stop)
    lost_at = next(k for k, s in enumerate(model.given) if s is None)
    # the 20 ms state messages go stale 10 cycles after their last frame, not before
    assert lost_at == stop - 1 + 10 + 1
    assert all(s is None for s in model.given[lost_at:])
    for out in outputs[lost_at:]:
        assert [f.spn for f in dm1_faults(out["DM1_OPERATOR"])] == [int(Dtc.MACHINE_STATE_LOST)]
        mc = out["MACHINE_CONTROLS"]
        assert mc["Direction"] == "NEUTRAL"
        assert mc["ThrottleRequest"] == 0.0
        assert mc["ServiceBrake"] > 0.0
    assert all(dm1_faults(o["DM1_OPERATOR"]) == [] for o in outputs[:lost_at])
    assert app.status.phase == "WAITING_FOR_MACHINE"


def test_a_machine_that_comes_late_is_waited_for_without_a_fault() -> None:
    """No MACHINE_STATE_LOST before a state ever arrived: the operator holds the machine
    and says WAITING_FOR_MACHINE; the fault is for a state that went missing."""
    late, gone = 40, 80
    app, model = make_app()
    outputs = run_operator(app, 120, sending=lambda k: late <= k < gone)
    first = next(k for k, s in enumerate(model.given) if s is not None)
    assert first >= late
    for out in outputs[:first]:
        assert dm1_faults(out["DM1_OPERATOR"]) == []
        assert out["OPERATOR_STATUS"]["Phase"] == "WAITING_FOR_MACHINE"
        assert out["MACHINE_CONTROLS"]["Direction"] == "NEUTRAL"
        assert out["MACHINE_CONTROLS"]["ServiceBrake"] > 0.0
    # ... and once it was there, its loss is reported, once
    lost_at = next(k for k in range(first, 120) if model.given[k] is None)
    assert lost_at > gone
    for out in outputs[lost_at:]:
        assert [f.spn for f in dm1_faults(out["DM1_OPERATOR"])] == [int(Dtc.MACHINE_STATE_LOST)]
    assert app.state.occurrences == 1


def test_corrupted_state_counts_as_lost_and_recovery_clears_the_fault() -> None:
    bad = range(10, 20)
    app, model = make_app()
    outputs = run_operator(app, 60, sending=lambda k: True, corrupt=lambda k: k in bad)
    lost = [k for k, s in enumerate(model.given) if s is None]
    assert lost, "corrupted frames must make the state invalid"
    assert lost[0] > bad.start and lost[-1] < 60
    assert model.given[-1] is not None
    assert dm1_faults(outputs[-1]["DM1_OPERATOR"]) == []
    assert app.state.occurrences == 1


def test_cycles_option_sets_the_model_session_length() -> None:
    import copy

    params, site = load_operator(), load_workplace()
    before = copy.deepcopy(params)
    app = OperatorApplication(params, site, cycles=7)
    assert app.model.params["session"]["cycles"] == 7
    assert params == before  # the caller's values are not modified


def test_operator_daemon_waits_without_state_and_sigterm_exits_0(hub: Any, tmp_path: Any) -> None:
    """Real time with no plant on the bus: it waits for the machine without a fault
    (WAITING_FOR_MACHINE, DM1_OPERATOR empty); SIGTERM stops it with exit 0."""
    import signal
    import subprocess
    import sys

    import can
    from helpers.processes import python_env, stop_process

    from dbc.signals import dm1_faults

    ready = tmp_path / "op.ready"
    watch = transports.open_bus(hub.spec)
    with open(tmp_path / "operator.log", "w") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "loaderbus.operator_cli",
                *("-i", "remote", "-c", hub.channel, "--ready-file", str(ready)),
            ],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=python_env(),
            start_new_session=True,
        )
        try:
            db = contract.load_database()
            names = ("DM1_OPERATOR", "OPERATOR_STATUS")
            wanted = {db.get_message_by_name(n).frame_id: n for n in names}
            seen: dict[str, list[can.Message]] = {n: [] for n in wanted.values()}
            while len(seen["DM1_OPERATOR"]) < 2:  # DM1_OPERATOR is sent once per second
                msg = watch.recv(timeout=30.0)
                assert msg is not None, "operator-ecu sent nothing"
                if msg.arbitration_id in wanted:
                    seen[wanted[msg.arbitration_id]].append(msg)
            assert ready.exists()
            for dm1 in seen["DM1_OPERATOR"]:
                values = db.decode_message(dm1.arbitration_id, dm1.data, decode_choices=False)
                assert dm1_faults(values) == []
            assert seen["OPERATOR_STATUS"]
            for st in seen["OPERATOR_STATUS"]:
                phase = db.decode_message(st.arbitration_id, st.data)["Phase"]
                assert str(phase) == "WAITING_FOR_MACHINE"
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
        finally:
            stop_process(proc)
            transports.close_bus(watch)
