"""J1939 network management for an ECU: address claim (J1939-81), Request and
Acknowledgment (J1939-21), and the transport protocol's broadcast (BAM) for a group longer
than one frame (J1939-21 TP.CM / TP.DT), sending and receiving.

Machine-agnostic: the nodes, their addresses and NAMEs come from the DBC (each node's
``NmStationAddress`` and ``NmJ1939*`` attributes), and the groups a node answers a Request
for are the DBC messages it sends. One :class:`NetworkLayer` per ECU; the runner
(:class:`bus.ecu.EcuRunner`) and the bus-less co-simulation hand it every frame that
:func:`is_network_frame` and send what it returns, so both give the same frames.

What a node does (the DBC's comment states it for a firmware engineer):

- at start it sends Address Claimed (PGN 60928) from each of its addresses with its NAME;
  a Request for Address Claimed is answered the same way;
- another NAME claiming one of its addresses: the lower NAME wins (J1939-81); winning,
  the node claims again; losing (our nodes are not arbitrary-address capable), it sends
  Cannot Claim (from the null address) and sends nothing more from that address;
- a Request (PGN 59904) for a group the node sends is answered at once (the runner packs
  the message again); addressed to the node for any other group, it is NACKed
  (Acknowledgment, PGN 59392, control byte 1); a global request for a group the node
  does not send is not answered;
- a group longer than 8 bytes (DM1 with two DTCs or more) is broadcast with BAM: TP.CM
  at once, TP.DT packets :data:`BAM_INTERVAL_S` apart, priority 7; a BAM received is
  reassembled and handed back whole; one whose next packet is more than
  :data:`BAM_TIMEOUT_S` late, or out of sequence, is dropped and counted;
- another node that claims again, with the same NAME, the address it already holds, when
  nobody asked (no Request for Address Claimed from another address in the last
  :data:`REQUEST_WINDOW_S`) and nobody contended it (no other NAME at that address in
  that time), has restarted: a node claims at power-up and otherwise only when asked or
  challenged. Its address is handed up (:attr:`NetworkEvents.restarted`), so that the
  application never carries on with a peer that is not the one it was. A restarted node
  that first asks for the claims from the null address looks like a service tool's scan
  and is not told apart; its peers still see its other signs (ticks, time, state).

Receiving a BAM is :class:`BamReceiver` (pure: frames and times in, groups out, no bus),
and a group as its DBC message is :func:`reassembled_frame`: the network layer and the
log reader (:mod:`bus.mcaplog.transport`) both use them, so a log reads a multi-DTC DM1
exactly as a live receiver does.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
from cantools.database.can import Database

from bus.codec import Reassembled
from dbc import contract
from dbc.diagnostics import DM1_PGN, Dm1Values, dm1_payload

log = logging.getLogger(__name__)

PGN_ACKNOWLEDGMENT = 0xE800  # 59392
PGN_REQUEST = 0xEA00  # 59904
PGN_TP_DT = 0xEB00  # 60160
PGN_TP_CM = 0xEC00  # 60416
PGN_ADDRESS_CLAIMED = 0xEE00  # 60928
#: The network-management groups a :class:`NetworkLayer` handles (never a DBC message).
NETWORK_PGNS = frozenset(
    (PGN_ACKNOWLEDGMENT, PGN_REQUEST, PGN_TP_DT, PGN_TP_CM, PGN_ADDRESS_CLAIMED)
)

GLOBAL = 0xFF
NULL = 0xFE
PRIORITY_CLAIM = 6
PRIORITY_ACK = 6
PRIORITY_TP = 7  # J1939-21: TP.CM and TP.DT of a broadcast
TP_CM_BAM = 0x20
TP_CM_ABORT = 0xFF
ACK_NEGATIVE = 1
#: J1939-21: a BAM's packets go 50..200 ms apart; the sender uses the shortest.
BAM_INTERVAL_S = 0.050
#: J1939-21 T1: a receiver drops a BAM whose next packet is this late.
BAM_TIMEOUT_S = 0.750
#: J1939-21's T3 (1.25 s): how long a requester waits for the answer to a Request. A claim
#: that follows a Request for Address Claimed within it is an answer, not a restart.
REQUEST_WINDOW_S = 1.25
#: J1939-73: one state change of a DTC is sent at most this often (s).
DM1_CHANGE_INTERVAL_S = 1.0
#: The largest group TP carries: 255 packets of 7 bytes.
TP_MAX_BYTES = 255 * 7


# --------------------------------------------------------------------------- identifiers


pgn_of = contract.pgn_of_id


def destination_of(can_id: int) -> int:
    """The destination of a PDU1 identifier; :data:`GLOBAL` for PDU2 (broadcast)."""
    pf = (can_id >> 16) & 0xFF
    return (can_id >> 8) & 0xFF if pf < 240 else GLOBAL


def source_of(can_id: int) -> int:
    return can_id & 0xFF


def identifier(priority: int, pgn: int, source: int, destination: int = GLOBAL) -> int:
    """The 29-bit identifier of ``pgn`` from ``source`` (to ``destination`` for PDU1)."""
    pf = (pgn >> 8) & 0xFF
    ps = destination if pf < 240 else pgn & 0xFF
    return ((priority & 7) << 26) | ((pgn >> 16) & 0x3) << 24 | pf << 16 | ps << 8 | source


def is_network_frame(msg: can.Message) -> bool:
    """A J1939 network-management frame (claim, request, acknowledgment, TP)."""
    return bool(msg.is_extended_id) and pgn_of(msg.arbitration_id) in NETWORK_PGNS


# --------------------------------------------------------------------------- NAME


@dataclass(frozen=True)
class Name:
    """A J1939-81 NAME: 64 bits, lower value wins an address."""

    identity_number: int
    manufacturer_code: int
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 255
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: bool = False

    #: (field, first bit, bits): J1939-81's layout, least significant first.
    LAYOUT = (
        ("identity_number", 0, 21),
        ("manufacturer_code", 21, 11),
        ("ecu_instance", 32, 3),
        ("function_instance", 35, 5),
        ("function", 40, 8),
        ("vehicle_system", 49, 7),
        ("vehicle_system_instance", 56, 4),
        ("industry_group", 60, 3),
        ("arbitrary_address_capable", 63, 1),
    )

    def __post_init__(self) -> None:
        for name, _, bits in self.LAYOUT:
            value = int(getattr(self, name))
            if not 0 <= value < (1 << bits):
                raise ValueError(f"NAME {name} {value} outside 0..{(1 << bits) - 1}")

    @property
    def value(self) -> int:
        return sum(int(getattr(self, n)) << first for n, first, _ in self.LAYOUT)

    def to_bytes(self) -> bytes:
        return self.value.to_bytes(8, "little")

    @classmethod
    def from_bytes(cls, data: bytes | bytearray) -> Name:
        if len(data) != 8:
            raise ValueError(f"a NAME has 8 bytes, not {len(data)}")
        v = int.from_bytes(bytes(data), "little")
        f = {n: (v >> first) & ((1 << bits) - 1) for n, first, bits in cls.LAYOUT}
        return cls(
            identity_number=f["identity_number"],
            manufacturer_code=f["manufacturer_code"],
            ecu_instance=f["ecu_instance"],
            function_instance=f["function_instance"],
            function=f["function"],
            vehicle_system=f["vehicle_system"],
            vehicle_system_instance=f["vehicle_system_instance"],
            industry_group=f["industry_group"],
            arbitrary_address_capable=bool(f["arbitrary_address_capable"]),
        )

    @classmethod
    def of_node(cls, node: str, db: Database | None = None) -> Name:
        """The NAME a DBC node's ``NmJ1939*`` attributes give it."""

        def attr(a: str) -> int:
            return contract.node_attribute(node, a, db)

        return cls(
            identity_number=attr("NmJ1939IdentityNumber"),
            manufacturer_code=attr("NmJ1939ManufacturerCode"),
            ecu_instance=attr("NmJ1939ECUInstance"),
            function_instance=attr("NmJ1939FunctionInstance"),
            function=attr("NmJ1939Function"),
            vehicle_system=attr("NmJ1939System"),
            vehicle_system_instance=attr("NmJ1939SystemInstance"),
            industry_group=attr("NmJ1939IndustryGroup"),
            arbitrary_address_capable=bool(attr("NmJ1939AAC")),
        )


# --------------------------------------------------------------------------- the layer


@dataclass
class NetworkStats:
    """Counters of one :class:`NetworkLayer`."""

    claims_sent: int = 0
    claims_seen: int = 0  # Address Claimed from other NAMEs
    claims_again: int = 0  # a NAME claimed again its address, unasked: it restarted
    addresses_lost: int = 0  # our addresses taken by a lower NAME
    requests_answered: int = 0
    nacks_sent: int = 0
    requests_ignored: int = 0  # global requests for groups we do not send
    bam_sent: int = 0
    bam_received: int = 0
    bam_dropped: int = 0  # timed out, out of sequence, or malformed
    bam_skipped: int = 0  # a long group due while the previous BAM was still going


@dataclass
class NetworkEvents:
    """What a received network frame asks of the ECU: frames to send now, DBC messages
    to send again now (a Request answered), groups reassembled from a BAM
    ``(source address, pgn, payload)``, and the addresses of other nodes that restarted
    (claimed again unasked, see the module doc)."""

    send: list[can.Message] = field(default_factory=list)
    resend: list[str] = field(default_factory=list)
    received: list[tuple[int, int, bytes]] = field(default_factory=list)
    restarted: list[int] = field(default_factory=list)


@dataclass
class _BamOut:
    source: int
    packets: list[bytes]
    next_s: float
    sent: int = 0


@dataclass
class _BamIn:
    pgn: int
    size: int
    packets: int
    last_s: float
    data: bytearray = field(default_factory=bytearray)
    expected: int = 1


class BamCounts(Protocol):
    """Where a :class:`BamReceiver` counts (:class:`NetworkStats` has both)."""

    bam_received: int
    bam_dropped: int


@dataclass
class BamStats:
    """Counters of a :class:`BamReceiver` of its own."""

    bam_received: int = 0
    bam_dropped: int = 0  # timed out, out of sequence, malformed, aborted or cut short


class BamReceiver:
    """The receiving side of J1939-21's broadcast (BAM), one BAM at a time per source
    address: TP.CM_BAM opens it, TP.DT packets 1, 2, ... fill it, the last one hands the
    group back whole. A packet out of sequence or more than :data:`BAM_TIMEOUT_S` (T1)
    after the one before, a TP.CM Abort, or a new TP.CM_BAM from that address drops it
    (counted); a malformed TP.CM_BAM is dropped at once. TP.CM/TP.DT to a destination
    (RTS/CTS) and packets of no BAM are not taken.

    Pure: times (seconds) are passed in, no clock, no bus. :class:`NetworkLayer` receives
    with one; the log reader (:mod:`bus.mcaplog.transport`) with another.
    """

    def __init__(self, stats: BamCounts | None = None) -> None:
        self.stats: BamCounts = stats if stats is not None else BamStats()
        #: The BAMs being received, by source address.
        self.pending: dict[int, _BamIn] = {}

    def on_frame(self, can_id: int, data: bytes, t_s: float) -> tuple[int, int, bytes] | None:
        """Take one frame of 29-bit id ``can_id`` received at ``t_s``: the group
        ``(source address, pgn, payload)`` its BAM completes, else None (any other
        frame: None, nothing changes)."""
        pgn, source, dest = pgn_of(can_id), source_of(can_id), destination_of(can_id)
        if pgn == PGN_TP_CM:
            self.on_cm(source, dest, data, t_s)
        elif pgn == PGN_TP_DT:
            return self.on_dt(source, dest, data, t_s)
        return None

    def on_cm(self, source: int, dest: int, data: bytes, t_s: float) -> None:
        """A TP.CM from ``source`` to ``dest``."""
        if len(data) != 8 or dest != GLOBAL:
            return  # RTS/CTS (destination specific) is not taken
        control = data[0]
        if control == TP_CM_ABORT:
            if self.pending.pop(source, None) is not None:
                self.stats.bam_dropped += 1
            return
        if control != TP_CM_BAM:
            return
        size = data[1] | data[2] << 8
        packets = data[3]
        pgn = int.from_bytes(data[5:8], "little")
        if not (8 < size <= TP_MAX_BYTES and packets == -(-size // 7)):
            self.stats.bam_dropped += 1
            log.warning("BAM from 0x%02X: %d bytes in %d packets, dropped", source, size, packets)
            return
        if self.pending.pop(source, None) is not None:
            self.stats.bam_dropped += 1  # a new BAM ends the one before
        self.pending[source] = _BamIn(pgn, size, packets, t_s)

    def on_dt(
        self, source: int, dest: int, data: bytes, t_s: float
    ) -> tuple[int, int, bytes] | None:
        """A TP.DT from ``source`` to ``dest``: the group it completes, else None."""
        bam = self.pending.get(source)
        if bam is None or dest != GLOBAL:
            return None
        if len(data) != 8 or data[0] != bam.expected or t_s - bam.last_s > BAM_TIMEOUT_S:
            del self.pending[source]
            self.stats.bam_dropped += 1
            log.warning(
                "BAM of PGN %d from 0x%02X dropped at packet %d", bam.pgn, source, bam.expected
            )
            return None
        bam.data += data[1:]
        bam.expected += 1
        bam.last_s = t_s
        if bam.expected > bam.packets:
            del self.pending[source]
            self.stats.bam_received += 1
            return (source, bam.pgn, bytes(bam.data[: bam.size]))
        return None

    def expire(self, t_s: float) -> None:
        """Drop the BAMs being received whose next packet is overdue at ``t_s``."""
        for source, bam in list(self.pending.items()):
            if t_s - bam.last_s > BAM_TIMEOUT_S:
                del self.pending[source]
                self.stats.bam_dropped += 1


def reassembled_frame(
    db: Database, source: int, pgn: int, payload: bytes, t_s: float
) -> Reassembled | None:
    """A group reassembled from a BAM as the one long frame of its DBC message (the
    parser takes it: :attr:`bus.codec.MessageCodec.multipacket`), None if ``db`` has no
    such message from that address."""
    m = contract.message_of_frame(db, identifier(PRIORITY_CLAIM, pgn, source), True)
    if m is None:
        return None
    return Reassembled(
        timestamp=t_s,
        arbitration_id=m.frame_id,
        is_extended_id=True,
        data=payload,
        dlc=len(payload),
        check=False,
    )


class _Packer(Protocol):
    def pack(self, name: str, values: Mapping[str, Any], timestamp: float = 0.0) -> can.Message: ...


class NetworkLayer:
    """The J1939 network management of one ECU's ``nodes`` (DBC node names)."""

    def __init__(self, nodes: Iterable[str], db: Database | None = None) -> None:
        self.db = db or contract.load_database()
        self.nodes = list(dict.fromkeys(nodes))
        self.address = {n: contract.source_address(n, self.db) for n in self.nodes}
        self.name = {n: Name.of_node(n, self.db) for n in self.nodes}
        self._node_at = {sa: n for n, sa in self.address.items()}
        #: (source address, pgn) -> the DBC message a node sends there (Request answers).
        self._answers: dict[tuple[int, int], str] = {}
        #: message name -> (source address, pgn) of the DBC messages our nodes send.
        self._sent: dict[str, tuple[int, int]] = {}
        for m in contract.messages_sent_by(*self.nodes, db=self.db):
            if m.is_extended_frame:
                where = (source_of(m.frame_id), pgn_of(m.frame_id))
                if contract.is_cyclic(m):  # an authenticator (bus.secoc) has no answer
                    self._answers[where] = m.name
                self._sent[m.name] = where
        #: DM1 on change (J1939-73): the DTCs each DM1 last went with, and when an
        #: on-change DM1 last went.
        self._dm1_names = [n for n in self._sent if is_dm1(self.db, n)]
        self._dm1_sent: dict[str, frozenset[tuple[int, int]]] = {}
        #: DM1s that could not go this tick (their BAM would start while one from their
        #: address is still going): their change is not sent yet
        self._dm1_unsent: set[str] = set()
        self._dm1_change_s: dict[tuple[str, tuple[int, int]], float] = {}
        self.lost: set[str] = set()
        #: Addresses other nodes claimed: address -> NAME.
        self.claimed: dict[int, Name] = {}
        #: When a Request for Address Claimed last came from each requester, and when
        #: another NAME last claimed each address (the claims they explain are no restart).
        self._claims_asked: dict[int, float] = {}
        self._contended: dict[int, float] = {}
        self.stats = NetworkStats()
        self._out: dict[int, _BamOut] = {}
        #: BAM reception, counted in :attr:`stats`; ``_in`` its BAMs under way.
        self._rx = BamReceiver(self.stats)
        self._in = self._rx.pending

    # ----------------------------------------------------------------- sending
    def may_send(self, source: int) -> bool:
        """False for an address this ECU lost in an address claim."""
        node = self._node_at.get(source)
        return node is None or node not in self.lost

    def frames_of(
        self, packer: _Packer, name: str, values: Mapping[str, Any], t_s: float
    ) -> list[can.Message]:
        """The frames that send DBC message ``name`` now: none from an address lost in a
        claim; a DM1 of two or more DTCs (:class:`~dbc.diagnostics.Dm1Values`) as the
        TP.CM of a BAM (its packets follow from :meth:`due`); else the one packed frame."""
        where = self._sent.get(name)
        if where is not None:
            if self.lost and not self.may_send(where[0]):
                return []
            if type(values) is Dm1Values and len(values.faults) > 1:
                payload = dm1_payload(values.faults, self.db)
                frames = self.send_long(where[0], where[1], payload, t_s)
                if not frames and name in self._dm1_names:
                    self._dm1_unsent.add(name)
                return frames
        return [packer.pack(name, values, timestamp=t_s)]

    def dm1_on_change(
        self, values: Mapping[str, Mapping[str, Any]], due: Iterable[str], t_s: float
    ) -> list[str]:
        """The DM1 messages to send now besides those ``due``: J1939-73 sends a DM1 when
        a DTC becomes active or inactive, not only on its 1 s cycle, and at most one state
        change per DTC a second (a DTC that flickers faster waits for the next allowed
        tick or the cycle; another DTC's change goes at once). A DM1 that goes by BAM waits
        while a BAM from its address is still going (J1939-21: one at a time), and its
        change counts as sent only once it went."""
        due = set(due)
        out = []
        unsent, self._dm1_unsent = self._dm1_unsent, set()
        for name in self._dm1_names:
            v = values.get(name)
            if type(v) is not Dm1Values:
                continue
            now = frozenset((f.spn, f.fmi) for f in v.faults)
            before = self._dm1_sent.get(name, now)
            changed = now ^ before
            busy = len(v.faults) > 1 and self._sent[name][0] in self._out
            if name in due:
                if name not in unsent:
                    self._note_dm1(name, now, changed, t_s)
            elif (
                changed
                and not busy
                and any(
                    t_s - self._dm1_change_s.get((name, dtc), -DM1_CHANGE_INTERVAL_S)
                    >= DM1_CHANGE_INTERVAL_S - 1e-9
                    for dtc in changed
                )
            ):
                out.append(name)
                self._note_dm1(name, now, changed, t_s)
        return out

    def _note_dm1(
        self,
        name: str,
        now: frozenset[tuple[int, int]],
        changed: frozenset[tuple[int, int]],
        t_s: float,
    ) -> None:
        self._dm1_sent[name] = now
        for dtc in changed:
            self._dm1_change_s[(name, dtc)] = t_s

    def delivered(self, source: int, pgn: int, payload: bytes, t_s: float) -> Reassembled | None:
        """A group reassembled from a BAM as the one long frame of its DBC message (the
        parser takes it: :attr:`bus.codec.MessageCodec.multipacket`), None if the DBC has
        no such message from that address (:func:`reassembled_frame`)."""
        return reassembled_frame(self.db, source, pgn, payload, t_s)

    def claims(self, t_s: float, nodes: Iterable[str] | None = None) -> list[can.Message]:
        """Address Claimed of ``nodes`` (default: all that hold their address)."""
        out = []
        for n in self.nodes if nodes is None else nodes:
            if n in self.lost:
                continue
            out.append(self._claim_frame(self.address[n], self.name[n], t_s))
        return out

    def _claim_frame(self, source: int, name: Name, t_s: float) -> can.Message:
        self.stats.claims_sent += 1
        return _frame(identifier(PRIORITY_CLAIM, PGN_ADDRESS_CLAIMED, source), name.to_bytes(), t_s)

    def send_long(self, source: int, pgn: int, payload: bytes, t_s: float) -> list[can.Message]:
        """Start a BAM of ``payload`` (9..1785 bytes) from ``source``: the TP.CM to send
        now ([] while the previous BAM from that address is still going, counted)."""
        if not 8 < len(payload) <= TP_MAX_BYTES:
            raise ValueError(f"BAM carries 9..{TP_MAX_BYTES} bytes, not {len(payload)}")
        if source in self._out:
            self.stats.bam_skipped += 1
            return []
        n = -(-len(payload) // 7)
        padded = bytes(payload) + b"\xff" * (n * 7 - len(payload))
        packets = [bytes([i + 1]) + padded[i * 7 : i * 7 + 7] for i in range(n)]
        self._out[source] = _BamOut(source, packets, t_s + BAM_INTERVAL_S - 1e-9)
        self.stats.bam_sent += 1
        cm = bytes([TP_CM_BAM, len(payload) & 0xFF, len(payload) >> 8, n, 0xFF]) + pgn.to_bytes(
            3, "little"
        )
        return [_frame(identifier(PRIORITY_TP, PGN_TP_CM, source), cm, t_s)]

    def due(self, t_s: float) -> list[can.Message]:
        """The TP.DT packets due by ``t_s`` (at most one per BAM and call)."""
        out = []
        for source, bam in list(self._out.items()):
            if t_s < bam.next_s:
                continue
            out.append(
                _frame(identifier(PRIORITY_TP, PGN_TP_DT, source), bam.packets[bam.sent], t_s)
            )
            bam.sent += 1
            bam.next_s = t_s + BAM_INTERVAL_S - 1e-9
            if bam.sent == len(bam.packets):
                del self._out[source]
        return out

    # ----------------------------------------------------------------- receiving
    def on_frame(self, msg: can.Message, t_s: float) -> NetworkEvents:
        """Handle one network frame (:func:`is_network_frame`) received at ``t_s``."""
        ev = NetworkEvents()
        can_id = msg.arbitration_id
        pgn, source, dest = pgn_of(can_id), source_of(can_id), destination_of(can_id)
        data = bytes(msg.data)
        if pgn == PGN_ADDRESS_CLAIMED:
            self._on_claim(source, data, t_s, ev)
        elif pgn == PGN_REQUEST:
            self._on_request(source, dest, data, t_s, ev)
        elif pgn == PGN_TP_CM:
            self._on_tp_cm(source, dest, data, t_s)
        elif pgn == PGN_TP_DT:
            self._on_tp_dt(source, dest, data, t_s, ev)
        return ev  # an Acknowledgment needs nothing of us

    def _on_claim(self, source: int, data: bytes, t_s: float, ev: NetworkEvents) -> None:
        if len(data) != 8:
            return
        name = Name.from_bytes(data)
        node = self._node_at.get(source)
        if node is None or node in self.lost:
            if source != NULL:
                self._other_claim(source, name, t_s, ev)
            return
        ours = self.name[node]
        if name == ours:
            return  # our own claim echoed by a gateway: nothing to settle
        self.stats.claims_seen += 1
        if ours.value < name.value:
            log.warning(
                "address 0x%02X claimed by NAME 0x%016X: ours (0x%016X) is lower, claimed again",
                source,
                name.value,
                ours.value,
            )
            ev.send.append(self._claim_frame(source, ours, t_s))
            return
        log.error(
            "address 0x%02X (%s) lost to NAME 0x%016X (ours 0x%016X): cannot claim, "
            "%s sends nothing more",
            source,
            node,
            name.value,
            ours.value,
            node,
        )
        self.lost.add(node)
        self.claimed[source] = name
        self.stats.addresses_lost += 1
        self._out.pop(source, None)
        ev.send.append(self._claim_frame(NULL, ours, t_s))  # Cannot Claim

    def _other_claim(self, source: int, name: Name, t_s: float, ev: NetworkEvents) -> None:
        """Another node's claim of ``source``: noted, and its restart told (module doc)."""
        self.stats.claims_seen += 1
        before = self.claimed.get(source)
        self.claimed[source] = name
        if before != name:
            if before is not None:
                self._contended[source] = t_s  # a contest: the defence that follows is none
            return
        if self._within(self._contended.get(source), t_s) or any(
            self._within(t, t_s) for r, t in self._claims_asked.items() if r != source
        ):
            return  # an answer to a Request, or the defence of a contested address
        self.stats.claims_again += 1
        log.warning(
            "address 0x%02X claimed again by its NAME 0x%016X, unasked: that node restarted",
            source,
            name.value,
        )
        ev.restarted.append(source)

    @staticmethod
    def _within(since: float | None, t_s: float) -> bool:
        return since is not None and 0.0 <= t_s - since <= REQUEST_WINDOW_S

    def _on_request(
        self, requester: int, dest: int, data: bytes, t_s: float, ev: NetworkEvents
    ) -> None:
        if len(data) < 3:
            return
        pgn = int.from_bytes(data[:3], "little")
        if pgn == PGN_ADDRESS_CLAIMED:  # whoever it is for: the claims that follow answer it
            self._claims_asked[requester] = t_s
        targets = (
            [n for n in self.nodes if n not in self.lost]
            if dest == GLOBAL
            else [n for n in self.nodes if self.address[n] == dest and n not in self.lost]
        )
        for node in targets:
            sa = self.address[node]
            if pgn == PGN_ADDRESS_CLAIMED:
                ev.send.append(self._claim_frame(sa, self.name[node], t_s))
                self.stats.requests_answered += 1
            elif (sa, pgn) in self._answers:
                ev.resend.append(self._answers[(sa, pgn)])
                self.stats.requests_answered += 1
            elif dest != GLOBAL:
                nack = bytes([ACK_NEGATIVE, 0xFF, 0xFF, 0xFF, requester]) + pgn.to_bytes(
                    3, "little"
                )
                ev.send.append(_frame(identifier(PRIORITY_ACK, PGN_ACKNOWLEDGMENT, sa), nack, t_s))
                self.stats.nacks_sent += 1
            else:
                self.stats.requests_ignored += 1

    def _on_tp_cm(self, source: int, dest: int, data: bytes, t_s: float) -> None:
        self._rx.on_cm(source, dest, data, t_s)

    def _on_tp_dt(self, source: int, dest: int, data: bytes, t_s: float, ev: NetworkEvents) -> None:
        group = self._rx.on_dt(source, dest, data, t_s)
        if group is not None:
            ev.received.append(group)

    def expire(self, t_s: float) -> None:
        """Drop the BAMs being received whose next packet is overdue."""
        self._rx.expire(t_s)


def is_dm1(db: Database, name: str) -> bool:
    m = db.get_message_by_name(name)
    return bool(m.is_extended_frame) and pgn_of(m.frame_id) == DM1_PGN


def _frame(can_id: int, data: bytes, t_s: float) -> can.Message:
    return can.Message(
        timestamp=t_s, arbitration_id=can_id, is_extended_id=True, data=data, dlc=len(data)
    )
