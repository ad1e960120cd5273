"""The DBC contract, loaded once.

All ids, scalings, senders, receivers and cycle times come from ``dbc/wheel_loader.dbc``.

A frame is matched to its message by :func:`frame_key`: a 29-bit (J1939) identifier
without its three priority bits, i.e. by PGN, destination and source address, as
J1939-21 has receivers do; the priority is the sender's to choose (an engine ECU may
send EEC1 at priority 6 rather than 3). A frame from another source address is another
node's message, not ours. Every lookup from a frame to a message (the codec, the tick
rule, the logger, the log reader, replay, the fault wrapper) goes through it.
"""

from __future__ import annotations

import weakref
from functools import lru_cache

import cantools
import numpy as np
from cantools.database.can import Database, Message

import dbc

#: Name of the lock-step tick message sent by the simulation master.
SIM_TICK = "SIM_TICK"
#: Name of the operator side's lock-step acknowledgement.
SIM_TICK_ACK = "SIM_TICK_ACK"


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The contract as a cantools database (strict, loaded once per process)."""
    db = cantools.database.load_string(dbc.dbc_text(), database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


#: J1939 groups of variable length that travel by the transport protocol when longer than
#: one frame: DM1 (PGN 65226, J1939-73). The DBC defines their first 8 bytes.
MULTIPACKET_PGNS = frozenset({65226})

#: The bits of a 29-bit identifier that name a J1939 message: all but the priority.
J1939_KEY_MASK = 0x03FFFFFF


def frame_key(arbitration_id: int, is_extended: bool) -> tuple[int, bool]:
    """What names a frame's message: ``(id, extended)``, an extended id without its
    J1939 priority bits."""
    ext = bool(is_extended)
    return (arbitration_id & J1939_KEY_MASK if ext else arbitration_id, ext)


def message_key(message: Message) -> tuple[int, bool]:
    """:func:`frame_key` of a DBC message."""
    return frame_key(message.frame_id, message.is_extended_frame)


def frame_keys(arbitration_ids: np.ndarray, extended: np.ndarray) -> np.ndarray:
    """:func:`frame_key`'s id, for columns of frames (the extended flag stays its own)."""
    ids = np.asarray(arbitration_ids, dtype=np.int64)
    return np.where(np.asarray(extended, dtype=bool), ids & J1939_KEY_MASK, ids)


_BY_KEY: weakref.WeakKeyDictionary[Database, dict[tuple[int, bool], Message]] = (
    weakref.WeakKeyDictionary()
)


def messages_by_key(db: Database) -> dict[tuple[int, bool], Message]:
    """Every message of ``db`` by :func:`message_key` (built once per database); a
    database with two messages that differ only in priority is refused."""
    table = _BY_KEY.get(db)
    if table is None:
        table = {}
        for m in db.messages:
            other = table.setdefault(message_key(m), m)
            if other is not m:
                raise ValueError(
                    f"messages {other.name} and {m.name} differ only in J1939 priority "
                    f"(0x{other.frame_id:X}, 0x{m.frame_id:X}): a receiver cannot tell them apart"
                )
        _BY_KEY[db] = table
    return table


def message_of_frame(db: Database, arbitration_id: int, is_extended: bool) -> Message | None:
    """The message a frame carries (at any J1939 priority), None for an unknown id."""
    return messages_by_key(db).get(frame_key(arbitration_id, is_extended))


def pgn_of_id(frame_id: int) -> int:
    """The J1939 PGN of a 29-bit identifier (a PDU1 group without its destination)."""
    pf = (frame_id >> 16) & 0xFF
    return ((frame_id >> 24) & 0x3) << 16 | pf << 8 | ((frame_id >> 8) & 0xFF if pf >= 240 else 0)


def is_multipacket(message: Message) -> bool:
    """A message that may be longer than its DBC frame (:data:`MULTIPACKET_PGNS`)."""
    return bool(message.is_extended_frame) and pgn_of_id(message.frame_id) in MULTIPACKET_PGNS


def messages_sent_by(*nodes: str, db: Database | None = None) -> list[Message]:
    """Messages whose sender is one of ``nodes``, in DBC order."""
    db = db or load_database()
    return [m for m in db.messages if any(n in m.senders for n in nodes)]


def node_names(db: Database | None = None) -> list[str]:
    db = db or load_database()
    return [n.name for n in db.nodes]


def bitrate(db: Database | None = None) -> int:
    """The documented bitrate (``Baudrate`` database attribute), bit/s."""
    db = db or load_database()
    assert db.dbc is not None
    return int(db.dbc.attributes["Baudrate"].value)


def tick_period_s(db: Database | None = None) -> float:
    """The lock-step tick period: the cycle time of ``SIM_TICK``, in seconds."""
    db = db or load_database()
    cycle = db.get_message_by_name(SIM_TICK).cycle_time
    assert cycle is not None
    return cycle / 1000.0


def e2e_data_id(message: Message) -> int | None:
    """The E2E data id of a protected message (``E2EDataId`` attribute), else None."""
    if message.dbc is None:
        return None
    attr = message.dbc.attributes.get("E2EDataId")
    return None if attr is None else int(attr.value)


def node_attribute(node: str, name: str, db: Database | None = None) -> int:
    """An integer attribute of a DBC node (``NmStationAddress``, ``NmJ1939Function``...),
    its definition's default where the node sets none."""
    db = db or load_database()
    assert db.dbc is not None
    found = next((n for n in db.nodes if n.name == node), None)
    if found is None:
        raise KeyError(f"no node {node!r} in the DBC")
    attrs = found.dbc.attributes if found.dbc is not None else {}
    if name in attrs:
        return int(attrs[name].value)
    definition = db.dbc.attribute_definitions.get(name)
    if definition is None or definition.default_value is None:
        raise KeyError(f"node {node}: no attribute {name!r} and no default in the DBC")
    return int(definition.default_value)


def source_address(node: str, db: Database | None = None) -> int:
    """A node's J1939 source address: its ``NmStationAddress`` (the last byte of every
    29-bit id it sends; ``tests/test_dbc.py`` holds the two equal)."""
    return node_attribute(node, "NmStationAddress", db)


#: The SecOC authenticator message of node N is ``SECOC_<N>`` (:mod:`bus.secoc`): sent
#: only in authenticated mode, one frame before each frame of N's E2E-protected groups.
SECOC_PREFIX = "SECOC_"


def is_cyclic(message: Message) -> bool:
    """A message sent at its cycle time (``GenMsgSendType`` Cyclic, the default). The
    others (OnEvent: the SecOC authenticators) have no cycle time and no schedule."""
    attr = message.dbc.attributes.get("GenMsgSendType") if message.dbc is not None else None
    return attr is None or attr.value in (0, "Cyclic")


def cyclic_messages(db: Database | None = None) -> list[Message]:
    """The messages sent at their cycle times, in DBC order (all but the authenticators)."""
    db = db or load_database()
    return [m for m in db.messages if is_cyclic(m)]


def authenticator_of(node: str, db: Database | None = None) -> Message | None:
    """The SecOC authenticator message node ``node`` sends (``SECOC_<node>``), or None."""
    db = db or load_database()
    try:
        return db.get_message_by_name(SECOC_PREFIX + node)
    except KeyError:
        return None


def authenticated_messages(db: Database | None = None) -> list[Message]:
    """The groups SecOC authenticates: every E2E-protected group (the proprietary B
    groups) except the authenticators themselves, in DBC order."""
    db = db or load_database()
    return [
        m
        for m in db.messages
        if e2e_data_id(m) and is_cyclic(m) and not m.name.startswith(SECOC_PREFIX)
    ]
