"""J1939 frames are matched by PGN, destination and source address at any priority
(dbc.contract.frame_key): the codec, the tick rule, the logger and the log reader take a
message sent at another priority than the DBC's, and a message from another source
address stays another node's."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.database.can import Database
from test_mcap_fast import assert_same, reference
from test_mcap_log import session_frames, write_log

from bus.codec import Packer, Parser
from bus.mcaplog.reader import load_log
from bus.ticks import TickAssigner
from dbc import contract
from dbc.signals import state_to_messages
from dbc.vectors import MachineState

DB = contract.load_database()


def at_priority(msg: can.Message, priority: int) -> can.Message:
    """``msg`` as a sender at J1939 ``priority`` (0-7) would put it on the bus."""
    assert msg.is_extended_id
    arb = (msg.arbitration_id & contract.J1939_KEY_MASK) | (priority << 26)
    return can.Message(
        arbitration_id=arb, is_extended_id=True, data=msg.data, timestamp=msg.timestamp
    )


def from_address(msg: can.Message, source: int) -> can.Message:
    return can.Message(
        arbitration_id=(msg.arbitration_id & ~0xFF) | source, is_extended_id=True, data=msg.data
    )


@pytest.mark.parametrize("priority", range(8))
def test_every_machine_message_is_taken_at_any_priority(priority: int) -> None:
    state = MachineState(engine_speed_rpm=1432.0, speed_mps=2.5, x_m=12.0, bucket_payload_kg=4100.0)
    packed = Packer(DB)
    exact, moved = Parser(DB), Parser(DB)
    for name, values in state_to_messages(state).items():
        frame = packed.pack(name, values)
        assert exact.update(0, frame) == name
        assert moved.update(0, at_priority(frame, priority)) == name
        assert moved.values(name) == exact.values(name)
    assert moved.stats.total.get("unknown_id", 0) == 0


def test_a_message_from_another_source_address_is_another_nodes() -> None:
    eec1 = Packer(DB).pack("EEC1", state_to_messages(MachineState(engine_speed_rpm=900.0))["EEC1"])
    parser = Parser(DB)
    assert parser.update(0, from_address(eec1, 0x01)) is None  # not our engine
    assert parser.update(0, at_priority(from_address(eec1, 0x01), 6)) is None
    assert parser.update(0, eec1) == "EEC1"


def test_the_tick_rule_knows_sim_tick_at_any_priority() -> None:
    tick_key = contract.message_key(DB.get_message_by_name(contract.SIM_TICK))
    frames = session_frames(3, bad=False)
    ticks = [
        f for f in frames if contract.frame_key(f.arbitration_id, f.is_extended_id) == tick_key
    ]
    assigner: TickAssigner[int] = TickAssigner(DB)
    assert [assigner.tick_number(at_priority(t, 2)) for t in ticks] == [0, 1, 2]


def test_a_log_of_frames_at_other_priorities_decodes_as_the_dbcs(tmp_path: Path) -> None:
    """Every extended frame of a session moved to priority 6 (SIM_TICK included): the
    logger decodes each, and both of the reader's paths give the same series as the
    session at the DBC's priorities."""
    frames = session_frames(60, bad=False)
    write_log(tmp_path / "dbc.mcap", frames)
    write_log(tmp_path / "moved.mcap", [at_priority(f, 6) for f in frames])
    exact, moved = load_log(tmp_path / "dbc.mcap"), load_log(tmp_path / "moved.mcap")
    assert moved.frames.accepted.all() and len(moved.frames.accepted) == len(frames)
    assert moved.frames.name == exact.frames.name and "" not in moved.frames.name
    np.testing.assert_array_equal(moved.frames.t_s, exact.frames.t_s)  # the same ticks
    for name, series in exact.messages.items():
        np.testing.assert_array_equal(moved.messages[name].t_s, series.t_s, err_msg=name)
        for sig, values in series.signals.items():
            np.testing.assert_array_equal(moved.messages[name].signals[sig], values)
    assert_same(moved, reference(tmp_path / "moved.mcap"))  # column path == frame path


def test_a_dbc_whose_messages_differ_only_in_priority_is_refused() -> None:
    text = (
        'VERSION ""\nBS_:\nBU_: A\n'
        'BO_ 2364539904 ONE: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n'
        'BO_ 2565866496 TWO: 8 A\n SG_ Y : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n'
    )
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, Database)
    with pytest.raises(ValueError, match="differ only in J1939 priority"):
        contract.messages_by_key(db)
