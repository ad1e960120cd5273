"""J1939 network management, judged by an independent stack: ``can-j1939`` (the
``j1939`` package) as the peer on the same bus.

- every node's NAME (J1939-81) from the DBC, as the independent stack reads it;
- address claim at start, a Request for Address Claimed answered by every node, an
  address conflict settled by NAME both ways;
- a Request for a group a node sends answered, one for any other group NACKed when it
  was addressed to the node and not answered when it was global;
- DM1 with several DTCs over BAM, sent (read by ``can-j1939``) and received (a real
  ECU's multi-fault DM1 reaches the application whole);
- malformed network frames change nothing.

The plant is the real plant application in lock-step, waiting for an acknowledgement
that the test gives (so every frame it sends while it waits is an answer).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import can
import j1939 as peer_stack
import pytest

from bus import j1939
from bus.codec import Packer, Parser
from bus.ecu import EcuRunner, Mode, Role, TickInput
from dbc import contract, workplace
from dbc.diagnostics import DM1_PGN, Dtc, Fault, dm1_faults, dm1_message_of, dm1_payload, dm1_values
from dbc.workplace import Workplace
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

DB = contract.load_database()
_channels = itertools.count()
PLANT_NODES = ["ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE", "SIMULATOR"]
TOOL_SA = 0xF9  # an off-board service tool (J1939 Table B2)
DEADLINE_S = 30.0
#: The first PGN no node of ours sends: engine temperature 1 (ET1).
UNSENT_PGN = 65262
SIM_TICK_PGN = j1939.pgn_of(DB.get_message_by_name(contract.SIM_TICK).frame_id)
ENGINE = contract.source_address("ENGINE", DB)
TRANSMISSION = contract.source_address("TRANSMISSION", DB)
VEHICLE = contract.source_address("VEHICLE", DB)


def _name_fields(node: str) -> dict[str, int]:
    a = contract.node_attribute
    return {
        "identity_number": a(node, "NmJ1939IdentityNumber"),
        "manufacturer_code": a(node, "NmJ1939ManufacturerCode"),
        "ecu_instance": a(node, "NmJ1939ECUInstance"),
        "function_instance": a(node, "NmJ1939FunctionInstance"),
        "function": a(node, "NmJ1939Function"),
        "vehicle_system": a(node, "NmJ1939System"),
        "vehicle_system_instance": a(node, "NmJ1939SystemInstance"),
        "industry_group": a(node, "NmJ1939IndustryGroup"),
        "arbitrary_address_capable": a(node, "NmJ1939AAC"),
    }


def _peer_name(data: bytes | bytearray) -> dict[str, int]:
    n = peer_stack.Name(bytes=list(data))
    return {f: int(getattr(n, f)) for f in _name_fields("ENGINE")}


@pytest.mark.parametrize("node", contract.node_names(DB))
def test_each_nodes_name_reads_as_the_dbc_states_it_in_an_independent_stack(node: str) -> None:
    ours = j1939.Name.of_node(node, DB)
    assert _peer_name(ours.to_bytes()) == _name_fields(node)
    assert peer_stack.Name(**_name_fields(node)).value == ours.value
    assert j1939.Name.from_bytes(ours.to_bytes()) == ours


def test_names_are_distinct_and_out_of_range_fields_refused() -> None:
    values = {j1939.Name.of_node(n, DB).value for n in contract.node_names(DB)}
    assert len(values) == len(contract.node_names(DB))
    with pytest.raises(ValueError, match="function"):
        j1939.Name(identity_number=1, manufacturer_code=1, function=256)
    with pytest.raises(ValueError, match="8 bytes"):
        j1939.Name.from_bytes(b"\x00" * 7)


# --------------------------------------------------------------------------- the bench


class Observer:
    """A third node that only listens: every frame on the bus, in order."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.seen: list[can.Message] = []

    def wait_for(
        self, what: str, pred: Callable[[can.Message], bool], timeout: float = DEADLINE_S
    ) -> can.Message:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            self.seen.append(msg)
            if pred(msg):
                return msg
        raise AssertionError(f"no {what} within {timeout} s")

    def since(self, index: int) -> list[can.Message]:
        return self.seen[index:]


def is_pgn(pgn: int, source: int | None = None) -> Callable[[can.Message], bool]:
    def pred(m: can.Message) -> bool:
        return (
            m.is_extended_id
            and j1939.pgn_of(m.arbitration_id) == pgn
            and (source is None or j1939.source_of(m.arbitration_id) == source)
        )

    return pred


class WaitingPlant:
    """The plant ECU as a lock-step master on its own thread: it runs tick 0 and then
    waits for SIM_TICK_ACK(0) (:meth:`ack` runs the next tick), answering the network
    meanwhile."""

    def __init__(self, channel: str) -> None:
        site = Workplace.from_values(workplace.load_values())
        app = PlantApplication(load_machine(), site, tick_period_s=contract.tick_period_s(DB))
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.runner = EcuRunner(
            self.bus,
            app,
            role=Role.MASTER,
            mode=Mode.LOCKSTEP,
            startup_timeout_s=1e6,
            resend_s=1e6,
        )
        self.packer = Packer(DB)
        self.operator = can.Bus(interface="virtual", channel=channel)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                self.runner.step(timeout_s=0.02)
        except BaseException as exc:  # reported by close()
            self.error = exc

    def ack(self, k: int) -> None:
        self.operator.send(self.packer.pack(contract.SIM_TICK_ACK, {"TickNumber": k}))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.bus.shutdown()
        self.operator.shutdown()
        assert self.error is None, repr(self.error)


class Peer:
    """``can-j1939`` on the bus: an ECU with controller applications."""

    def __init__(self, channel: str) -> None:
        self.ecu = peer_stack.ElectronicControlUnit()
        self.ecu.connect(interface="virtual", channel=channel)
        self.received: list[tuple[int, int, int, bytes]] = []
        self.ecu.subscribe(self._on_message)

    def _on_message(self, priority: int, pgn: int, sa: int, timestamp: float, data: Any) -> None:
        self.received.append((priority, pgn, sa, bytes(data)))

    def tool(self, address: int = TOOL_SA, **name: Any) -> Any:
        """A controller application claiming ``address`` with a NAME (defaults: a
        service tool of industry group 0, identity 77)."""
        fields = {"identity_number": 77, "manufacturer_code": 1, "function": 129, **name}
        ca = self.ecu.add_ca(name=peer_stack.Name(**fields), device_address=address)
        ca.start()
        return ca

    def close(self) -> None:
        self.ecu.disconnect()
        self.ecu.stop()


def until(pred: Callable[[], bool], obs: Observer, what: str, timeout: float = DEADLINE_S) -> None:
    """Wait for ``pred`` (set by another thread), watching the bus meanwhile."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"no {what} within {timeout} s")
        msg = obs.bus.recv(timeout=0.05)
        if msg is not None:
            obs.seen.append(msg)


def wait_state(ca: Any, state: int, obs: Observer) -> None:
    until(lambda: ca.state == state, obs, f"CA state {state} (it is {ca.state})")


@pytest.fixture
def bench() -> Iterator[tuple[WaitingPlant, Peer, Observer]]:
    channel = f"j1939-network-{next(_channels)}"
    obs = Observer(channel)
    plant = WaitingPlant(channel)
    peer = Peer(channel)
    plant.thread.start()
    try:
        yield plant, peer, obs
    finally:
        peer.close()
        plant.close()
        obs.bus.shutdown()


def plant_addresses() -> list[int]:
    return [contract.source_address(n, DB) for n in PLANT_NODES]


# --------------------------------------------------------------------------- claims


def test_the_plant_claims_each_address_with_its_name_before_its_first_frame(
    bench: tuple[WaitingPlant, Peer, Observer],
) -> None:
    _, _, obs = bench
    obs.wait_for("SIM_TICK(0)", is_pgn(SIM_TICK_PGN))
    claims = [m for m in obs.seen if is_pgn(j1939.PGN_ADDRESS_CLAIMED)(m)]
    assert [j1939.source_of(m.arbitration_id) for m in claims] == plant_addresses()
    assert obs.seen[: len(claims)] == claims  # before any other frame
    for node, m in zip(PLANT_NODES, claims, strict=True):
        assert _peer_name(m.data) == _name_fields(node)
        assert j1939.destination_of(m.arbitration_id) == j1939.GLOBAL
        assert m.arbitration_id >> 26 == j1939.PRIORITY_CLAIM


def test_a_request_for_address_claimed_is_answered_by_every_node(
    bench: tuple[WaitingPlant, Peer, Observer],
) -> None:
    plant, peer, obs = bench
    obs.wait_for("SIM_TICK(0)", is_pgn(SIM_TICK_PGN))
    tool = peer.tool()
    wait_state(tool, peer_stack.ControllerApplication.State.NORMAL, obs)
    until(lambda: TOOL_SA in plant.runner.network.claimed, obs, "the plant noting the tool")
    start = len(obs.seen)
    tool.send_request(0, j1939.PGN_ADDRESS_CLAIMED, j1939.GLOBAL)
    for sa in plant_addresses():
        obs.wait_for(f"Address Claimed from 0x{sa:02X}", is_pgn(j1939.PGN_ADDRESS_CLAIMED, sa))
    answered = {
        j1939.source_of(m.arbitration_id)
        for m in obs.since(start)
        if is_pgn(j1939.PGN_ADDRESS_CLAIMED)(m)
    }
    assert set(plant_addresses()) <= answered
    # addressed to one node, only that node answers
    start = len(obs.seen)
    tool.send_request(0, j1939.PGN_ADDRESS_CLAIMED, TRANSMISSION)
    obs.wait_for("the transmission's claim", is_pgn(j1939.PGN_ADDRESS_CLAIMED, TRANSMISSION))
    tool.send_request(0, DM1_PGN, ENGINE)  # a marker: every answer to the first came before
    obs.wait_for("DM1 from the engine", is_pgn(DM1_PGN, ENGINE))
    claims = [m for m in obs.since(start) if is_pgn(j1939.PGN_ADDRESS_CLAIMED)(m)]
    assert [j1939.source_of(m.arbitration_id) for m in claims] == [TRANSMISSION]


def test_requests_are_answered_for_groups_sent_nacked_when_addressed_ignored_when_global(
    bench: tuple[WaitingPlant, Peer, Observer],
) -> None:
    plant, peer, obs = bench
    obs.wait_for("SIM_TICK(0)", is_pgn(SIM_TICK_PGN))
    tool = peer.tool()
    wait_state(tool, peer_stack.ControllerApplication.State.NORMAL, obs)
    # DM1 (1 s cycle) from the transmission: the plant is waiting, so a DM1 now is the answer
    start = len(obs.seen)
    tool.send_request(0, DM1_PGN, TRANSMISSION)
    answer = obs.wait_for("DM1 from the transmission", is_pgn(DM1_PGN, TRANSMISSION))
    assert contract.message_of_frame(DB, answer.arbitration_id, True).name == "DM1_TRANSMISSION"
    # ET1 from the engine, which the engine does not send: NACK to the tool
    tool.send_request(0, UNSENT_PGN, ENGINE)
    nack = obs.wait_for(
        "an Acknowledgment from the engine", is_pgn(j1939.PGN_ACKNOWLEDGMENT, ENGINE)
    )
    assert nack.data[0] == j1939.ACK_NEGATIVE
    assert nack.data[4] == TOOL_SA
    assert int.from_bytes(nack.data[5:8], "little") == UNSENT_PGN
    # the independent stack got it as an acknowledgment (PGN 59392) from the engine
    until(
        lambda: any(
            p == j1939.PGN_ACKNOWLEDGMENT and sa == ENGINE for _, p, sa, _ in peer.received
        ),
        obs,
        "acknowledgment seen by can-j1939",
    )
    # a global request for it: no node answers, no NACK (J1939-21)
    start = len(obs.seen)
    tool.send_request(0, UNSENT_PGN, j1939.GLOBAL)
    tool.send_request(0, DM1_PGN, VEHICLE)  # a marker after it
    obs.wait_for("DM1 from the vehicle", is_pgn(DM1_PGN, VEHICLE))
    after = obs.since(start)
    assert not [m for m in after if is_pgn(j1939.PGN_ACKNOWLEDGMENT)(m)]
    assert not [m for m in after if is_pgn(UNSENT_PGN)(m)]
    stats = plant.runner.network.stats
    assert stats.nacks_sent == 1 and stats.requests_ignored == len(PLANT_NODES)


def test_a_lower_name_takes_an_address_and_the_node_falls_silent(
    bench: tuple[WaitingPlant, Peer, Observer],
) -> None:
    plant, peer, obs = bench
    obs.wait_for("SIM_TICK(0)", is_pgn(SIM_TICK_PGN))
    implement = contract.source_address("IMPLEMENT", DB)
    # industry group 0 < 4: a lower NAME than the plant's implement controller's
    peer.tool(implement, industry_group=0, identity_number=5)
    cannot = obs.wait_for("Cannot Claim", is_pgn(j1939.PGN_ADDRESS_CLAIMED, j1939.NULL))
    assert _peer_name(cannot.data) == _name_fields("IMPLEMENT")
    assert "IMPLEMENT" in plant.runner.network.lost
    # the next tick: every plant frame but the implement's
    start = len(obs.seen)
    plant.ack(0)
    obs.wait_for("SIM_TICK(1)", lambda m: is_pgn(SIM_TICK_PGN)(m) and m.data[2] == 1)
    sources = {j1939.source_of(m.arbitration_id) for m in obs.since(start)}
    assert implement not in sources
    assert {ENGINE, VEHICLE} <= sources  # EEC1 and the pose every tick


def test_a_higher_name_loses_the_address_to_the_plant(
    bench: tuple[WaitingPlant, Peer, Observer],
) -> None:
    plant, peer, obs = bench
    obs.wait_for("SIM_TICK(0)", is_pgn(SIM_TICK_PGN))
    transmission = TRANSMISSION
    rival = peer.tool(transmission, industry_group=7, identity_number=9)  # a higher NAME
    again = obs.wait_for(
        "the transmission's claim again",
        lambda m: (
            is_pgn(j1939.PGN_ADDRESS_CLAIMED, transmission)(m)
            and _peer_name(m.data) == _name_fields("TRANSMISSION")
        ),
    )
    assert again is not None
    wait_state(rival, peer_stack.ControllerApplication.State.CANNOT_CLAIM, obs)
    assert "TRANSMISSION" not in plant.runner.network.lost
    assert plant.runner.network.stats.addresses_lost == 0


# --------------------------------------------------------------------------- BAM


class FaultyVehicle:
    """A vehicle controller with several active faults at once."""

    nodes = ("VEHICLE",)
    receives = ("MACHINE_CONTROLS",)
    done = False
    FAULTS = (
        Dtc.CONTROLS_LOST.fault(),
        Dtc.FOREIGN_SENDER_MACHINE.fault(3),
        Dtc.RECEIVER_COLLISION.fault(2),
    )

    def tick(self, inp: TickInput) -> Mapping[str, Mapping[str, Any]]:
        out: dict[str, Mapping[str, Any]] = {}
        for m in contract.messages_sent_by("VEHICLE", db=DB):
            out[m.name] = {s.name: 0 for s in m.signals if s.name not in ("Checksum", "Counter")}
        out["DM1_VEHICLE"] = dm1_values(self.FAULTS)
        return out


def test_a_dm1_of_several_dtcs_goes_by_bam_and_the_independent_stack_reads_every_one() -> None:
    channel = f"j1939-bam-{next(_channels)}"
    obs = Observer(channel)
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    operator = can.Bus(interface="virtual", channel=channel)
    peer = Peer(channel)
    got: list[tuple[int, list[dict[str, int]]]] = []
    done = threading.Event()
    try:
        listener = peer.tool()
        dm1 = peer_stack.Dm1(listener)

        def on_dm1(sa: int, lamps: dict, dtcs: list, timestamp: float) -> None:
            got.append((sa, dtcs))
            done.set()

        dm1.subscribe(on_dm1)
        wait_state(listener, peer_stack.ControllerApplication.State.NORMAL, obs)
        runner = EcuRunner(
            bus, FaultyVehicle(), role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0
        )
        packer = Packer(DB)
        for k in range(8):
            assert runner.step(0.0)
            operator.send(packer.pack(contract.SIM_TICK_ACK, {"TickNumber": k}))
            obs.wait_for(
                f"SIM_TICK({k})", lambda m, k=k: is_pgn(SIM_TICK_PGN)(m) and m.data[2] == k
            )
        assert done.wait(DEADLINE_S), "can-j1939 reassembled no DM1"
        sa, dtcs = got[0]
        assert sa == VEHICLE
        assert [(d["spn"], d["fmi"], d["oc"]) for d in dtcs] == [
            (f.spn, f.fmi, f.occurrences) for f in FaultyVehicle.FAULTS
        ]
        # on the bus: no single-frame DM1; TP.CM at 0 s, TP.DT packets 50 ms apart or more
        vehicle = VEHICLE
        assert not [m for m in obs.seen if is_pgn(DM1_PGN, vehicle)(m)]
        cm = [m for m in obs.seen if is_pgn(j1939.PGN_TP_CM, vehicle)(m)]
        dt = [m for m in obs.seen if is_pgn(j1939.PGN_TP_DT, vehicle)(m)]
        assert len(cm) == 1 and cm[0].data[0] == j1939.TP_CM_BAM
        assert int.from_bytes(cm[0].data[5:8], "little") == DM1_PGN
        assert [m.data[0] for m in dt] == [1, 2]  # 2 + 3 x 4 = 14 bytes
        times = [0.0, *(m.timestamp for m in dt)]
        assert all(b - a >= j1939.BAM_INTERVAL_S - 1e-9 for a, b in itertools.pairwise(times))
        assert all(m.arbitration_id >> 26 == j1939.PRIORITY_TP for m in (*cm, *dt))
    finally:
        peer.close()
        for b in (obs.bus, bus, operator):
            b.shutdown()


class Dm1Reader:
    """An operator-side application that reads the engine's DM1."""

    nodes = ("OPERATOR",)
    receives = ("DM1_ENGINE",)
    done = False

    def __init__(self) -> None:
        self.faults: list[list[Fault]] = []
        self.event = threading.Event()

    def tick(self, inp: TickInput) -> Mapping[str, Mapping[str, Any]]:
        name = dm1_message_of("ENGINE")
        if inp.received.get(name):
            self.faults.append(dm1_faults(inp.rx.values(name), inp.rx.payload(name)))
            if len(self.faults[-1]) > 1:
                self.event.set()
        out: dict[str, Mapping[str, Any]] = {}
        for m in contract.messages_sent_by("OPERATOR", db=DB):
            out[m.name] = {s.name: 0 for s in m.signals if s.name not in ("Checksum", "Counter")}
        out[dm1_message_of("OPERATOR")] = dm1_values([])
        return out


def test_a_real_ecus_multi_fault_dm1_reaches_the_application_whole() -> None:
    channel = f"j1939-bam-in-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=channel)
    obs = Observer(channel)
    peer = Peer(channel)
    app = Dm1Reader()
    runner = EcuRunner(bus, app, role=Role.FOLLOWER, mode=Mode.REALTIME)
    stop = threading.Event()
    thread = threading.Thread(target=runner.run, args=(stop,), daemon=True)
    sent = [
        {"spn": 100, "fmi": 1, "oc": 4},  # engine oil pressure, low
        {"spn": 110, "fmi": 0, "oc": 1},  # coolant temperature, high
        {"spn": 520199, "fmi": 5, "oc": 2},
    ]
    try:
        engine = peer.tool(ENGINE, function=0, identity_number=3)  # a real engine ECU
        wait_state(engine, peer_stack.ControllerApplication.State.NORMAL, obs)
        peer_stack.Dm1(engine).start_send(
            lambda: ({"pl": 0, "awl": 1, "rsl": 0, "mil": 0}, [dict(d) for d in sent]),
            cycletime=0.2,
        )
        thread.start()
        assert app.event.wait(DEADLINE_S), (
            f"no multi-fault DM1 reached the application: {app.faults}"
        )
        whole = next(f for f in app.faults if len(f) > 1)
        assert [(f.spn, f.fmi, f.occurrences) for f in whole] == [
            (d["spn"], d["fmi"], d["oc"]) for d in sent
        ]
        assert runner.network.stats.bam_received >= 1
        assert runner.parser.stats.total["bad_length"] == 0
    finally:
        stop.set()
        thread.join(timeout=10)
        peer.close()
        bus.shutdown()
        obs.bus.shutdown()


# --------------------------------------------------------------------------- the layer alone


def _layer(nodes: Sequence[str] = ("VEHICLE",)) -> j1939.NetworkLayer:
    return j1939.NetworkLayer(nodes, DB)


def _frame(pgn: int, source: int, data: bytes, dest: int = j1939.GLOBAL) -> can.Message:
    return can.Message(
        arbitration_id=j1939.identifier(6, pgn, source, dest),
        is_extended_id=True,
        data=data,
        dlc=len(data),
        check=False,
    )


def test_a_bam_sent_reassembles_in_another_layer_and_a_late_or_skipped_packet_drops_it() -> None:
    tx, rx = _layer(), _layer(("OPERATOR",))
    payload = bytes(range(40))
    frames = tx.send_long(VEHICLE, DM1_PGN, payload, 0.0)
    for step in range(1, 40):
        frames += tx.due(step * 0.02)
    assert [f.data[0] for f in frames[1:]] == list(range(1, 7))  # 40 bytes: 6 packets
    got = [e for f in frames for e in rx.on_frame(f, f.timestamp).received]
    assert got == [(VEHICLE, DM1_PGN, payload)]
    # a packet skipped: dropped, nothing delivered
    late = [f for f in frames if f.data[0] != 3]
    assert not [e for f in late for e in rx.on_frame(f, f.timestamp).received]
    # a packet more than T1 late: dropped
    got = []
    for i, f in enumerate(frames):
        got += rx.on_frame(f, f.timestamp + (1.0 if i >= 3 else 0.0)).received
    assert got == []
    assert rx.stats.bam_dropped >= 2
    # one BAM at a time per address: the next long group waits (counted)
    tx3 = _layer()
    assert tx3.send_long(VEHICLE, DM1_PGN, payload, 0.0)
    assert tx3.send_long(VEHICLE, DM1_PGN, payload, 0.01) == []
    assert tx3.stats.bam_skipped == 1


@pytest.mark.parametrize(
    "frame",
    [
        _frame(j1939.PGN_REQUEST, TOOL_SA, b"\xca\xfe", VEHICLE),  # request of 2 bytes
        _frame(j1939.PGN_ADDRESS_CLAIMED, VEHICLE, b"\x00" * 5),  # claim of 5 bytes
        _frame(j1939.PGN_TP_CM, ENGINE, bytes([0x20, 0xFF, 0xFF, 0xFF, 0xFF, 0xCA, 0xFE, 0])),
        _frame(j1939.PGN_TP_CM, 0x00, bytes([0x20, 20, 0, 9, 0xFF, 0xCA, 0xFE, 0])),  # 9 != 3
        _frame(j1939.PGN_TP_DT, 0x00, b"\x01" + b"\x00" * 7),  # a packet of no BAM
        _frame(j1939.PGN_TP_CM, 0x00, bytes([0x10, 20, 0, 3, 3, 0xCA, 0xFE, 0]), VEHICLE),  # RTS
    ],
    ids=["short request", "short claim", "huge BAM", "BAM miscounted", "stray DT", "RTS"],
)
def test_malformed_network_frames_change_nothing(frame: can.Message) -> None:
    layer = _layer()
    ev = layer.on_frame(frame, 0.0)
    assert ev.send == [] and ev.resend == [] and ev.received == []
    assert layer.lost == set() and layer._in == {}


def test_our_own_name_echoed_is_no_conflict() -> None:
    layer = _layer()
    name = j1939.Name.of_node("VEHICLE", DB)
    ev = layer.on_frame(_frame(j1939.PGN_ADDRESS_CLAIMED, 0x27, name.to_bytes()), 0.0)
    assert ev.send == [] and layer.lost == set()


def test_dm1_faults_from_a_payload_equal_the_single_frame_for_one_fault() -> None:
    one = [Dtc.ENGINE_STALLED.fault(2)]
    v = dm1_values(one)
    assert dm1_faults(v) == one
    assert dm1_faults(v, None) == one


def test_only_a_reassembled_group_may_be_longer_than_its_frame() -> None:
    faults = list(FaultyVehicle.FAULTS)
    payload = dm1_payload(faults, DB)
    dm1 = DB.get_message_by_name("DM1_VEHICLE")
    parser = Parser(DB, ["DM1_VEHICLE"])
    long_frame = can.Message(
        arbitration_id=dm1.frame_id, data=payload, dlc=len(payload), is_fd=True, check=False
    )
    assert parser.update(0, long_frame) is None  # a frame that long off a bus: bad length
    assert parser.stats.total["bad_length"] == 1
    whole = _layer(("OPERATOR",)).delivered(VEHICLE, DM1_PGN, payload, 0.0)
    assert whole is not None and parser.update(0, whole) == "DM1_VEHICLE"
    assert parser.payload("DM1_VEHICLE") == payload
    assert dm1_faults(parser.values("DM1_VEHICLE"), parser.payload("DM1_VEHICLE")) == faults
    # the next single frame replaces it: one fault, no payload
    single = Packer(DB).pack("DM1_VEHICLE", dm1_values(faults[:1]))
    assert parser.update(1, single) == "DM1_VEHICLE" and parser.payload("DM1_VEHICLE") is None
    assert dm1_faults(parser.values("DM1_VEHICLE"), None) == faults[:1]


class ChangingVehicle(FaultyVehicle):
    """CONTROLS_LOST at ticks 10-19 and from 75, RECEIVER_COLLISION at 30-39 (20 ms)."""

    def tick(self, inp: TickInput) -> Mapping[str, Mapping[str, Any]]:
        out = dict(super().tick(inp))
        k = inp.tick
        faults = []
        if 10 <= k < 20 or k >= 75:
            faults.append(Dtc.CONTROLS_LOST.fault())
        if 30 <= k < 40:
            faults.append(Dtc.RECEIVER_COLLISION.fault())
        out["DM1_VEHICLE"] = dm1_values(faults)
        return out


def test_dm1_goes_on_a_change_of_a_dtc_at_most_once_a_second_per_dtc_besides_its_cycle() -> None:
    channel = f"j1939-dm1-change-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    obs = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    operator = can.Bus(interface="virtual", channel=channel)
    try:
        runner = EcuRunner(
            bus, ChangingVehicle(), role=Role.MASTER, mode=Mode.LOCKSTEP, clock=lambda: 0
        )
        packer = Packer(DB)
        for k in range(110):
            assert runner.step(0.0)
            operator.send(packer.pack(contract.SIM_TICK_ACK, {"TickNumber": k}))
        dm1 = DB.get_message_by_name("DM1_VEHICLE")
        sent = []
        while (m := obs.recv(0.0)) is not None:
            if contract.message_of_frame(DB, m.arbitration_id, True) is dm1:
                spn = dm1_faults(dm1.decode(m.data, decode_choices=False))
                sent.append((round(m.timestamp / contract.tick_period_s(DB)), [f.spn for f in spn]))
    finally:
        for b in (bus, obs, operator):
            b.shutdown()
    lost, hit = int(Dtc.CONTROLS_LOST), int(Dtc.RECEIVER_COLLISION)
    assert sent == [
        (0, []),  # the cycle (1 s = 50 ticks)
        (10, [lost]),  # a DTC active: at once
        # tick 20: CONTROLS_LOST inactive again, 0.2 s after its last change: it waits
        (30, [hit]),  # another DTC's change goes at once (and carries the first's)
        # tick 40: the collision over, 0.2 s after its change: it waits for the cycle
        (50, []),
        (80, [lost]),  # active at 75, a second after its change went out (tick 30)
        (100, [lost]),  # the cycle
    ]


def test_a_dm1_change_during_a_bam_goes_once_the_bam_is_done() -> None:
    """A third DTC becomes active while the BAM of the first two is still going: its DM1
    cannot start a second BAM from that address (J1939-21), so it waits, and goes as soon
    as the first BAM ends, not on the next 1 s cycle (nor never, for a short fault)."""
    db = contract.load_database()
    net = j1939.NetworkLayer(["VEHICLE"], db)
    packer = Packer(db)
    two = dm1_values([Dtc.CONTROLS_LOST.fault(), Dtc.RECEIVER_COLLISION.fault()])
    three = dm1_values([*two.faults, Dtc.OPERATOR_RESTARTED.fault()])
    name = "DM1_VEHICLE"
    sent: list[tuple[float, int]] = []  # (time, DTCs) of each BAM started

    def send(values: Any, t: float) -> None:
        for frame in net.frames_of(packer, name, values, t):
            if j1939.pgn_of(frame.arbitration_id) == j1939.PGN_TP_CM:
                sent.append((t, len(values.faults)))

    send(two, 0.0)  # its cycle: the BAM of two DTCs starts
    assert net.dm1_on_change({name: two}, [name], 0.0) == []
    t, period = 0.0, 0.02
    while t < 0.9:  # ticks of 20 ms, the BAM's packets going out 50 ms apart
        t = round(t + period, 6)
        net.due(t)
        for extra in net.dm1_on_change({name: three}, [], t):
            send(three, t)
            assert extra == name
    assert sent[0] == (0.0, 2)
    assert len(sent) == 2 and sent[1][1] == 3
    # the BAM of two DTCs has 2 packets after its TP.CM, 50 ms apart: it ends by 0.1 s
    assert 0.1 <= sent[1][0] <= 0.1 + period + 1e-9
    assert net.stats.bam_skipped == 0
