"""Replay: frame selection, timing, onto a bus, and the open-loop verification."""

from __future__ import annotations

import itertools
import signal
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import pytest
from cantools.database.can import Database
from helpers.processes import run
from test_mcap_log import session_frames, write_log

from bus.ecu import EcuRunner, FrameValues, Mode, Role, TickInput
from bus.mcaplog.writer import McapLogWriter
from bus.transports import close_bus, open_bus
from bus.transports.hub import Hub
from dbc import contract
from dbc.signals import (
    controls_from_values,
    controls_to_messages,
    state_to_messages,
    status_to_messages,
)
from dbc.vectors import Controls, MachineState, OperatorStatus
from loaderbus.replay import load_frames, replay, select_frames, split_ticks, verify

_channels = itertools.count()


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "bus.mcap"
    write_log(path, session_frames(60))
    return path


def _name(db: Database, m: can.Message) -> str | None:
    try:
        return str(db.get_message_by_frame_id(m.arbitration_id).name)
    except KeyError:
        return None


def test_select_by_node_uses_the_senders_in_the_logs_dbc(logged: Path) -> None:
    frames = load_frames(logged)
    db = frames.db
    ops = select_frames(frames, nodes=["OPERATOR"])
    assert ops
    names = {_name(db, m) for m in ops}
    # all its cyclic messages (its SecOC authenticator only in the authenticated mode)
    sent = {m.name for m in contract.cyclic_messages(db) if "OPERATOR" in m.senders}
    assert names == sent
    controls = select_frames(frames, messages=["MACHINE_CONTROLS", "BJM1"])
    assert {_name(db, m) for m in controls} == {"MACHINE_CONTROLS", "BJM1"}
    assert len(controls) < len(ops) < len(frames.frames)
    assert select_frames(frames) == frames.frames
    with pytest.raises(ValueError, match="unknown node"):
        select_frames(frames, nodes=["OPERATR"])
    with pytest.raises(ValueError, match="unknown message"):
        select_frames(frames, messages=["NOPE"])


def test_replay_keeps_the_logged_spacing_scaled_by_speed(logged: Path) -> None:
    frames = select_frames(load_frames(logged), nodes=["VEHICLE"])
    now = [0.0]
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        now[0] += s

    channel = f"replay-test-{next(_channels)}"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        stats = replay(tx, frames, speed=4.0, clock=lambda: now[0], sleep=sleep)
        got = []
        while (m := rx.recv(0.0)) is not None:
            got.append(m)
    assert stats.frames == len(frames)
    span = frames[-1].timestamp - frames[0].timestamp
    assert sum(sleeps) == pytest.approx(span / 4.0)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in frames
    ]
    # without timing nothing waits
    sleeps.clear()
    with can.Bus(interface="virtual", channel=channel) as tx:
        replay(tx, frames, timing=False, clock=lambda: now[0], sleep=sleep)
    assert sleeps == []
    with pytest.raises(ValueError):
        replay(tx, frames, speed=0)


def test_loaderbus_replay_sends_the_chosen_node_onto_a_bus(logged: Path, hub: Hub) -> None:
    expected = select_frames(load_frames(logged), nodes=["OPERATOR"])
    listener = open_bus(hub.spec)
    try:
        cmd = [sys.executable, "-m", "loaderbus.cli", "replay", str(logged), "--node", "OPERATOR"]
        result = run([*cmd, "--no-timing", "-i", "remote", "-c", hub.channel], timeout=120)
        assert result.returncode == 0, result.stderr
        got = []
        while len(got) < len(expected):
            m = listener.recv(5.0)
            if m is None:
                break
            got.append(m)
    finally:
        close_bus(listener)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in expected
    ]


# -- open-loop verification with a small deterministic plant ------------------------------


class ToyPlant:
    """Speed = gain x throttle x direction; position integrates the previous speed."""

    nodes = ("ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE")
    receives = ("MACHINE_CONTROLS", "BJM1")

    def __init__(self, gain: float, dt: float) -> None:
        self.gain, self.dt = gain, dt
        self.x = 0.0
        self.speed = 0.0

    @property
    def done(self) -> bool:
        return False

    def tick(self, inp: TickInput) -> FrameValues:
        if inp.tick > 0 and inp.rx.all_valid(inp.now_ns, self.receives):
            c = controls_from_values(inp.rx.values)
            self.x += self.speed * self.dt
            self.speed = self.gain * c.throttle * c.direction
        return state_to_messages(MachineState(x_m=self.x, speed_mps=self.speed), inp.t_s)


class ToyOperator:
    """Neutral for 50 ticks, then forward at half throttle."""

    nodes = ("OPERATOR",)
    receives: Sequence[str] = ()

    @property
    def done(self) -> bool:
        return False

    def tick(self, inp: TickInput) -> FrameValues:
        go = inp.tick >= 50
        controls = Controls(throttle=0.5 if go else 0.0, direction=1 if go else 0)
        return {**controls_to_messages(controls), **status_to_messages(OperatorStatus(), [])}


def _record_toy_session(path: Path, ticks: int, gain: float) -> None:
    channel = f"replay-toy-{next(_channels)}"
    dt = contract.tick_period_s()
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in "pol"]
    writer = McapLogWriter(path, config={"toy": {"gain": gain}}, background_flush=False)
    try:
        plant_bus, operator_bus, observer = buses
        plant = EcuRunner(
            plant_bus, ToyPlant(gain, dt), role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0
        )
        follower = EcuRunner(
            operator_bus, ToyOperator(), role=Role.FOLLOWER, mode=Mode.LOCKSTEP, clock=lambda: 0
        )
        while plant.ticks_run < ticks:
            assert plant.step() or follower.step()
            follower.step()
            while (m := observer.recv(0.0)) is not None:
                writer(m)
    finally:
        writer.stop()
        for b in buses:
            b.shutdown()


def _toy(gain: float | None = None) -> Any:
    def make(config: Mapping[str, Any], db: Database) -> ToyPlant:
        g = float(config["toy"]["gain"]) if gain is None else gain
        return ToyPlant(g, contract.tick_period_s(db))

    return make


@pytest.fixture(scope="module")
def toy_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("toy") / "toy.mcap"
    _record_toy_session(path, ticks=120, gain=2.0)
    return path


def test_split_ticks_groups_a_lock_step_log(toy_log: Path) -> None:
    ticks = split_ticks(load_frames(toy_log))
    assert [t.tick for t in ticks] == list(range(120))
    db = contract.load_database()
    for t in ticks[:-1]:
        assert _name(db, t.operator[-1]) == contract.SIM_TICK_ACK
        assert {_name(db, m) for m in t.machine} >= {"VEHICLE_POSE", "VEHICLE_MOTION", "EEC1"}


def test_verify_reproduces_a_logged_session_bit_for_bit(toy_log: Path) -> None:
    result = verify(toy_log, plant=_toy())
    assert result.divergence is None, str(result.divergence)
    assert result.ok and result.ticks == 120
    assert result.frames > 120 * 4


def test_verify_reports_the_first_divergence(toy_log: Path) -> None:
    """A plant with another gain departs at the first tick that uses a non-zero throttle."""
    result = verify(toy_log, plant=_toy(gain=3.0))
    assert not result.ok
    d = result.divergence
    assert d is not None
    # controls of tick 50 act at tick 51: speed gain x 0.5 = 1.0 logged, 1.5 replayed
    assert (d.tick, d.message, d.signal) == (51, "VEHICLE_MOTION", "Speed")
    assert d.logged == pytest.approx(1.0) and d.replayed == pytest.approx(1.5)
    assert "tick 51" in str(d)


def test_verify_needs_a_lock_step_log(tmp_path: Path) -> None:
    write_log(tmp_path / "x.mcap", session_frames(5, with_ticks=False))
    with pytest.raises(ValueError, match="no SIM_TICK"):
        verify(tmp_path / "x.mcap", plant=_toy(1.0))


# -- the real plant ECU ------------------------------------------------------------------


@pytest.fixture(scope="module")
def plant_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Ten simulated seconds of the real plant and operator, logged in process."""
    from loaderbus import scenario
    from loaderbus.session import run_session

    cfg = scenario.defaults()
    path = tmp_path_factory.mktemp("plant") / "bus.mcap"
    writer = McapLogWriter(path, config=cfg.to_dict(), background_flush=False)
    try:
        run_session(
            cfg.plant,
            cfg.operator,
            cfg.workplace,
            cycles=1,
            max_sim_time_s=10.0,
            listeners=[writer],
        )
    finally:
        writer.stop()
    return path


def test_replaying_into_a_fresh_plant_gives_identical_states(plant_log: Path) -> None:
    result = verify(plant_log)
    assert result.divergence is None, str(result.divergence)
    assert result.ticks == 501 and result.frames > 2000


def test_a_plant_with_another_engine_diverges(plant_log: Path) -> None:
    import copy

    from loaderbus.replay import plant_from_config

    def heavier_engine(config: Mapping[str, Any], db: Database) -> Any:
        changed = copy.deepcopy(dict(config))
        changed["plant"]["engine"]["inertia"] *= 2.0
        return plant_from_config(changed, db)

    result = verify(plant_log, plant=heavier_engine)
    d = result.divergence
    assert d is not None and d.tick > 0
    assert d.message == "EEC1" and d.signal is not None
    assert d.logged != d.replayed


def _wait_for(path: Path, proc: Any, what: str) -> None:
    import time

    deadline = time.monotonic() + 60
    while not path.exists():
        assert proc.poll() is None, f"{what} exited: {proc.communicate()[1]}"
        assert time.monotonic() < deadline, f"{what} not ready"
        time.sleep(0.02)


def test_a_multi_process_session_replays_bit_for_bit(tmp_path: Path, hub: Hub) -> None:
    """plant-ecu, operator-ecu and loaderbus log as processes over a hub; then --verify."""
    import json

    from helpers.processes import running

    from loaderbus import scenario

    config = tmp_path / "config.json"
    config.write_text(json.dumps(scenario.defaults().to_dict()))
    out = tmp_path / "bus.mcap"
    bus_args = ["-i", "remote", "-c", hub.channel]
    py = [sys.executable, "-m"]
    log_cmd = [*py, "loaderbus.cli", "log", "-o", str(out), "--config", str(config), *bus_args]
    op_cmd = [*py, "loaderbus.operator_cli", "--schedule", "lockstep", *bus_args]
    plant_cmd = [*py, "loaderbus.plant_cli", "--schedule", "lockstep", "--duration", "4", *bus_args]
    with running([*log_cmd, "--ready-file", str(tmp_path / "log.ready")]) as logger:
        _wait_for(tmp_path / "log.ready", logger, "logger")
        with running([*op_cmd, "--ready-file", str(tmp_path / "op.ready")]) as operator:
            _wait_for(tmp_path / "op.ready", operator, "operator-ecu")
            plant = run(plant_cmd, timeout=300)
            assert plant.returncode == 0, plant.stderr
        logger.send_signal(signal.SIGTERM)
        assert logger.wait(60) == 0
    result = run([*py, "loaderbus.cli", "replay", "--verify", str(out)], timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "identical" in result.stdout and "over 200 ticks" in result.stdout


# -- logs of other versions and schedules ------------------------------------------------


def test_with_defaults_fills_only_what_the_stored_values_lack() -> None:
    from loaderbus.replay import with_defaults

    stored = {"engine": {"inertia": 1.5}, "extra": {"kept": True}}
    defaults = {"engine": {"inertia": 2.0, "stall_speed": 300.0}, "pump": {"map": [1.0, 2.0]}}
    out, filled = with_defaults(stored, defaults, "plant.")
    assert out == {
        "engine": {"inertia": 1.5, "stall_speed": 300.0},
        "extra": {"kept": True},
        "pump": {"map": [1.0, 2.0]},
    }
    assert filled == ["plant.engine.stall_speed", "plant.pump.map"]
    assert stored == {"engine": {"inertia": 1.5}, "extra": {"kept": True}}  # not modified
    out["pump"]["map"].append(3.0)
    assert defaults["pump"]["map"] == [1.0, 2.0]  # copies, not shared lists


def test_a_log_that_predates_parameters_replays_with_todays_defaults(
    plant_log: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A log written before engine.stall_speed existed (no KeyError, one warning)."""
    import copy
    import dataclasses
    import logging

    logged = load_frames(plant_log)
    old = copy.deepcopy(logged.config)
    del old["plant"]["engine"]["stall_speed"]
    del old["workplace"]["pile"]["density"]
    with caplog.at_level(logging.WARNING, logger="loaderbus.replay"):
        result = verify(dataclasses.replace(logged, config=old))
    assert result.divergence is None, str(result.divergence)
    assert result.ticks == 501
    warnings = [r.getMessage() for r in caplog.records if r.name == "loaderbus.replay"]
    assert len(warnings) == 1
    assert "plant.engine.stall_speed" in warnings[0]
    assert "workplace.pile.density" in warnings[0]
    assert "predates 2 parameter" in warnings[0]


def _restamped(logged: Any, pace: float) -> Any:
    """The log's frames re-stamped as if it ran at ``pace`` x real time on a wall clock."""
    import dataclasses

    ticks = len(split_ticks(logged))
    span = (ticks - 1) * contract.tick_period_s() / pace
    step = span / len(logged.frames)
    frames = []
    for i, f in enumerate(logged.frames):
        g = can.Message(
            timestamp=1.7e9 + i * step,
            arbitration_id=f.arbitration_id,
            is_extended_id=f.is_extended_id,
            dlc=f.dlc,
            data=bytes(f.data),
        )
        frames.append(g)
    return dataclasses.replace(logged, frames=frames)


def test_a_log_recorded_in_real_time_is_refused(toy_log: Path) -> None:
    import dataclasses

    from loaderbus.replay import NotLockstepError

    logged = load_frames(toy_log)
    # the schedule stored by `loaderbus run` decides
    realtime = dataclasses.replace(
        logged, config={**logged.config, "run": {"schedule": "realtime", "cycles": 4}}
    )
    with pytest.raises(NotLockstepError, match=r"^not a lock-step log: .*'realtime'"):
        verify(realtime, plant=_toy())
    lockstep = dataclasses.replace(
        logged, config={**logged.config, "run": {"schedule": "lockstep"}}
    )
    assert verify(lockstep, plant=_toy()).ok
    # no schedule stored: ticks that kept pace with the wall clock
    with pytest.raises(NotLockstepError, match="follow the wall clock") as exc:
        verify(_restamped(logged, pace=1.0), plant=_toy())
    assert "x real time" in str(exc.value) and "2.38 s simulated" in str(exc.value)
    # ... while a lock-step run ahead of the wall clock is replayed
    assert verify(_restamped(logged, pace=10.0), plant=_toy()).ok


def _without_acks_from(logged: Any, first: int) -> Any:
    """The log with every other SIM_TICK_ACK from tick ``first`` on gone (the plant
    ticked on without its peer)."""
    import dataclasses

    ack_id = contract.load_database().get_message_by_name(contract.SIM_TICK_ACK).frame_id
    acks = [i for i, f in enumerate(logged.frames) if f.arbitration_id == ack_id]
    dropped = set(acks[first::2])
    return dataclasses.replace(
        logged, frames=[f for i, f in enumerate(logged.frames) if i not in dropped]
    )


def test_a_plant_that_ticked_on_alone_is_verified_up_to_the_last_answered_tick(
    toy_log: Path,
) -> None:
    """Ticks 0..60 ran in lock-step (tick 60's machine frames answer the operator's frames
    of tick 59); from tick 61 on the plant ran without its peer: not compared."""
    logged = load_frames(toy_log)
    result = verify(_without_acks_from(logged, 60), plant=_toy())
    assert result.ok, str(result.divergence)
    assert (result.ticks, result.unanswered_from, result.logged_ticks) == (61, 60, 120)
    # ... and a plant that differs inside that part is still caught
    diverged = verify(_without_acks_from(logged, 60), plant=_toy(gain=3.0))
    assert diverged.divergence is not None and diverged.divergence.tick == 51


def test_ticks_unanswered_from_the_start_are_not_lock_step(toy_log: Path) -> None:
    from loaderbus.replay import NotLockstepError

    with pytest.raises(NotLockstepError, match="not answered") as exc:
        verify(_without_acks_from(load_frames(toy_log), 10), plant=_toy())
    assert "first: tick 10" in str(exc.value)


def test_loaderbus_replay_refuses_a_real_time_log_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from loaderbus import cli

    path = tmp_path / "rt.mcap"
    write_log(path, session_frames(10), config={"run": {"schedule": "realtime"}})
    # a log that --verify cannot check is bad input (NotLockstepError, dbc.errors): exit 2
    assert cli.main(["replay", "--verify", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        "loaderbus replay: error: not a lock-step log: recorded with schedule 'realtime'"
    ]


def test_loaderbus_replay_starts_a_hub_on_demand(logged: Path, free_port: int) -> None:
    from bus.transports import port_accepts

    channel = f"ws://127.0.0.1:{free_port}/"
    cmd = [sys.executable, "-m", "loaderbus.cli", "replay", str(logged), "--no-timing"]
    result = run([*cmd, "--start-hub", "-i", "remote", "-c", channel], timeout=120)
    assert result.returncode == 0, result.stderr
    n = len(load_frames(logged).frames)
    assert f"replayed {n} of {n} frames onto remote on {channel}" in result.stderr
    assert not port_accepts("127.0.0.1", free_port)  # the hub it started is stopped
    # without --start-hub there is nothing to send to
    result = run([*cmd, "-i", "remote", "-c", channel], timeout=120)
    assert result.returncode == 1 and "no hub listening" in result.stderr
