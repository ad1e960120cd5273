"""The optional authenticated mode (``bus/secoc.py``, ``--secoc-key``): the MAC against
RFC 4493, the freshness rule, a keyed session that does what an unkeyed one does, forged,
replayed and tampered frames refused before the parser, a key on one side only, key-file
errors on the command lines, and two ECU processes over the broker with a key."""

from __future__ import annotations

import itertools
import re
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from helpers.processes import python_env, run, running, wait_until
from hypothesis import given
from hypothesis import strategies as st

from bus import e2e
from bus.codec import Packer, Parser, Value, message_codecs
from bus.ecu import EcuRunner, Mode, Role
from bus.secoc import (
    KEY_BYTES,
    Authenticator,
    Verdict,
    Verifier,
    cmac,
    data_to_authenticate,
    reconstruct,
    truncate,
)
from bus.transports.broker import BrokerProcess
from bus.transports.lbus import LoaderbusBus
from dbc import contract
from dbc.diagnostics import Dtc
from dbc.signals import controls_from_values, controls_to_messages
from dbc.vectors import Controls
from dbc.workplace import Workplace, load_values
from loaderbus.session import FrameRecord, SessionResult, run_session
from operator_ecu.ecu import OperatorApplication
from operator_ecu.params import load_operator
from plant_ecu.ecu import PlantApplication, WatchdogState
from plant_ecu.params import load_machine

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
PERIOD_NS = round(PERIOD_S * 1e9)
KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
OTHER_KEY = bytes.fromhex("f0e0d0c0b0a090807060504030201000")
MC = "MACHINE_CONTROLS"
AUTHENTICATED = {m.name for m in contract.authenticated_messages(DB)}
CODECS = message_codecs(DB)
_channels = itertools.count()

# --------------------------------------------------------------------------- the MAC

RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172a"
    "ae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52ef"
    "f69f2445df4f9b17ad2b417be66c3710"
)


@pytest.mark.parametrize(
    ("length", "mac"),
    [
        (0, "bb1d6929e95937287fa37d129b756746"),
        (16, "070a16b46b4d4144f79bdd9dd04a287c"),
        (40, "dfa66747de9ae63030ca32611497c827"),
        (64, "51f0bebf7e3b9d92fc49741779363cfe"),
    ],
)
def test_cmac_gives_the_rfc_4493_test_vectors(length: int, mac: str) -> None:
    assert cmac(RFC_KEY, RFC_MESSAGE[:length]) == bytes.fromhex(mac)


def test_truncation_keeps_the_leftmost_bits() -> None:
    mac = cmac(RFC_KEY, b"")
    assert truncate(mac, 24) == 0xBB1D69
    assert truncate(mac, 128) == int.from_bytes(mac, "big")


# --------------------------------------------------------------------------- freshness


def test_freshness_is_rebuilt_across_the_16_bit_wrap() -> None:
    assert reconstruct(0, 1, 16) == 1
    assert reconstruct(0xFFFE, 0xFFFF, 16) == 0xFFFF
    assert reconstruct(0xFFFF, 0x0000, 16) == 0x1_0000
    assert reconstruct(0xFFFF, 0x0003, 16) == 0x1_0003  # frames lost across the wrap
    assert reconstruct(0x1_2345, 0x2346, 16) == 0x1_2346
    # the same low bits again (a replay of the last frame) go to the next epoch
    assert reconstruct(0x1_2345, 0x2345, 16) == 0x2_2345


@given(st.integers(min_value=0, max_value=2**40), st.integers(min_value=0, max_value=0xFFFF))
def test_rebuilt_freshness_is_always_greater_than_the_last(last: int, received: int) -> None:
    fv = reconstruct(last, received, 16)
    assert fv > last
    assert fv & 0xFFFF == received  # it carries the bits received
    assert fv - last <= 1 << 16  # within the acceptance window


# --------------------------------------------------------------------------- a session


def _session(key: bytes | None) -> SessionResult:
    return run_session(
        load_machine(), load_operator(), load_values(), cycles=1, max_sim_time_s=8.0, secoc_key=key
    )


def _name(f: FrameRecord) -> str:
    m = contract.message_of_frame(DB, f.arbitration_id, f.is_extended_id)
    return "" if m is None else str(m.name)


@pytest.fixture(scope="module")
def sessions() -> tuple[SessionResult, SessionResult]:
    return _session(None), _session(KEY)


def test_a_keyed_session_does_bit_for_bit_what_an_unkeyed_one_does(
    sessions: tuple[SessionResult, SessionResult],
) -> None:
    plain, keyed = sessions
    assert plain.status.phase != "WAITING_FOR_MACHINE"  # the operator did work
    assert not any(_name(f).startswith(contract.SECOC_PREFIX) for f in plain.frames)
    # every frame but the authenticators identical, in the same order, on the same tick
    assert [f for f in keyed.frames if not _name(f).startswith(contract.SECOC_PREFIX)] == (
        plain.frames
    )
    assert (keyed.status, keyed.ticks, keyed.sim_time_s) == (
        plain.status,
        plain.ticks,
        plain.sim_time_s,
    )
    assert keyed.plant.auth_failed == keyed.operator.auth_failed == 0
    assert plain.plant.auth_failed == plain.operator.auth_failed == 0


def test_each_protected_frame_follows_its_own_authenticator(
    sessions: tuple[SessionResult, SessionResult],
) -> None:
    _, keyed = sessions
    freshness: dict[str, int] = dict.fromkeys(AUTHENTICATED, 0)
    protected = 0
    for before, f in itertools.pairwise(keyed.frames):
        name = _name(f)
        if name not in AUTHENTICATED:
            continue
        protected += 1
        m = DB.get_message_by_name(name)
        assert _name(before) == contract.SECOC_PREFIX + m.senders[0], name
        assert before.arbitration_id & 0xFF == f.arbitration_id & 0xFF  # one sender
        codec = CODECS[_name(before)]
        raws = codec.decode_raw(before.data)
        auth = {n: raws[i] for n, i in codec.index.items()}
        assert auth["LinkPgn"] == (f.arbitration_id >> 8) & 0xFF
        assert auth["LinkCounter"] == f.data[1] & 0x0F
        freshness[name] += 1  # +1 per frame of the group, from 1
        assert auth["Freshness"] == freshness[name] & 0xFFFF
        data_id = contract.e2e_data_id(m)
        assert data_id is not None
        mac = cmac(KEY, data_to_authenticate(data_id, f.data, freshness[name]))
        assert auth["Mac"] == truncate(mac, 24)
    authenticators = [f for f in keyed.frames if _name(f).startswith(contract.SECOC_PREFIX)]
    assert protected == len(authenticators) > 0
    assert all(freshness.values()), freshness  # every authenticated group was sent


# --------------------------------------------------------------------------- attacks


@pytest.fixture
def plant() -> Iterator[EcuRunner]:
    """A keyed lock-step plant runner, fed frames by hand through its ``parse``."""
    bus = can.Bus(interface="virtual", channel=f"secoc-{next(_channels)}")
    try:
        app = PlantApplication(
            load_machine(), Workplace.from_values(load_values()), tick_period_s=PERIOD_S
        )
        yield EcuRunner(
            bus, app, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0, db=DB, secoc_key=KEY
        )
    finally:
        bus.shutdown()


def _controls(throttle: float) -> dict[str, Value]:
    return dict(controls_to_messages(Controls(throttle=throttle))[MC])


def _throttle(runner: EcuRunner) -> float:
    return round(controls_from_values(runner.parser.values).throttle, 3)


def _forge(throttle: float, counter: int) -> can.Message:
    """What an attacker who has the DBC sends: its values, the alive counter the receiver
    expects and a right E2E CRC (both public)."""
    frame = Packer(DB).pack(MC, _controls(throttle))
    data_id = contract.e2e_data_id(DB.get_message_by_name(MC))
    assert data_id is not None
    data = bytearray(frame.data)
    e2e.protect(data_id, data, counter)
    frame.data = data
    return frame


def _sign(signer: Authenticator, frame: can.Message) -> can.Message:
    auth = signer.authenticate(frame)
    assert auth is not None
    return auth


def _next_counter(frame: can.Message) -> int:
    return e2e.next_counter(frame.data[1] & 0x0F)


def _e2e_alone_takes(*frames: can.Message) -> bool:
    """Whether a parser without the authenticated mode takes the last of ``frames``."""
    parser = Parser(DB, [MC])
    return [parser.update(0, f) for f in frames][-1] == MC


def test_a_forged_frame_with_good_e2e_but_no_authenticator_is_refused(plant: EcuRunner) -> None:
    tx = Packer(DB)
    signer = Authenticator(KEY, tx)
    genuine = tx.pack(MC, _controls(0.3))
    assert plant.parse(0, _sign(signer, genuine)) is None  # kept for its frame
    assert plant.parse(0, genuine) == MC
    assert _throttle(plant) == 0.3
    forged = _forge(0.9, _next_counter(genuine))
    assert _e2e_alone_takes(genuine, forged)  # its CRC and counter would pass
    assert plant.parse(0, forged) is None
    assert plant.stats.auth_failed == 1
    assert plant.verifier is not None and plant.verifier.counts["no_authenticator"] == 1
    assert _throttle(plant) == 0.3  # never reached the parser
    # with an authenticator made with another key: the MAC does not fit
    impostor = Authenticator(OTHER_KEY, Packer(DB))
    forged = _forge(0.9, _next_counter(genuine))
    assert plant.parse(0, _sign(impostor, forged)) is None
    assert plant.parse(0, forged) is None
    assert plant.verifier.counts["bad_mac"] == 1 and plant.stats.auth_failed == 2
    assert _throttle(plant) == 0.3
    assert plant.parser.stats.messages[MC]["accepted"] == 1


def test_a_replayed_pair_is_refused_as_replayed(plant: EcuRunner) -> None:
    tx = Packer(DB)
    signer = Authenticator(KEY, tx)
    recorded: list[tuple[can.Message, can.Message]] = []
    for throttle in (0.1, 0.2, 0.3, 0.4):
        frame = tx.pack(MC, _controls(throttle))
        pair = (_sign(signer, frame), frame)
        recorded.append(pair)
        assert plant.parse(0, pair[0]) is None and plant.parse(0, pair[1]) == MC
    assert _throttle(plant) == 0.4
    for auth, frame in (recorded[0], recorded[-1]):  # an old pair, and the last one again
        assert plant.parse(0, auth) is None
        assert plant.parse(0, frame) is None
    assert plant.verifier is not None and plant.verifier.counts["replayed"] == 2
    assert plant.stats.auth_failed == 2
    assert _throttle(plant) == 0.4
    # the sender goes on: its next frame is taken
    frame = tx.pack(MC, _controls(0.5))
    assert plant.parse(0, _sign(signer, frame)) is None
    assert plant.parse(0, frame) == MC and _throttle(plant) == 0.5


def test_a_tampered_byte_fails_the_mac_and_leaves_the_genuine_frame_its_authenticator(
    plant: EcuRunner,
) -> None:
    tx = Packer(DB)
    signer = Authenticator(KEY, tx)
    frame = tx.pack(MC, _controls(0.3))
    auth = _sign(signer, frame)
    data_id = contract.e2e_data_id(DB.get_message_by_name(MC))
    assert data_id is not None
    tampered = bytearray(frame.data)
    tampered[3] ^= 0x01  # one bit of one signal, the E2E CRC made right again
    e2e.protect(data_id, tampered, frame.data[1] & 0x0F)
    assert plant.parse(0, auth) is None
    assert (
        plant.parse(
            0, can.Message(arbitration_id=frame.arbitration_id, is_extended_id=True, data=tampered)
        )
        is None
    )
    assert plant.verifier is not None and plant.verifier.counts["bad_mac"] == 1
    assert plant.parser.stats.messages[MC]["accepted"] == 0
    assert plant.parse(0, frame) == MC  # the genuine frame still verifies
    # a tampered MAC in the authenticator (its own CRC made right again)
    frame = tx.pack(MC, _controls(0.4))
    auth = _sign(signer, frame)
    data = bytearray(auth.data)
    data[7] ^= 0x80
    codec = Packer(DB).codec(contract.SECOC_PREFIX + "OPERATOR")
    assert codec.data_id is not None
    e2e.protect(codec.data_id, data, auth.data[1] & 0x0F)
    assert (
        plant.parse(
            0, can.Message(arbitration_id=auth.arbitration_id, is_extended_id=True, data=data)
        )
        is None
    )
    assert plant.parse(0, frame) is None
    assert plant.verifier.counts["bad_mac"] == 2 and plant.stats.auth_failed == 2
    assert _throttle(plant) == 0.3


def test_an_authenticator_too_old_for_its_frame_does_not_count() -> None:
    tx = Packer(DB)
    signer = Authenticator(KEY, tx)
    verifier = Verifier(KEY, DB, max_age_ns=PERIOD_NS)
    frame = tx.pack(MC, _controls(0.3))
    auth = _sign(signer, frame)
    assert verifier.check(0, auth) is Verdict.AUTHENTICATOR
    assert verifier.check(PERIOD_NS + 1, frame) is Verdict.NO_AUTHENTICATOR
    assert verifier.refused == 1


# --------------------------------------------------------------------------- one side keyed


class ManualClock:
    def __init__(self) -> None:
        self.t_ns = 10**12

    def __call__(self) -> int:
        return self.t_ns


@pytest.fixture
def buses() -> Iterator[list[can.BusABC]]:
    channel = f"secoc-rt-{next(_channels)}"
    out = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    yield out
    for b in out:
        b.shutdown()


def _realtime_pair(
    buses: list[can.BusABC], plant_key: bytes | None, operator_key: bytes | None
) -> tuple[EcuRunner, EcuRunner, ManualClock]:
    """Plant and operator in real time on one hand-advanced clock."""
    clock = ManualClock()
    site = Workplace.from_values(load_values())
    plant = EcuRunner(
        buses[0],
        PlantApplication(load_machine(), site, tick_period_s=PERIOD_S),
        role=Role.MASTER,
        mode=Mode.REALTIME,
        clock=clock,
        db=DB,
        secoc_key=plant_key,
    )
    operator = EcuRunner(
        buses[1],
        OperatorApplication(load_operator(), site, db=DB),
        role=Role.FOLLOWER,
        mode=Mode.REALTIME,
        clock=clock,
        db=DB,
        secoc_key=operator_key,
    )
    return plant, operator, clock


def _run(plant: EcuRunner, operator: EcuRunner, clock: ManualClock, seconds: float) -> None:
    for _ in range(round(seconds / PERIOD_S)):
        clock.t_ns += PERIOD_NS
        assert plant.step()
        assert operator.step()


def _plant_faults(app: PlantApplication) -> set[int]:
    """The SPNs the plant reports in its DM1s."""
    return {f.spn for faults in app.report().faults.values() for f in faults}


def _accepted(runner: EcuRunner, names: set[str]) -> int:
    stats = runner.parser.stats.messages
    return sum(stats[n]["accepted"] for n in names if n in stats)


@pytest.mark.parametrize("keyed", ["plant", "operator"])
def test_a_key_on_one_side_only_lets_no_protected_frame_through(
    buses: list[can.BusABC], keyed: str
) -> None:
    plant, operator, clock = _realtime_pair(
        buses, KEY if keyed == "plant" else None, KEY if keyed == "operator" else None
    )
    _run(plant, operator, clock, 3.0)
    receiver = plant if keyed == "plant" else operator
    assert receiver.stats.auth_failed > 0
    assert _accepted(receiver, AUTHENTICATED) == 0
    if keyed == "plant":  # the controls never taken: the safe state, CONTROLS_LOST
        assert isinstance(plant.app, PlantApplication)
        assert plant.app.watchdog.state is WatchdogState.SAFE
        assert plant.app.controls == plant.app.safe
        assert Dtc.CONTROLS_LOST in _plant_faults(plant.app)
    else:  # the machine's state never taken: waiting for the machine
        assert isinstance(operator.app, OperatorApplication)
        assert operator.app.status.phase == "WAITING_FOR_MACHINE"
        assert not operator.app.state.seen


@pytest.mark.parametrize("unkeyed", ["operator", "plant"])
def test_a_sender_that_loses_the_key_drives_the_receiver_to_its_watchdog(
    buses: list[can.BusABC], unkeyed: str
) -> None:
    plant, operator, clock = _realtime_pair(buses, KEY, KEY)
    assert isinstance(plant.app, PlantApplication)
    assert isinstance(operator.app, OperatorApplication)
    _run(plant, operator, clock, 3.0)
    assert plant.app.watchdog.state is WatchdogState.ACTIVE
    assert operator.app.state.seen and not operator.app.state.lost
    assert plant.stats.auth_failed == operator.stats.auth_failed == 0
    sender, receiver = (operator, plant) if unkeyed == "operator" else (plant, operator)
    sender.authenticator = None  # from now on it sends its frames without authenticators
    _run(plant, operator, clock, PERIOD_S)  # the receiver takes what was sent before
    before = _accepted(receiver, AUTHENTICATED)
    _run(plant, operator, clock, 2.0)
    assert receiver.stats.auth_failed > 0
    assert _accepted(receiver, AUTHENTICATED) == before  # none taken since
    if unkeyed == "operator":
        assert plant.app.watchdog.state is WatchdogState.SAFE
        assert Dtc.CONTROLS_LOST in _plant_faults(plant.app)
    else:
        assert operator.app.state.lost
        assert Dtc.MACHINE_STATE_LOST in {f.spn for f in operator.app.faults()}


# --------------------------------------------------------------------------- command lines


def _key_file(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    path = tmp_path / "secoc.key"
    path.write_text(text)
    path.chmod(mode)
    return path


BAD_KEYS = {
    "missing": (None, 0o600, "no such file"),
    "open mode": ("00" * KEY_BYTES + "\n", 0o644, "mode 644"),
    "not hex": ("zz" * KEY_BYTES + "\n", 0o600, "not hexadecimal"),
    "wrong length": ("00" * (KEY_BYTES - 1) + "\n", 0o600, "30 hex digits"),
}


def _bad_key_path(tmp_path: Path, case: str) -> tuple[Path, str]:
    text, mode, says = BAD_KEYS[case]
    path = tmp_path / "absent.key" if text is None else _key_file(tmp_path, text, mode)
    return path, says


def _assert_one_line(result: object, says: str) -> None:
    code, err = result.returncode, result.stderr  # type: ignore[attr-defined]
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "--secoc-key" in lines[0] and says in lines[0], err
    assert "Traceback" not in err


@pytest.mark.parametrize("case", list(BAD_KEYS))
def test_plant_ecu_refuses_a_bad_key_file_in_one_line(tmp_path: Path, case: str) -> None:
    path, says = _bad_key_path(tmp_path, case)
    argv = [sys.executable, "-m", "loaderbus.plant_cli", "-i", "virtual", "--duration", "0.1"]
    _assert_one_line(run([*argv, "--secoc-key", str(path)], timeout=60), says)


def test_operator_ecu_and_loaderbus_run_refuse_a_bad_key_file(tmp_path: Path) -> None:
    path, says = _bad_key_path(tmp_path, "open mode")
    argv = [sys.executable, "-m", "loaderbus.operator_cli", "-i", "virtual", "--duration", "0.1"]
    _assert_one_line(run([*argv, "--secoc-key", str(path)], timeout=60), says)
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "loaderbus.cli", "run", "-q", "--out", str(out)]
    _assert_one_line(run([*argv, "--secoc-key", str(path)], timeout=60), says)
    assert not out.exists()  # nothing started


# --------------------------------------------------------------------------- two processes


def test_two_ecu_processes_with_a_key_in_lockstep_over_the_broker(tmp_path: Path) -> None:
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    key = _key_file(tmp_path, KEY.hex() + "\n")
    seconds = 4.0
    ticks = round(seconds / PERIOD_S)
    common = [
        *("-i", "loaderbus", "-c", str(sock), "--schedule", "lockstep", "-v"),
        *("--secoc-key", str(key)),
    ]
    py, env = sys.executable, python_env()
    ready = {n: tmp_path / f"{n}.ready" for n in ("op", "plant")}
    tick_id = DB.get_message_by_name(contract.SIM_TICK).frame_id
    verifier = Verifier(KEY, DB, max_age_ns=10**9)  # a bystander with the key
    verdicts: list[Verdict] = []
    sim_ticks = 0
    with BrokerProcess(sock) as broker:
        watch = LoaderbusBus(str(sock))
        try:

            def read(until: float) -> None:
                nonlocal sim_ticks
                while time.monotonic() < until and (msg := watch.recv(0.02)) is not None:
                    verdicts.append(verifier.check(time.monotonic_ns(), msg))
                    sim_ticks += msg.arbitration_id == tick_id

            operator = [py, "-m", "loaderbus.operator_cli", *common]
            plant = [py, "-m", "loaderbus.plant_cli", *common, "--duration", str(seconds)]
            with running([*operator, "--ready-file", str(ready["op"])], env=env) as op:
                wait_until(ready["op"].exists, 60, "the operator")
                plant_argv = [
                    *plant,
                    "--lockstep-timeout",
                    "30",
                    "--ready-file",
                    str(ready["plant"]),
                ]
                with running(plant_argv, env=env) as pl:

                    def plant_done() -> bool:
                        read(time.monotonic() + 0.2)
                        return pl.poll() is not None

                    wait_until(plant_done, 60, "the plant to run its seconds", poll=0)
                    _, plant_err = pl.communicate(timeout=10)
                read(time.monotonic() + 0.5)  # what is still queued
                op.send_signal(signal.SIGTERM)  # a service: stopped by a signal, exit 0
                _, op_err = op.communicate(timeout=30)
        finally:
            watch.shutdown()
        assert broker.running()
    assert pl.returncode == 0, plant_err
    assert op.returncode == 0, op_err
    refused = r"stopped after (\d+) ticks: .*, (\d+) refused by authentication"
    for err, least in ((plant_err, ticks), (op_err, ticks - 1)):
        stopped = re.search(refused, err)
        assert stopped is not None, err
        assert int(stopped.group(1)) >= least and int(stopped.group(2)) == 0, err
        assert "refused by authentication (" not in err  # no refusal was logged
    # the bystander with the key verified every protected frame it saw
    assert sim_ticks >= ticks
    assert verdicts.count(Verdict.VERIFIED) >= 2 * ticks  # SIM_TICK and its ACK at least
    assert not [v for v in verdicts if v.refused]
