"""A log stamped with simulated time (``McapLogWriter(time_base="simulated")``, the
default of ``loaderbus log``): frames that arrive with wall-clock times, as on the
broker, get the simulated time of their lock-step tick."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest
from helpers.lockstep import model_session_frames

from bus.mcaplog.reader import load_log
from bus.mcaplog.simtime import HOLD_S, SimulatedClock
from bus.mcaplog.writer import McapLogWriter
from dbc import contract
from loaderbus.replay import load_frames

DB = contract.load_database()
SIM_S = 3.0
WALL0 = 1.7e9  # an epoch time, as a bus interface stamps


@pytest.fixture(scope="module")
def session() -> list[can.Message]:
    """A lock-step session's frames, stamped with simulated time by the session."""
    return model_session_frames(SIM_S)


def _arrived(frames: list[can.Message], spacing_s: float = 0.0003) -> list[can.Message]:
    """The same frames as a logger on the broker gets them: stamped on arrival, the
    plant running ~30x faster than real time."""
    return [
        can.Message(
            timestamp=WALL0 + i * spacing_s,
            arbitration_id=f.arbitration_id,
            is_extended_id=f.is_extended_id,
            data=f.data,
            dlc=f.dlc,
        )
        for i, f in enumerate(frames)
    ]


def test_wall_stamped_frames_get_the_simulated_time_the_session_gave_them(
    session: list[can.Message],
) -> None:
    clock = SimulatedClock(DB)
    out = []
    for f in _arrived(session):
        out += clock.feed(f)
    out += clock.flush()
    assert [m.arbitration_id for m, _ in out] == [f.arbitration_id for f in session]  # bus order
    assert [t for _, t in out] == [round(f.timestamp * 1e9) for f in session]


def test_the_log_shows_the_dbc_cycle_times_and_keeps_the_arrival_times(
    tmp_path: Path, session: list[can.Message]
) -> None:
    path = tmp_path / "sim.mcap"
    writer = McapLogWriter(path, time_base="simulated", background_flush=False)
    try:
        for f in _arrived(session):
            writer.on_message_received(f)
    finally:
        writer.stop()
    log = load_log(path)
    for name in ("EEC1", "VEHICLE_POSE", "MACHINE_CONTROLS", "CCVS1"):
        cycle_ns = DB.get_message_by_name(name).cycle_time * 1_000_000
        assert set(np.diff(log.messages[name].log_time_ns)) == {cycle_ns}, name
    raw = load_frames(path).frames
    assert [f.timestamp for f in raw] == [f.timestamp for f in _arrived(session)]
    # the same file with time_base="frame" says what the complaint said: EEC1 every 0.3 ms
    plain = tmp_path / "plain.mcap"
    with McapLogWriter(plain, background_flush=False) as w:
        for f in _arrived(session):
            w.on_message_received(f)
    steps = np.diff(load_log(plain).messages["EEC1"].log_time_ns)
    assert steps.max() < 20_000_000


def test_a_bus_without_sim_tick_keeps_its_own_times() -> None:
    clock = SimulatedClock(DB)
    eec1 = DB.get_message_by_name("EEC1")
    frames = [
        can.Message(timestamp=WALL0 + 0.02 * i, arbitration_id=eec1.frame_id, data=bytes(8))
        for i in range(200)
    ]
    out = []
    for f in frames:
        out += clock.feed(f)
    out += clock.flush()
    assert [t for _, t in out] == [round(f.timestamp * 1e9) for f in frames]
    # and they did not wait longer than HOLD_S of their own time
    assert len(clock.flush()) == 0
    assert HOLD_S <= 1.0


def test_a_plant_that_stops_ticking_leaves_frames_on_the_clock_from_the_last_tick(
    session: list[can.Message],
) -> None:
    clock = SimulatedClock(DB)
    arrived = _arrived(session)
    for f in arrived:
        clock.feed(f)
    clock.flush()
    last_tick_ns = round(session[-1].timestamp * 1e9)
    # the plant's engine goes on for 3 s without SIM_TICK
    eec1 = DB.get_message_by_name("EEC1")
    t0 = arrived[-1].timestamp
    late = []
    for i in range(1, 151):
        late += clock.feed(
            can.Message(timestamp=t0 + 0.02 * i, arbitration_id=eec1.frame_id, data=bytes(8))
        )
    assert late, "frames waited for ever"
    times = [t for _, t in late]
    assert times == sorted(times) and times[0] >= last_tick_ns
    assert times[-1] - last_tick_ns < 4e9
