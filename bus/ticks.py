"""Which lock-step tick a frame belongs to: ONE rule, a streaming and a column view.

In lock-step (docs/DESIGN.md, "Time and lock-step") the master sends tick k's frames and
then ``SIM_TICK(k)``; the follower acts on ``SIM_TICK(k)`` and answers with its frames
and ``SIM_TICK_ACK(k)``. So, in the order a bus delivers them:

- a frame of a message of the **master's side** (every message of the DBC that the
  senders of ``SIM_TICK_ACK`` do not send) belongs to the first ``SIM_TICK`` at or after
  it (after the last tick of a log: the tick after it);
- so does a frame of an id the DBC does not know from one of the master side's J1939
  source addresses (its network management: address claims, BAM packets);
- every other frame (the follower's, and other frames of ids the DBC does not know)
  belongs to the last ``SIM_TICK`` at or before it (before the first tick: the first).

Only a ``SIM_TICK`` the codec accepts (length, CRC, counter) counts as a tick; any other
is a master-side frame. Without any ``SIM_TICK`` every frame's tick is -1. Both views
give the same ticks for the same frames (``tests/test_ticks.py``):
:class:`TickAssigner` for frames as they arrive (sessions, the live view, replay), and
:func:`frame_ticks` for a log's columns (the reader). :func:`unanswered_ticks` is the one
test of whether a lock-step run degraded.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Generic, TypeVar

import can
import numpy as np
from cantools.database.can import Database

from bus.codec import MessageCodec, Parser
from dbc import contract

T = TypeVar("T")


@lru_cache(maxsize=8)
def master_frame_ids(db: Database) -> frozenset[tuple[int, bool]]:
    """:func:`dbc.contract.message_key` of the master's side: every message of the DBC that the
    senders of SIM_TICK_ACK do not send (SIM_TICK among them; all of them for a DBC
    without SIM_TICK_ACK)."""
    ack = next((m for m in db.messages if m.name == contract.SIM_TICK_ACK), None)
    follower = set() if ack is None else set(ack.senders)
    return frozenset(contract.message_key(m) for m in db.messages if not set(m.senders) & follower)


@lru_cache(maxsize=8)
def master_sources(db: Database) -> frozenset[int]:
    """The J1939 source addresses of the master's side (of its 29-bit messages)."""
    return frozenset(key & 0xFF for key, ext in master_frame_ids(db) if ext)


def is_master_frame(db: Database, arbitration_id: int, is_extended: bool) -> bool:
    """A frame of the master's side: one of its messages, or a frame of an id the DBC
    does not know from one of its source addresses (network management)."""
    key = contract.frame_key(arbitration_id, is_extended)
    if key in master_frame_ids(db):
        return True
    if not is_extended or key in contract.messages_by_key(db):
        return False
    return arbitration_id & 0xFF in master_sources(db)


def is_follower(db: Database, frame_ids: np.ndarray, extended: np.ndarray) -> np.ndarray:
    """Per frame (columns): on the follower's side, i.e. not a master-side frame."""
    master = master_frame_ids(db)
    ext = np.asarray(extended, dtype=bool)
    keys = contract.frame_keys(frame_ids, ext)
    out = np.ones(len(frame_ids), dtype=bool)
    known = np.zeros(len(frame_ids), dtype=bool)
    for key, e in master:
        out[(keys == key) & (ext == e)] = False
    for key, e in contract.messages_by_key(db):
        known |= (keys == key) & (ext == e)
    sources = np.asarray(frame_ids, dtype=np.int64) & 0xFF
    unknown_master = ext & ~known & np.isin(sources, list(master_sources(db)))
    out[unknown_master] = False
    return out


def tick_number_of(codec: MessageCodec, data: bytes) -> int | None:
    """``TickNumber`` of a SIM_TICK / SIM_TICK_ACK frame (unchecked), None if malformed."""
    if len(data) != codec.length:
        return None
    return int(codec.decode_raw(data)[codec.index["TickNumber"]])


@dataclass
class _Held(Generic[T]):
    item: T
    follower: bool
    tick: int | None  # a follower frame's tick when it is known at arrival


class TickAssigner(Generic[T]):
    """The rule for frames as they arrive: :meth:`feed` each frame (with any ``item`` to
    carry along) and get back, in bus order, the items whose tick is now known; a
    master-side frame waits for the next SIM_TICK. :meth:`flush` at the end."""

    def __init__(self, db: Database | None = None) -> None:
        db = db or contract.load_database()
        self._tick_key = contract.message_key(db.get_message_by_name(contract.SIM_TICK))
        self._ticks = Parser(db, messages=[contract.SIM_TICK])
        self._db = db
        self.last: int | None = None  # the last SIM_TICK seen
        self._held: list[_Held[T]] = []

    def tick_number(self, msg: can.Message) -> int | None:
        """The tick number of a SIM_TICK the codec accepts; None for any other frame."""
        if contract.frame_key(msg.arbitration_id, msg.is_extended_id) != self._tick_key:
            return None
        if self._ticks.update(0, msg) is None:
            return None
        return int(self._ticks.values(contract.SIM_TICK)["TickNumber"])

    def feed(self, item: T, msg: can.Message) -> list[tuple[T, int]]:
        number = self.tick_number(msg)
        if number is not None:
            self.last = number
            self._held.append(_Held(item, False, None))
            out = [(h.item, number if h.tick is None else h.tick) for h in self._held]
            self._held.clear()
            return out
        follower = not is_master_frame(self._db, msg.arbitration_id, msg.is_extended_id)
        tick = self.last if follower else None
        if follower and tick is not None and not self._held:
            return [(item, tick)]
        self._held.append(_Held(item, follower, tick))
        return []

    def flush(self) -> list[tuple[T, int]]:
        """What is still held at the end: master-side frames get the tick after the last
        (-1 when no SIM_TICK came at all)."""
        after = -1 if self.last is None else self.last + 1
        out = [(h.item, h.tick if h.tick is not None else after) for h in self._held]
        self._held.clear()
        return out


def frame_ticks(is_tick: np.ndarray, tick_numbers: np.ndarray, follower: np.ndarray) -> np.ndarray:
    """The rule on a log's columns: the tick of every frame (int64), given per frame
    whether it is an accepted SIM_TICK, its tick number (read where ``is_tick``) and
    whether it is on the follower's side (not a master-side message: :func:`is_follower`).
    Without any SIM_TICK: all -1."""
    n = len(is_tick)
    ticks = np.flatnonzero(is_tick)
    if len(ticks) == 0:
        return np.full(n, -1, dtype=np.int64)
    numbers = np.asarray(tick_numbers, dtype=np.int64)[ticks]
    idx = np.arange(n)
    before = np.searchsorted(ticks, idx, side="right") - 1
    after = np.searchsorted(ticks, idx, side="left")
    t_before = numbers[np.clip(before, 0, None)]
    t_after = np.where(
        after < len(ticks), numbers[np.clip(after, None, len(ticks) - 1)], numbers[-1] + 1
    )
    return np.where(follower & ~is_tick, t_before, t_after).astype(np.int64)


def unanswered_ticks(events: Iterable[tuple[bool, int]]) -> list[int]:
    """The ticks k of a lock-step run whose ``SIM_TICK_ACK(k)`` did not come before
    ``SIM_TICK(k + 1)``: ``events`` are ``(is_ack, tick number)`` of every SIM_TICK and
    SIM_TICK_ACK in bus order. The last tick is not counted (the follower may have
    stopped after it); a repeated SIM_TICK (a start-up resend) counts once. Empty for a
    healthy lock-step run."""
    order: list[int] = []
    acked: set[int] = set()
    current: int | None = None
    for is_ack, number in events:
        if not is_ack:
            if number != current:
                order.append(number)
            current = number
        elif number == current:
            acked.add(number)
    return [k for k in order[:-1] if k not in acked]


def tick_events(names: Sequence[str], numbers: Sequence[int]) -> list[tuple[bool, int]]:
    """``(is_ack, number)`` for :func:`unanswered_ticks` from message names and tick
    numbers of the SIM_TICK / SIM_TICK_ACK frames of a log, in bus order."""
    return [
        (name == contract.SIM_TICK_ACK, int(k))
        for name, k in zip(names, numbers, strict=True)
        if name in (contract.SIM_TICK, contract.SIM_TICK_ACK)
    ]
