"""``loaderbus conformance``: our ECUs pass, deliberately broken ones fail and the report
names what is broken (issue 13). In process over a virtual bus (a lock-step plant runs the
whole script in well under a second); the command over the broker as processes."""

from __future__ import annotations

import copy
import itertools
import json
import random
import struct
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from helpers.processes import python_env, run, running, wait_until

from bus import e2e
from bus.ecu import Application, EcuRunner, Mode, Role
from bus.transports.broker import BrokerProcess
from bus.transports.faults import FaultyBus
from dbc import contract, workplace
from dbc.workplace import Workplace
from loaderbus.conformance import Report, run_operator_checks, run_plant_checks
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
_channels = itertools.count()


def _site() -> Workplace:
    return Workplace.from_values(workplace.load_values())


def _plant(machine: dict[str, Any] | None = None) -> Application:
    return PlantApplication(machine or load_machine(), _site(), tick_period_s=PERIOD_S)


def _check(
    app: Application,
    role: Role,
    mode: Mode,
    wrap: Any = None,
) -> Report:
    """Run ``app`` on its own thread on a fresh virtual bus (its bus wrapped by ``wrap``)
    and the checker of the other role beside it."""
    channel = f"conformance-{next(_channels)}"
    ecu_bus: can.BusABC = can.Bus(interface="virtual", channel=channel)
    if wrap is not None:
        ecu_bus = wrap(ecu_bus)
    bench = can.Bus(interface="virtual", channel=channel)
    runner = EcuRunner(ecu_bus, app, role=role, mode=mode, startup_timeout_s=60.0, db=DB)
    stop = threading.Event()
    thread = threading.Thread(target=runner.run, args=(stop,), daemon=True)
    thread.start()
    try:
        if role is Role.MASTER:
            return run_plant_checks(bench, db=DB)
        return run_operator_checks(bench, db=DB)
    finally:
        stop.set()
        thread.join(timeout=10)
        ecu_bus.shutdown()
        bench.shutdown()


def _failed(report: Report) -> dict[str, str]:
    return {c.name: c.detail for c in report.checks if not c.passed}


@pytest.mark.parametrize("mode", [Mode.LOCKSTEP, Mode.REALTIME], ids=["lockstep", "realtime"])
def test_our_plant_conforms(mode: Mode) -> None:
    report = _check(_plant(), Role.MASTER, mode)
    assert report.passed, report.text()
    names = {c.name for c in report.checks}
    assert {"EEC1 at its cycle time", "ENGINE claims its address"} <= names
    assert "controls withdrawn bring the safe state" in names


def test_our_operator_conforms() -> None:
    app = OperatorApplication(load_operator(), _site(), db=DB)
    report = _check(app, Role.FOLLOWER, Mode.REALTIME)
    assert report.passed, report.text()


class _Rewrite(FaultyBus):
    """A plant whose IMPLEMENT_STATE says the bucket is 12 m up (the DBC allows 10),
    with a right CRC: only the range check can tell."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        m = DB.get_message_by_name("IMPLEMENT_STATE")
        if contract.frame_key(msg.arbitration_id, True) == contract.message_key(m):
            data = bytearray(msg.data)
            data[2:4] = struct.pack("<h", 12000)  # BucketHeight, 1 mm a step
            data_id = contract.e2e_data_id(m)
            assert data_id is not None
            e2e.protect(data_id, data, e2e.read_counter(data))
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, timestamp=msg.timestamp)
        super().send(msg, timeout)


def _faulty(rules: list[dict[str, Any]]) -> Any:
    return lambda bus: FaultyBus.around(bus, rules, seed=3)


def _slow_watchdog() -> dict[str, Any]:
    machine = copy.deepcopy(load_machine())
    machine["ecu"]["watchdog_timeout"] = 5.0
    return machine


BROKEN = {
    "a wrong CRC": (
        _faulty([{"kind": "corrupt", "direction": "tx", "messages": ["VEHICLE_POSE"]}]),
        None,
        {"CRCs right": "VEHICLE_POSE"},
    ),
    "a wrong cycle time": (
        _faulty([{"kind": "drop", "probability": 0.7, "direction": "tx", "messages": ["EEC1"]}]),
        None,
        {"EEC1 at its cycle time": "DBC 20 ms"},
    ),
    "a stuck alive counter": (
        _faulty([{"kind": "stuck_counter", "direction": "tx", "messages": ["PAYLOAD"]}]),
        None,
        {"alive counters right": "PAYLOAD"},
    ),
    "no safe state": (None, _slow_watchdog, {"controls withdrawn bring the safe state": "no"}),
    "an out-of-range value": (
        lambda bus: _Rewrite.around(bus, []),
        None,
        {"values in their DBC range": "IMPLEMENT_STATE"},
    ),
}


@pytest.mark.parametrize("broken", list(BROKEN), ids=list(BROKEN))
def test_a_broken_plant_fails_and_the_report_names_the_fault(broken: str) -> None:
    wrap, machine, expected = BROKEN[broken]
    report = _check(_plant(machine() if machine else None), Role.MASTER, Mode.LOCKSTEP, wrap)
    failed = _failed(report)
    assert not report.passed
    for name, detail in expected.items():
        assert name in failed, report.text()
        assert detail in failed[name], report.text()
    # and only what is broken (and what follows from it) fails
    assert len(failed) <= 2, report.text()


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[list[str]]:
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    proc = BrokerProcess(sock).start()
    try:
        yield ["-i", "loaderbus", "-c", str(sock)]
    finally:
        proc.stop()


def test_the_command_judges_a_plant_daemon_in_json(broker: list[str], tmp_path: Path) -> None:
    py, env = sys.executable, python_env()
    ready = tmp_path / "plant.ready"
    plant = [py, "-m", "loaderbus.plant_cli", *broker, "--schedule", "lockstep"]
    command = [py, "-m", "loaderbus.cli", "conformance", "--role", "plant", "--json", *broker]
    for sets, code in (([], 0), (["--set", "ecu.watchdog_timeout=5"], 1)):
        argv = [*plant, *sets, "--ready-file", str(ready), "--peer-timeout", "120"]
        ready.unlink(missing_ok=True)
        with running(argv, env=env):
            wait_until(ready.exists, 60, "the plant daemon")
            done = run(command, timeout=180, env=env)
        assert done.returncode == code, done.stdout + done.stderr
        report = json.loads(done.stdout)
        assert report["role"] == "plant" and report["passed"] is (code == 0)
        failed = [c["name"] for c in report["checks"] if not c["passed"]]
        assert failed == ([] if code == 0 else ["controls withdrawn bring the safe state"])


def test_the_command_refuses_a_bus_that_may_be_physical() -> None:
    done = run(
        [sys.executable, "-m", "loaderbus.cli", "conformance", "--role", "operator",
         "-i", "socketcan", "-c", "can0"],
        timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert "refusing to send machine state frames onto socketcan" in done.stderr


def _envelope_points(n: int, seed: int) -> list[dict[str, float | str]]:
    """Points drawn inside issue 10's envelope (bench/envelope.py draws the same way)."""
    rng = random.Random(seed)
    points = []
    for _ in range(n):
        art = round(rng.uniform(30.0, 40.0), 1)
        points.append(
            {
                "lift_control.scale": round(rng.uniform(0.35, 1.0), 3),
                "engine.torque_scale": round(rng.uniform(0.7, 1.0), 3),
                "chassis.articulation_max": art,
                "knowledge.max_articulation": art,
                "layout.a": round(rng.uniform(4.0, 16.0), 2),
                "layout.b": round(rng.uniform(7.0, 18.0), 2),
                "style.mode": rng.choice(["rough", "smooth"]),
                "style.reaction_time": round(rng.uniform(0.15, 0.4), 2),
            }
        )
    return points


def _apply(values: dict[str, Any], point: dict[str, float | str]) -> dict[str, Any]:
    """``values`` with the point's settings of its own tables."""
    out = copy.deepcopy(values)
    for key, value in point.items():
        table, name = key.split(".")
        if table in out:
            assert name in out[table], key
            out[table][name] = value
    return out


ENVELOPE = _envelope_points(3, seed=13)


@pytest.mark.parametrize("point", ENVELOPE, ids=[f"point{i}" for i in range(len(ENVELOPE))])
def test_plant_and_operator_conform_across_the_envelope(point: dict[str, float | str]) -> None:
    """The checks judge behaviour (throttle raises engine speed, the lift lever raises the
    bucket, withdrawn controls or state bring the safe state), not one machine: a slower
    lift, a weaker engine, another articulation, site and style pass them too."""
    site = Workplace.from_values(_apply(workplace.load_values(), point))
    plant = PlantApplication(_apply(load_machine(), point), site, tick_period_s=PERIOD_S)
    report = _check(plant, Role.MASTER, Mode.LOCKSTEP)
    assert report.passed, report.text()
    operator = OperatorApplication(_apply(load_operator(), point), site, db=DB)
    report = _check(operator, Role.FOLLOWER, Mode.REALTIME)
    assert report.passed, report.text()
