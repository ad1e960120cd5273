"""The in-process loading session: lock-step over a virtual bus, deterministic."""

from __future__ import annotations

from typing import Any

import can

from dbc import contract
from dbc.workplace import load_values
from loaderbus.session import FrameRecord, run_session
from operator_ecu.params import load_operator
from plant_ecu.params import load_machine

DB = contract.load_database()
SIM_S = 12.0


class Collect(can.Listener):
    def __init__(self) -> None:
        self.messages: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.messages.append(msg)


def _session(**kw: Any) -> Any:
    return run_session(
        load_machine(), load_operator(), load_values(), cycles=1, max_sim_time_s=SIM_S, **kw
    )


def test_two_sessions_give_identical_frames_and_listeners_see_them_all() -> None:
    listener = Collect()
    first = _session(listeners=[listener])
    second = _session()
    assert first.frames == second.frames
    assert first.status == second.status
    assert len(listener.messages) == len(first.frames)
    assert [bytes(m.data) for m in listener.messages] == [f.data for f in first.frames]
    # the operator actually did something: it left the initial phase and moved the machine
    assert first.status.phase != "P0_INITIALISATION"


def _name(f: FrameRecord) -> str | None:
    m = contract.message_of_frame(DB, f.arbitration_id, f.is_extended_id)
    return None if m is None else str(m.name)


def test_session_runs_in_lockstep_with_ticks_assigned() -> None:
    result = _session()
    period = contract.tick_period_s()
    assert result.ticks == round(SIM_S / period) + 1
    assert result.sim_time_s == (result.ticks - 1) * period
    assert result.plant.ack_timeouts == 0 and result.plant.sim_tick_resends == 0
    ticks = [f.tick for f in result.frames if _name(f) == contract.SIM_TICK]
    assert ticks == list(range(result.ticks))
    # frames of a tick carry that tick's simulated time; ticks never go backwards
    assert all(abs(f.t_s - f.tick * period) < 1e-9 for f in result.frames)
    assert [f.tick for f in result.frames] == sorted(f.tick for f in result.frames)
    names_at_0 = {_name(f) for f in result.frames if f.tick == 0}
    assert {"EEC1", "DM1_VEHICLE", "MACHINE_CONTROLS", contract.SIM_TICK_ACK} <= names_at_0
