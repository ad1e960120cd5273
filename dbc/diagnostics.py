"""Diagnostics: the trouble codes loaderbus reports, and DM1 as the DBC defines it.

SPNs are in the J1939 proprietary range 520192..524287; the FMI of each is named by its
DBC value-table name (``DTC1_FMI``), so the numbers come from the DBC, not from here.

DM1 carries an SPN (19 bits) split into ``DTC1_SPN_Low`` (16 bits) and
``DTC1_SPN_High`` (3 bits): :func:`split_spn` and :func:`join_spn`. Each node has its own
DM1 message (:func:`dm1_message_of`, from the DBC's senders); :func:`dm1_values` and
:func:`dm1_faults` put a node's active faults into its signals and back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from typing import Any

from cantools.database.can import Database

from dbc.contract import load_database


@dataclass
class Fault:
    """One active diagnostic trouble code, as DM1 carries it."""

    spn: int
    fmi: int
    occurrences: int = 1


#: J1939's range of manufacturer-assigned (proprietary) SPNs.
PROPRIETARY_SPN_MIN = 520192
PROPRIETARY_SPN_MAX = 524287
#: SPN 0 in DM1 means "no active fault".
NO_FAULT_SPN = 0
#: Largest SPN a DM1 DTC can carry (19 bits).
SPN_MAX = (1 << 19) - 1


class Dtc(IntEnum):
    """loaderbus's proprietary SPNs, with the FMI (DBC value name) each is reported with
    and the DBC node whose DM1 carries it: the one list of the codes (the README's table
    is generated from it, ``loaderbus dbc --markdown``).

    ``Dtc.CONTROLS_LOST.fmi_name == "ABNORMAL_UPDATE_RATE"``,
    ``Dtc.CONTROLS_LOST.node == "VEHICLE"`` (in DM1_VEHICLE);
    ``Dtc.CONTROLS_LOST.fault()`` is the :class:`Fault` to put in DM1.
    """

    fmi_name: str
    node: str
    description: str

    def __new__(cls, spn: int, fmi_name: str, node: str, description: str) -> Dtc:
        obj = int.__new__(cls, spn)
        obj._value_ = spn
        obj.fmi_name = fmi_name
        obj.node = node
        obj.description = description
        return obj

    #: Plant watchdog: MACHINE_CONTROLS/BJM1 invalid or stale; the machine is in its safe
    #: state (throttle to idle, brake on, levers neutral) until valid controls return.
    CONTROLS_LOST = (
        520192,
        "ABNORMAL_UPDATE_RATE",
        "VEHICLE",
        "machine controls lost (invalid or stale): safe state",
    )
    #: Operator side: the machine's state frames, once received, are invalid or stale.
    MACHINE_STATE_LOST = (
        520193,
        "ABNORMAL_UPDATE_RATE",
        "OPERATOR",
        "machine state lost (invalid or stale): operator waits",
    )
    #: The machine touches the load receiver.
    RECEIVER_COLLISION = (
        520194,
        "CONDITION_EXISTS",
        "VEHICLE",
        "machine in contact with the receiver",
    )
    #: The machine (not its bucket) has driven into the pile.
    MACHINE_IN_PILE = (520195, "CONDITION_EXISTS", "VEHICLE", "machine body in the pile")
    # 520196-520198 were reserved for relief-valve and overload codes that nothing ever
    # reported; they stay unassigned rather than be reused with another meaning.
    #: The engine has stalled (dragged below its stall speed); it restarts when the operator
    #: holds neutral, the service brake, a released throttle and centred levers (the
    #: start interlock).
    ENGINE_STALLED = (
        520199,
        "BELOW_NORMAL_MOST_SEVERE",
        "ENGINE",
        "engine stalled: restart with neutral, brake, throttle released, levers centred",
    )

    #: Operator side: the machine it drives was restarted (its simulated time ran back, or
    #: a machine node claimed its address again unasked, J1939-81) or jumped (a pose
    #: further than it can move in the time passed); the operator held neutral and the
    #: brakes and starts its cycle again from what it sees.
    MACHINE_RESTARTED = (
        520200,
        "ERRATIC",
        "OPERATOR",
        "machine restarted or its pose jumped: operator stopped, starts its cycle again",
    )

    #: Plant watchdog: MACHINE_CONTROLS arrives from two senders (one alive counter, two
    #: payloads): the plant obeys neither, safe state, until one watchdog timeout after.
    SECOND_CONTROLLER = (
        520201,
        "RECEIVED_NETWORK_DATA_IN_ERROR",
        "VEHICLE",
        "two senders of machine controls: safe state, neither obeyed",
    )

    #: Plant: a frame with one of the machine's own source addresses (engine,
    #: transmission, implement, vehicle, simulator) came from another sender: an impostor
    #: or a second node with its address. Reported while such frames come and one
    #: watchdog timeout after.
    FOREIGN_SENDER_MACHINE = (
        520202,
        "RECEIVED_NETWORK_DATA_IN_ERROR",
        "VEHICLE",
        "another sender uses one of the machine's source addresses",
    )
    #: Operator side: a frame with the operator's own source address came from another
    #: sender (a second operator, an impostor). Reported while such frames come and
    #: ``supervision.foreign_hold`` after.
    FOREIGN_SENDER_OPERATOR = (
        520203,
        "RECEIVED_NETWORK_DATA_IN_ERROR",
        "OPERATOR",
        "another sender uses the operator's source address",
    )

    #: Implement controller: BJM1's levers (no CRC) disagree with their echo in the
    #: E2E-protected MACHINE_CONTROLS for ``ecu.lever_check_ticks`` ticks: the levers are
    #: held neutral (an impostor's BJM1 moves no bucket). Reported a watchdog timeout after.
    BJM1_IMPLAUSIBLE = (
        520204,
        "RECEIVED_NETWORK_DATA_IN_ERROR",
        "IMPLEMENT",
        "BJM1 levers disagree with their echo in MACHINE_CONTROLS: levers held neutral",
    )

    #: Plant in a remaining-bus simulation (``plant-ecu --without NODE``): a machine node
    #: the plant no longer simulates, expected on the bus, sent none of its cyclic
    #: messages valid for ``ecu.watchdog_timeout``; a missing transmission controller
    #: leaves the gearbox in neutral. Cleared when the node's messages return.
    EXTERNAL_NODE_LOST = (
        520205,
        "ABNORMAL_UPDATE_RATE",
        "VEHICLE",
        "a machine node expected on the bus (plant-ecu --without) is silent",
    )

    #: Plant: the operator's node claimed its address again unasked (J1939-81: it
    #: restarted). Its controls are not obeyed for one watchdog timeout (safe state), so
    #: nothing it sent before its restart is carried over; reported meanwhile.
    OPERATOR_RESTARTED = (
        520206,
        "ERRATIC",
        "VEHICLE",
        "the operator's node restarted (claimed its address again): safe state",
    )

    #: Operator side (:mod:`operator_ecu.supervision`): the machine reported a collision;
    #: the operator stopped (neutral, brakes) and gave up (NO_PROGRESS). Active from then on.
    OPERATOR_COLLISION_STOP = (
        520207,
        "CONDITION_EXISTS",
        "OPERATOR",
        "the machine reported a collision: operator stopped and gave up",
    )
    #: Operator side: full throttle in gear with the brake released and the machine
    #: standing for ``supervision.push_time`` outside the pile: stopped, gave up.
    OPERATOR_PUSHING = (
        520208,
        "CONDITION_EXISTS",
        "OPERATOR",
        "full throttle in gear at standstill: operator stopped and gave up",
    )
    #: Operator side: no phase change for ``session.stall_time``: stopped, gave up.
    OPERATOR_NO_PROGRESS = (
        520209,
        "CONDITION_EXISTS",
        "OPERATOR",
        "no phase change for session.stall_time: operator stopped and gave up",
    )

    @property
    def fmi(self) -> int:
        """The FMI number (from the DBC's ``DTC1_FMI`` value table)."""
        return fmi_number(self.fmi_name)

    def fault(self, occurrences: int = 1) -> Fault:
        """This DTC as an active :class:`Fault`."""
        return Fault(spn=int(self), fmi=self.fmi, occurrences=occurrences)


class HeldFault:
    """A trouble code reported while its condition is seen and ``hold`` after the last
    sighting (``now`` and ``hold`` in one unit of the caller's: ns or s); ``episodes``
    counts how often it began, DM1's occurrence count."""

    def __init__(self, dtc: Dtc, hold: float) -> None:
        self.dtc = dtc
        self.hold = hold
        self.episodes = 0
        self._until: float | None = None

    def update(self, now: float, seen: bool) -> None:
        if seen:
            if self._until is None:
                self.episodes += 1
            self._until = now + self.hold
        elif self._until is not None and now >= self._until:
            self._until = None

    @property
    def active(self) -> bool:
        return self._until is not None

    def fault(self) -> Fault | None:
        """The DM1 fault while active, else None."""
        return self.dtc.fault(occurrences=min(self.episodes, 126)) if self.active else None


@lru_cache(maxsize=4)
def _fmi_table(db: Database) -> dict[str, int]:
    msg = next(m for m in db.messages if m.name.startswith("DM1_"))
    choices: Mapping[Any, Any] = msg.get_signal_by_name("DTC1_FMI").choices or {}
    return {str(name): int(raw) for raw, name in choices.items()}


def fmi_number(name: str, db: Database | None = None) -> int:
    """The FMI number of a DBC ``DTC1_FMI`` value name; ValueError if unknown."""
    table = _fmi_table(db or load_database())
    try:
        return table[name]
    except KeyError:
        raise ValueError(f"no FMI named {name!r} in the DBC") from None


def fmi_name(number: int, db: Database | None = None) -> str | None:
    """The DBC value name of an FMI number, None if the table has none."""
    for name, raw in _fmi_table(db or load_database()).items():
        if raw == number:
            return name
    return None


def split_spn(spn: int) -> tuple[int, int]:
    """``(low 16 bits, high 3 bits)`` of an SPN, as DM1's DTC carries them."""
    if not 0 <= spn <= SPN_MAX:
        raise ValueError(f"SPN {spn} outside 0..{SPN_MAX}")
    return spn & 0xFFFF, spn >> 16


def join_spn(low: int, high: int) -> int:
    """The SPN of DM1's ``DTC1_SPN_Low`` and ``DTC1_SPN_High``."""
    if not (0 <= low <= 0xFFFF and 0 <= high <= 0x7):
        raise ValueError(f"SPN parts out of range: low {low}, high {high}")
    return low | (high << 16)


def is_proprietary(spn: int) -> bool:
    return PROPRIETARY_SPN_MIN <= spn <= PROPRIETARY_SPN_MAX


def describe(spn: int) -> str:
    """A short text for an SPN: loaderbus's own description, or ``"SPN n"``."""
    if spn == NO_FAULT_SPN:
        return "no active fault"
    dtc = dtc_of(spn)
    return f"SPN {spn}" if dtc is None else dtc.description


def dtc_of(spn: int) -> Dtc | None:
    """The loaderbus :class:`Dtc` with this SPN, None for any other SPN."""
    member = Dtc._value2member_map_.get(spn)
    return member if isinstance(member, Dtc) else None


def fault(dtc: Dtc, occurrences: int = 1) -> Fault:
    """``dtc`` as an active :class:`Fault` (its SPN and FMI)."""
    return dtc.fault(occurrences)


# --- DM1 ------------------------------------------------------------------------------------

SignalValues = dict[str, float | int | str]

#: J1939-73's DM1 group; a DM1 of two or more DTCs is longer than a frame and goes by TP.
DM1_PGN = 65226
#: Bytes of a DM1 payload: 2 of lamps, then 4 per DTC.
DM1_HEAD_BYTES = 2
DM1_DTC_BYTES = 4


class Dm1Values(dict[str, float | int | str]):
    """DM1 signals (the first DTC, as the DBC's frame defines it) that also carry every
    active fault: the runtime sends a DM1 of two or more DTCs by BAM
    (:func:`dm1_payload`)."""

    faults: tuple[Fault, ...] = ()


def dm1_values(faults: Sequence[Fault]) -> Dm1Values:
    """DM1 signals for a node's active faults: the first one (amber lamp on), or none;
    all of them in ``.faults``.

    No fault: SPN 0, FMI 0, occurrence count 0, every lamp off.
    """
    if faults:
        first = faults[0]
        low, high = split_spn(first.spn)
        fmi, occurrences, amber = first.fmi, min(max(first.occurrences, 0), 126), "ON"
    else:
        low, high, fmi, occurrences, amber = 0, 0, 0, 0, "OFF"
    out = Dm1Values(
        ProtectLampStatus="OFF",
        AmberWarningLampStatus=amber,
        RedStopLampStatus="OFF",
        MalfunctionIndicatorLampStatus="OFF",
        DTC1_SPN_Low=low,
        DTC1_FMI=fmi,
        DTC1_SPN_High=high,
        DTC1_OccurrenceCount=occurrences,
        DTC1_SPN_ConversionMethod=0,
    )
    out.faults = tuple(faults)
    return out


def _dm1_layout(db: Database | None) -> Any:
    return next(m for m in (db or load_database()).messages if m.name.startswith("DM1_"))


def dm1_payload(faults: Sequence[Fault], db: Database | None = None) -> bytes:
    """The DM1 payload of ``faults`` as TP carries it: the lamps (2 bytes; the second,
    flash, not available) and 4 bytes per DTC, each laid out as the DBC's DTC1."""
    msg = _dm1_layout(db)
    out = bytearray()
    for i, f in enumerate(faults):
        frame = msg.encode(dm1_values([f]), scaling=True, strict=False)
        if i == 0:
            out += bytes([frame[0], 0xFF])
        out += frame[DM1_HEAD_BYTES : DM1_HEAD_BYTES + DM1_DTC_BYTES]
    return bytes(out)


def dm1_faults(v: Mapping[str, Any], payload: bytes | None = None) -> list[Fault]:
    """The active faults a DM1 message carries ([] for SPN 0): the first from its
    signals ``v``, or every one of a ``payload`` reassembled from TP."""
    if payload is not None and len(payload) > 8:
        return _payload_faults(payload)
    spn = join_spn(int(v["DTC1_SPN_Low"]), int(v["DTC1_SPN_High"]))
    if spn == 0:
        return []
    fmi = v["DTC1_FMI"]
    number = fmi_number(fmi) if isinstance(fmi, str) else int(fmi)
    return [Fault(spn=spn, fmi=number, occurrences=int(v["DTC1_OccurrenceCount"]))]


def _payload_faults(payload: bytes) -> list[Fault]:
    msg = _dm1_layout(None)
    out = []
    n = (len(payload) - DM1_HEAD_BYTES) // DM1_DTC_BYTES
    for i in range(n):
        start = DM1_HEAD_BYTES + i * DM1_DTC_BYTES
        frame = payload[:DM1_HEAD_BYTES] + payload[start : start + DM1_DTC_BYTES] + b"\xff\xff"
        v = msg.decode(frame, decode_choices=False, scaling=True)
        spn = join_spn(int(v["DTC1_SPN_Low"]), int(v["DTC1_SPN_High"]))
        if spn != NO_FAULT_SPN:
            out.append(
                Fault(spn=spn, fmi=int(v["DTC1_FMI"]), occurrences=int(v["DTC1_OccurrenceCount"]))
            )
    return out


@lru_cache(maxsize=1)
def _dm1_messages() -> dict[str, str]:
    out: dict[str, str] = {}
    for m in load_database().messages:
        if m.name.startswith("DM1_"):
            for node in m.senders:
                out[node] = m.name
    return out


def dm1_message_of(node: str) -> str:
    """The DM1 message a DBC node sends (``"ENGINE"`` -> ``"DM1_ENGINE"``), from the DBC."""
    try:
        return _dm1_messages()[node]
    except KeyError:
        raise KeyError(f"node {node!r} sends no DM1 message in the DBC") from None
