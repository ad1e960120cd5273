"""loaderbus.selftest and ``loaderbus selftest``: every DBC message both ways, exactly."""

from __future__ import annotations

import re
import sys
import threading
import uuid

import pytest
from helpers.processes import python_env, run

from bus.codec import Packer, Parser
from bus.transports import BusSpec, close_bus, open_bus
from bus.transports.hub import Hub
from dbc import contract
from loaderbus.selftest import TICK, batch_names, check_batch, round_values, run_echo, run_selftest


def test_rounds_cover_minimum_maximum_and_differ() -> None:
    db = contract.load_database()
    eec1 = round_values("EEC1", 1)
    assert eec1["EngineSpeed"] == 0 and eec1["ActualEnginePercentTorque"] == -125
    assert round_values("EEC1", 2)["EngineSpeed"] == pytest.approx(8031.875)
    pose_max = round_values("VEHICLE_POSE", 2)
    assert pose_max["PositionX"] == pytest.approx(500.0)
    assert round_values("VEHICLE_POSE", 1)["PositionX"] == pytest.approx(-500.0)
    # no E2E signals: the packer writes those
    assert "Checksum" not in pose_max and "Counter" not in pose_max
    assert round_values("EEC1", 3) != round_values("EEC1", 4)
    assert round_values("EEC1", 3) == round_values("EEC1", 3)  # a pure function
    # every message and round packs and parses back to exactly the same values
    packer, parser = Packer(db), Parser(db)
    for k in (1, 2, 3, 4):
        for m in db.messages:
            values = round_values(m.name, k)
            assert parser.update(k, packer.pack(m.name, values)) == m.name
            assert parser.values(m.name) == values
    assert packer.stats.total["out_of_range"] == 0


def test_batches_leave_out_only_the_own_terminator() -> None:
    names = {m.name for m in contract.load_database().messages}
    assert set(batch_names(contract.SIM_TICK)) == names - {contract.SIM_TICK}
    assert set(batch_names(contract.SIM_TICK_ACK)) == names - {contract.SIM_TICK_ACK}


def test_check_batch_reports_wrong_missing_and_unexpected() -> None:
    names = ["EEC1", "LFE1"]
    good = {n: round_values(n, 2) for n in names}
    assert check_batch(good, names, 2) == []
    wrong = {"EEC1": {**good["EEC1"], "EngineSpeed": 1.0}, "PAYLOAD": {}}
    problems = check_batch(wrong, names, 2)
    assert any("EEC1.EngineSpeed = 1.0" in p for p in problems)
    assert any("LFE1 not received" in p for p in problems)
    assert any("unexpected PAYLOAD" in p for p in problems)


def test_echo_refuses_to_acknowledge_a_wrong_round() -> None:
    spec = BusSpec("virtual", f"selftest-{uuid.uuid4()}")
    echo_bus, main_bus = open_bus(spec), open_bus(spec)
    stop = threading.Event()
    out: dict[str, object] = {}
    thread = threading.Thread(target=lambda: out.update(run_echo(echo_bus, 3, stop, 5.0)))
    thread.start()
    try:
        packer, parser = Packer(), Parser()
        for name in batch_names(contract.SIM_TICK):
            values = round_values(name, 1)
            if name == "CCVS1":
                values = {**values, "WheelBasedVehicleSpeed": 42.0}
            main_bus.send(packer.pack(name, values))
        main_bus.send(packer.pack(contract.SIM_TICK, {TICK: 1, "SimTime": 0.02}))
        thread.join(10)
        assert not thread.is_alive()
        acks = []
        while (msg := main_bus.recv(0.2)) is not None:
            if parser.update(0, msg) == contract.SIM_TICK_ACK:
                acks.append(parser.values(contract.SIM_TICK_ACK)[TICK])
    finally:
        stop.set()
        thread.join(10)
        close_bus(echo_bus)
        close_bus(main_bus)
    assert out["ok"] is False
    assert any("CCVS1.WheelBasedVehicleSpeed = 42.0" in p for p in out["problems"])  # type: ignore[attr-defined]
    assert acks == []  # nothing acknowledged, nothing of round 1 sent back


def test_selftest_in_one_process_on_virtual() -> None:
    result = run_selftest(BusSpec("virtual", f"selftest-{uuid.uuid4()}"), pings=50)
    names = {m.name for m in contract.load_database().messages}
    assert set(result.messages_sent) == names
    assert set(result.messages_received) == names
    assert result.rtt_us.shape == (50,) and (result.rtt_us > 0).all()
    p = result.percentiles()
    assert p["p50"] <= p["p90"] <= p["p99"] <= p["max"]
    assert (result.echo["ok"], result.echo["problems"], result.echo["faults"]) == (True, [], {})
    assert result.echo["acks"] >= 1 + 3 + 50  # handshake (maybe repeated), rounds, pings


def test_selftest_uses_a_running_hub_and_leaves_it_running(hub: Hub) -> None:
    result = run_selftest(hub.spec, pings=20)
    assert not result.hub_started
    assert hub.running()
    assert result.echo["exit_code"] == 0


def test_loaderbus_selftest_fails_clearly_when_the_bus_cannot_open() -> None:
    cmd = [sys.executable, "-m", "loaderbus.cli", "selftest", "-i", "socketcan", "-c", "nosuchcan9"]
    refused = run(cmd, timeout=60, env=python_env())
    assert refused.returncode == 2  # the interlock: it may be a real machine's bus
    assert "--physical-bus nosuchcan9" in refused.stderr
    done = run([*cmd, "--physical-bus", "nosuchcan9"], timeout=60, env=python_env())
    assert done.returncode == 1
    assert "FAILED" in done.stderr and "socketcan on nosuchcan9" in done.stderr
    assert "selftest OK" not in done.stdout


def test_loaderbus_selftest_end_to_end(free_port: int) -> None:
    channel = f"ws://127.0.0.1:{free_port}/"
    done = run(
        [sys.executable, "-m", "loaderbus.cli", "selftest", "-c", channel, "-n", "200"],
        timeout=120,
        env=python_env(),
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "started a hub" in done.stdout
    assert "selftest OK" in done.stdout
    m = re.search(r"p50 (\d+)\s+p90 (\d+)\s+p99 (\d+)\s+max (\d+)", done.stdout)
    assert m, done.stdout
    p50, p90, p99, mx = map(int, m.groups())
    assert 0 < p50 <= p90 <= p99 <= mx
    # the hub it started is gone again: the port is free
    from bus.transports import port_accepts

    assert not port_accepts("127.0.0.1", free_port)
