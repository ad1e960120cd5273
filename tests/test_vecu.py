"""Firmware in the loop: the C kit from the DBC, the virtual ECU host, and the example
OPERATOR firmware driving our plant over the default transport."""

from __future__ import annotations

import ctypes
import random
import shutil
import sys
import time
from pathlib import Path

import can
import pytest
from helpers.processes import python_env, running

from bus import e2e, j1939
from bus.codec import Packer, Parser
from bus.j1939 import is_network_frame
from bus.transports.broker import BrokerProcess
from bus.transports.lbus import LoaderbusBus
from dbc import contract, signals
from dbc.diagnostics import Dtc
from loaderbus.firmware import kit
from loaderbus.firmware.vecu import Firmware, FirmwareError, VirtualEcu

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
DB = contract.load_database()


#: Every message the DBC gives the OPERATOR node but the host's lock-step ACK.
OPERATOR_MESSAGES = [
    m.name for m in contract.messages_sent_by("OPERATOR", db=DB) if m.name != contract.SIM_TICK_ACK
]


def _eec1(rpm: float) -> dict[str, float]:
    return {s.name: 0 for s in DB.get_message_by_name("EEC1").signals} | {"EngineSpeed": rpm}


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return kit.build_example(tmp_path_factory.mktemp("kit"))


def test_the_kit_states_the_dbc(tmp_path: Path) -> None:
    kit.write_kit(tmp_path)
    header = (tmp_path / "wheel_loader_kit.h").read_text()
    for m in DB.messages:
        data_id = contract.e2e_data_id(m)
        if data_id is not None:
            assert f"WHEEL_LOADER_{m.name}_E2E_DATA_ID (0x{data_id:04x}u)" in header
    # BJM1's last four bytes carry no signal: all unused; MACHINE_CONTROLS uses every bit
    # (its levers' echo fills 52-63); OPERATOR_STATUS leaves bits 12-15 and 56-63
    assert kit.unused_mask(DB.get_message_by_name("BJM1"))[4:] == b"\xff" * 4
    assert kit.unused_mask(DB.get_message_by_name("MACHINE_CONTROLS")) == bytes(8)
    status = kit.unused_mask(DB.get_message_by_name("OPERATOR_STATUS"))
    assert (status[1], status[7]) == (0xF0, 0xFF)
    assert (
        "use_round" not in header
        and "_encode(double value)" in (tmp_path / "wheel_loader.h").read_text()
    )


def test_the_c_crc_is_the_python_crc(example: Path) -> None:
    lib = ctypes.CDLL(str(example))
    lib.e2e_p1_crc.restype = ctypes.c_uint8
    lib.e2e_p1_crc.argtypes = (ctypes.c_uint16, ctypes.c_char_p, ctypes.c_uint8)
    rng = random.Random(4)
    for _ in range(300):
        data_id = rng.randrange(1 << 16)
        data = bytes(rng.randrange(256) for _ in range(8))
        assert lib.e2e_p1_crc(data_id, data, 8) == e2e.crc8_profile1(data_id, data)
    # the published Profile 1 vector
    assert lib.e2e_p1_crc(0x123, bytes(8), 8) == 0xCC


def test_c_packed_frames_decode_to_the_script_in_python(example: Path) -> None:
    channel = "vecu-inproc"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        ecu = VirtualEcu(Firmware(example), bus, "OPERATOR")
        parser = Parser(DB, OPERATOR_MESSAGES)
        packer = Packer(DB)
        seen: dict[str, list[tuple[float, dict]]] = {n: [] for n in OPERATOR_MESSAGES}
        period_ms = round(contract.tick_period_s() * 1000)
        for k in range(1000):  # 20 s
            rpm = 800.0 if k < 50 else 1500.0  # the engine is up after one second
            ecu.firmware.receive(packer.pack("EEC1", _eec1(rpm)))
            for msg in ecu.firmware.step(period_ms):
                name = parser.update(k * period_ms * 1_000_000, msg)
                assert name is not None, f"a C frame the Python codec refused: {msg}"
                seen[name].append((k * period_ms / 1000.0, dict(parser.values(name))))
                if name == "BJM1":  # J1939: the bits no signal uses are sent as 1
                    assert bytes(msg.data)[4:] == b"\xff" * 4
        assert len(seen["MACHINE_CONTROLS"]) == len(seen["BJM1"]) == 1000
        assert len(seen["OPERATOR_STATUS"]) == 1000
        assert len(seen["DM1_OPERATOR"]) == 20  # every second, nothing to report
        assert all(d["DTC1_SPN_Low"] == 0 for _, d in seen["DM1_OPERATOR"])
        phases = {t: d["Phase"] for t, d in seen["OPERATOR_STATUS"]}
        assert phases[0.5] == "P0_INITIALISATION"  # engine up
        assert phases[3.0] == phases[12.0] == "NOT_AVAILABLE"  # no loading-cycle phase
        assert phases[16.0] == "FINISHED"  # hold
        lever = signals.CONTROLS[-1]
        assert isinstance(lever, signals.LeverAxis) and lever.field == "lift"

        def at(t: float) -> tuple[dict, float]:
            i = round(t * 1000 / period_ms)
            return seen["MACHINE_CONTROLS"][i][1], lever.decode(seen["BJM1"][i][1])

        mc, lift = at(0.5)  # engine up, waiting for 1 200 rpm
        assert mc["Direction"] == "NEUTRAL" and mc["ThrottleRequest"] == 60.0 and lift == 0
        mc, lift = at(3.0)  # forward, from 1.0 s to 5.0 s
        assert mc["Direction"] == "FORWARD" and mc["ServiceBrake"] == 0 and lift == 0
        mc, _ = at(6.0)  # stopped
        assert mc["Direction"] == "NEUTRAL" and mc["ServiceBrake"] == 100.0
        assert at(9.0)[1] == 1.0  # lift
        assert at(12.0)[1] == -1.0  # lower
        mc, lift = at(16.0)  # hold, from 15 s on
        assert lift == 0 and mc["ServiceBrake"] == 100.0
    finally:
        bus.shutdown()


def test_the_example_firmware_supervises_the_machine_state(example: Path) -> None:
    """No state yet: it waits without a fault. EEC1 missing for more than 10 cycle times
    (the Python operator's limit): neutral, no throttle, full brake, levers neutral and
    MACHINE_STATE_LOST in DM1_OPERATOR at once; back: cleared, the script goes on."""
    bus = can.Bus(interface="virtual", channel="vecu-supervision")
    try:
        ecu = VirtualEcu(Firmware(example), bus, "OPERATOR")
        parser = Parser(DB, OPERATOR_MESSAGES)
        packer = Packer(DB)
        period_ms = round(contract.tick_period_s() * 1000)
        timeout_ticks = 10 * DB.get_message_by_name("EEC1").cycle_time // period_ms
        ticks: list[dict[str, dict]] = []  # per tick, the messages sent then

        def step(k: int, state: bool) -> None:
            if state:
                ecu.firmware.receive(packer.pack("EEC1", _eec1(1500.0)))
            sent = {}
            for msg in ecu.firmware.step(period_ms):
                name = parser.update(k * period_ms * 1_000_000, msg)
                assert name is not None, f"a C frame the Python codec refused: {msg}"
                sent[name] = dict(parser.values(name))
            ticks.append(sent)

        def safe(k: int) -> bool:
            mc, j = ticks[k]["MACHINE_CONTROLS"], ticks[k]["BJM1"]
            return (
                mc["Direction"] == "NEUTRAL"
                and mc["ThrottleRequest"] == 0
                and mc["ServiceBrake"] == 100.0
                and mc["LiftLeverEcho"] == 0
                and j["Y_AxisNeutralStatus"] == "IN_NEUTRAL"
            )

        def dm1(k: int) -> tuple[int, int, int] | None:
            d = ticks[k].get("DM1_OPERATOR")
            if d is None:
                return None
            fmi = d["DTC1_FMI"]  # the DBC's name of the FMI
            fmi_raw = DB.get_message_by_name("DM1_OPERATOR").get_signal_by_name("DTC1_FMI")
            number = next(int(r) for r, n in (fmi_raw.choices or {}).items() if n == fmi)
            spn = int(d["DTC1_SPN_Low"]) + 65536 * int(d["DTC1_SPN_High"])
            return spn, number, int(d["DTC1_OccurrenceCount"])

        for k in range(25):  # no machine yet: waiting, no fault
            step(k, False)
        assert all(safe(k) for k in range(25))
        assert ticks[0]["OPERATOR_STATUS"]["Phase"] == "WAITING_FOR_MACHINE"
        assert dm1(0) == (0, 0, 0)
        for k in range(25, 125):  # engine up at once, forward from the next tick
            step(k, True)
        assert ticks[124]["MACHINE_CONTROLS"]["Direction"] == "FORWARD"
        last = 124
        for k in range(125, 175):  # EEC1 withdrawn for 1 s
            step(k, False)
        lost = last + timeout_ticks + 1  # the first tick more than 10 cycles after it
        assert ticks[lost - 1]["MACHINE_CONTROLS"]["Direction"] == "FORWARD"
        assert all(safe(k) for k in range(lost, 175))
        reported = (int(Dtc.MACHINE_STATE_LOST), Dtc.MACHINE_STATE_LOST.fmi, 1)
        assert dm1(lost) == reported  # at once, not on the next 1 s cycle
        assert ticks[lost]["OPERATOR_STATUS"]["Phase"] == "WAITING_FOR_MACHINE"
        for k in range(175, 300):  # back
            step(k, True)
        assert ticks[175]["MACHINE_CONTROLS"]["Direction"] == "FORWARD"
        # cleared as soon as J1939-73 allows: one change of a DTC a second
        cleared = lost + 1000 // period_ms
        assert all(dm1(k) in (None, reported) for k in range(lost, cleared))
        assert dm1(cleared) == (0, 0, 0)
        # forward for its 4 s of machine state, the pause not counted, then stopped
        forward = [k for k in range(300) if ticks[k]["MACHINE_CONTROLS"]["Direction"] == "FORWARD"]
        assert len(forward) == 4000 // period_ms
        assert safe(299) or ticks[299]["MACHINE_CONTROLS"]["ServiceBrake"] == 100.0
        assert sum("DM1_OPERATOR" in t for t in ticks) == 8  # 6 on the cycle, 2 on changes
    finally:
        bus.shutdown()


def test_a_library_that_is_not_a_vecu_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(FirmwareError, match="no such firmware library"):
        Firmware(tmp_path / "none.so")
    junk = tmp_path / "junk.so"
    junk.write_bytes(b"\x7fELF not really")
    with pytest.raises(FirmwareError, match="not a loadable library"):
        Firmware(junk)
    src = tmp_path / "other.c"
    src.write_text("int something(void) { return 1; }\n")
    lib = tmp_path / "other.so"
    kit.write_kit(tmp_path / "kit")
    kit.build(tmp_path / "kit", [src], lib)
    with pytest.raises(FirmwareError, match="lacks lb_vecu_api_version"):
        Firmware(lib)


def _wait(predicate: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_the_example_firmware_drives_our_plant_over_the_default_transport(
    example: Path, tmp_path: Path
) -> None:
    """Judged from the bus frames: engine up, moving forward, then standing, the bucket
    raised and lowered again, no lost controls."""
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    bus_args = ["-i", "loaderbus", "-c", str(sock)]
    ready = tmp_path / "vecu.ready"
    env = python_env()
    with BrokerProcess(sock):
        watch = LoaderbusBus(str(sock))
        fields = {
            signals.signal_of(f): f for f in ("engine_speed_rpm", "speed_mps", "bucket_height_m")
        }
        parser = Parser(DB, [*{m for m, _ in fields}, "DM1_VEHICLE"])
        trace: list[tuple[float, float, float, float]] = []  # t, rpm, speed, height
        dtcs: list[tuple[int, int]] = []  # DM1_VEHICLE's first SPN (low, high)
        claims: list[can.Message] = []  # J1939 network management seen
        try:
            vecu = [
                sys.executable,
                "-m",
                "loaderbus.cli",
                "vecu",
                str(example),
                "--node",
                "OPERATOR",
                "--schedule",
                "lockstep",
                *bus_args,
                "--ready-file",
                str(ready),
            ]
            plant = [sys.executable, "-m", "loaderbus.plant_cli", *bus_args, "--schedule",
                     "lockstep", "--duration", "24"]  # fmt: skip
            with running(vecu, env=env) as v:
                _wait(ready.exists, 60, "the virtual ECU")
                with running(plant, env=env) as p:
                    tick = DB.get_message_by_name(contract.SIM_TICK).frame_id
                    k = 0
                    now = {"engine_speed_rpm": 0.0, "speed_mps": 0.0, "bucket_height_m": 0.0}
                    deadline = time.monotonic() + 240
                    while True:
                        msg = watch.recv(0.2)
                        if msg is None:
                            if p.poll() is not None:
                                break
                            assert time.monotonic() < deadline, "the plant did not finish"
                            continue
                        if is_network_frame(msg):
                            claims.append(msg)
                            continue
                        if msg.arbitration_id == tick:
                            k += 1
                            row = (
                                now["engine_speed_rpm"],
                                now["speed_mps"],
                                now["bucket_height_m"],
                            )
                            trace.append((k * contract.tick_period_s(), *row))
                            continue
                        name = parser.update(k * 20_000_000, msg)
                        if name == "DM1_VEHICLE":
                            d = parser.values(name)
                            dtcs.append((int(d["DTC1_SPN_Low"]), int(d["DTC1_SPN_High"])))
                        elif name is not None:
                            for (m, sig), field in fields.items():
                                if m == name:
                                    now[field] = float(parser.values(name)[sig])
                    assert p.returncode == 0, p.communicate()[1]
                v.terminate()
                _, err = v.communicate(timeout=30)
                assert "ticks" in err and "refused" not in err, err
        finally:
            watch.shutdown()

    # the host claimed the OPERATOR's address for the firmware, with its NAME
    operator_sa = contract.source_address("OPERATOR", DB)
    named = [
        m for m in claims
        if j1939.pgn_of(m.arbitration_id) == j1939.PGN_ADDRESS_CLAIMED
        and j1939.source_of(m.arbitration_id) == operator_sa
    ]  # fmt: skip
    assert named and bytes(named[0].data) == j1939.Name.of_node("OPERATOR", DB).to_bytes()
    assert len(trace) >= 24 / contract.tick_period_s() - 1
    rpm = [r[1] for r in trace]
    speed = [r[2] for r in trace]
    height = [r[3] for r in trace]
    assert max(rpm) >= 1200.0  # engine up
    assert max(speed) > 0.5  # moving forward
    assert min(speed) > -0.05  # never backwards
    top = max(range(len(trace)), key=lambda i: height[i])
    assert height[top] > height[0] + 0.5  # the bucket raised
    assert abs(speed[top]) < 0.1  # standing while it was
    assert height[-1] < height[top] - 0.5  # and lowered again
    assert abs(speed[-1]) < 0.05  # held at the end
    first_move = next(i for i, v in enumerate(speed) if v > 0.1)
    assert rpm[first_move] >= 1100.0  # forward only once the engine was up
    assert dtcs and all(dtc == (0, 0) for dtc in dtcs), dtcs  # no CONTROLS_LOST, no DTC
