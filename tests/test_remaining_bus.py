"""Remaining-bus simulation (issue 13): ``plant-ecu --without NODE`` stops simulating a
machine-side node and takes that node's frames from the bus. Judged from the bus, with a
stand-in transmission controller (a TCU that holds first gear in whatever direction the
operator asks, then neutral, then falls silent) and the real operator, in lock-step."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import can
import pytest
from helpers.dm1 import BusReader
from helpers.lockstep import operator_runner, plant_runner

from bus.codec import Packer, Parser
from bus.j1939 import is_network_frame
from dbc import contract, workplace
from dbc.diagnostics import Dtc, dm1_values
from dbc.signals import controls_from_values, machine_nodes
from dbc.workplace import Workplace
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine, machine_params

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
TCU = contract.source_address("TRANSMISSION", DB)
DM1_PGN = contract.pgn_of_id(DB.get_message_by_name("DM1_TRANSMISSION").frame_id)
ETC2_PGN = contract.pgn_of_id(DB.get_message_by_name("ETC2").frame_id)
ETC2_EVERY = round(DB.get_message_by_name("ETC2").cycle_time / 1000 / PERIOD_S)
DM1_EVERY = round(DB.get_message_by_name("DM1_TRANSMISSION").cycle_time / 1000 / PERIOD_S)
_channels = itertools.count()

#: the TCU's script, in ticks: first gear in the operator's direction, then neutral while
#: the operator drives forward at full throttle, first gear again, then silence
NEUTRAL = range(60, 110)  # 1.2-2.2 s
SILENT_FROM = 480  # 9.6 s: reversing from the pile
END = 650


def _first_gear_top_speed(direction: int) -> float:
    """m/s at high idle in first gear, the converter locked (no slip): an upper bound."""
    p = machine_params(load_machine())
    ratios = p.transmission.forward_ratios if direction > 0 else p.transmission.reverse_ratios
    omega = p.engine.high_idle * 2 * math.pi / 60
    return omega / (ratios[0] * p.driveline.axle_ratio) * p.driveline.wheel_radius


def _session() -> dict[str, object]:
    site = Workplace.from_values(workplace.load_values())
    channel = f"remaining-bus-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    plant_bus, operator_bus, tcu_bus, observer = buses
    tcu_rx = Parser(DB, ["MACHINE_CONTROLS", "BJM1"])
    tcu_tx = Packer(DB)
    parser = Parser(DB, ["VEHICLE_MOTION", "MACHINE_CONTROLS", "DM1_VEHICLE"])
    reader = BusReader(parser, DB)
    trace: list[tuple[int, float, str]] = []  # (tick, speed m/s, operator's direction)
    dm1: list[tuple[int, set[int]]] = []
    etc2_seen = tcu_sent = 0
    transmission_frames_not_ours = 0
    try:
        plant = plant_runner(plant_bus, site, external=["TRANSMISSION"])
        app = plant.app
        assert isinstance(app, PlantApplication)
        operator = operator_runner(operator_bus, site)
        for k in range(END):
            assert plant.step(), k
            assert operator.step(), k
            while (msg := tcu_bus.recv(0.0)) is not None:
                tcu_rx.update(k, msg)
            if k < SILENT_FROM and k % ETC2_EVERY == 0:
                c = controls_from_values(tcu_rx.values)
                gear = 0 if k in NEUTRAL else c.direction  # first gear, or neutral
                tcu_bus.send(
                    tcu_tx.pack(
                        "ETC2",
                        {
                            "TransmissionSelectedGear": gear,
                            "TransmissionActualGearRatio": 0.0,
                            "TransmissionCurrentGear": gear,
                        },
                    )
                )
                tcu_sent += 1
            if k < SILENT_FROM and k % DM1_EVERY == 0:  # a TCU's DM1 goes every second
                tcu_bus.send(tcu_tx.pack("DM1_TRANSMISSION", dm1_values([])))
            while (msg := observer.recv(0.0)) is not None:
                if msg.arbitration_id & 0xFF == TCU:
                    pgn = contract.pgn_of_id(msg.arbitration_id)
                    if pgn == ETC2_PGN:
                        etc2_seen += 1
                    elif pgn != DM1_PGN:
                        transmission_frames_not_ours += 1  # a claim, a DM1: the plant's
                if is_network_frame(msg) and msg.arbitration_id & 0xFF != TCU:
                    reader.update(k * round(PERIOD_S * 1e9), msg)
                    continue
                name = reader.update(k * round(PERIOD_S * 1e9), msg)
                if name == "VEHICLE_MOTION":
                    direction = str(parser.values("MACHINE_CONTROLS")["Direction"])
                    trace.append((k, float(parser.values(name)["Speed"]), direction))
                elif name == "DM1_VEHICLE":
                    dm1.append((k, {f.spn for f in reader.faults(name)}))
        return {
            "trace": trace,
            "dm1": dm1,
            "etc2_seen": etc2_seen,
            "tcu_sent": tcu_sent,
            "not_ours": transmission_frames_not_ours,
            "foreign": plant.stats.foreign_frames,
            "plant_nodes": app.nodes,
            "gearbox_at_end": (app.loader.transmission.direction, app.loader.transmission.gear),
        }
    finally:
        for b in buses:
            b.shutdown()


@pytest.fixture(scope="module")
def session() -> dict[str, object]:
    return _session()


def test_the_plant_sends_nothing_as_the_node_it_no_longer_simulates(session: dict) -> None:
    assert "TRANSMISSION" not in session["plant_nodes"]
    # every ETC2 on the bus is the stand-in TCU's; the plant sends no frame from 0x03
    assert session["etc2_seen"] == session["tcu_sent"] > 0
    assert session["not_ours"] == 0
    # and the TCU's frames from the transmission's address are not taken for an impostor
    assert session["foreign"] == 0
    foreign = int(Dtc.FOREIGN_SENDER_MACHINE)
    assert not [k for k, spns in session["dm1"] if foreign in spns]


def test_the_gearbox_follows_the_external_tcu(session: dict) -> None:
    trace = session["trace"]
    # neutral while the operator asks forward at full throttle: no traction, no speed gained
    start = next(v for k, v, _ in trace if k >= NEUTRAL.start + ETC2_EVERY)
    forward_asked = [d for k, _, d in trace if k in NEUTRAL]
    assert forward_asked.count("FORWARD") > len(forward_asked) // 2, "not a test of neutral"
    held = [v for k, v, _ in trace if NEUTRAL.start + ETC2_EVERY <= k < NEUTRAL.stop]
    assert max(held) <= start + 0.01, f"gained speed in neutral: {start:.3f} -> {max(held):.3f}"
    # first gear, both ways: the machine drives where asked but never above first gear's
    # top speed (the built-in shift logic reaches R3 here, over 3 m/s)
    driven = [(v, d) for k, v, d in trace if NEUTRAL.stop + 25 <= k < SILENT_FROM]
    assert max(v for v, _ in driven) > 0.3 and min(v for v, _ in driven) < -1.0
    for v, _ in driven:
        top = _first_gear_top_speed(1 if v > 0 else -1)
        assert abs(v) <= top * 1.01, f"{v:.3f} m/s is above first gear's {top:.3f}"
    assert any(d == "REVERSE" for _, d in driven)


def test_a_silent_tcu_is_reported_and_leaves_the_gearbox_in_neutral(session: dict) -> None:
    lost = int(Dtc.EXTERNAL_NODE_LOST)
    dm1 = session["dm1"]
    assert not [k for k, spns in dm1 if k < SILENT_FROM and lost in spns]
    flagged = [k for k, spns in dm1 if lost in spns]
    assert flagged, "EXTERNAL_NODE_LOST never reported"
    # after ETC2's staleness limit (10 cycles) and the watchdog timeout, on the change
    cycle_ticks = ETC2_EVERY
    assert SILENT_FROM <= flagged[0] <= SILENT_FROM + 11 * cycle_ticks + 10
    # the operator brakes too (ETC2 went stale: MACHINE_STATE_LOST), so the gearbox is
    # judged in the model: neutral, no gear engaged
    assert session["gearbox_at_end"] == (0, 0)
    after = [v for k, v, _ in session["trace"] if k > flagged[0] + 2]
    assert after and all(abs(b) <= abs(a) + 0.005 for a, b in itertools.pairwise(after))


def test_external_nodes_are_checked() -> None:
    site = Workplace.from_values(workplace.load_values())
    with pytest.raises(ValueError, match="not a machine-side node"):
        PlantApplication(load_machine(), site, tick_period_s=PERIOD_S, external=["OPERATOR"])
    every = PlantApplication(
        load_machine(), site, tick_period_s=PERIOD_S, external=list(machine_nodes())
    )
    assert every.nodes == ()
    engine = PlantApplication(load_machine(), site, tick_period_s=PERIOD_S, external=["ENGINE"])
    assert "EEC1" in engine.receives and "ENGINE" not in engine.nodes


def test_the_command_line_refuses_an_unknown_node() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "loaderbus.plant_cli", "--without", "GEARBOX"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "invalid choice: 'GEARBOX'" in out.stderr and "TRANSMISSION" in out.stderr
