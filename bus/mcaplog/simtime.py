"""Log time in simulated time: what a logger on a lock-step bus stamps each frame with.

A logger on the broker gets every frame stamped with the wall-clock time it arrived; in a
lock-step session that time says nothing (the plant runs as fast as it can: EEC1 shows
up every 7 ms instead of every 20). :class:`SimulatedClock` gives each frame the
simulated time of its lock-step tick by the one rule of :mod:`bus.ticks` (a machine-side
frame belongs to the SIM_TICK after it, so it waits for it), so that any MCAP tool sees
the DBC's cycle times. The frame's own (wall) timestamp stays in the raw record.

Frames before the first SIM_TICK wait for it for at most :data:`HOLD_S` of their own
time; frames that waited longer (a bus without lock-step, a logger started long before
the plant) keep their own timestamps. After a tick, frames that wait longer than that
(the plant stopped sending SIM_TICK) get the last tick's time plus the time since it.
"""

from __future__ import annotations

from collections.abc import Iterable

import can
from cantools.database.can import Database

from bus.ticks import TickAssigner
from dbc import contract

#: Frame-time seconds a frame waits for the SIM_TICK that gives it its time.
HOLD_S = 1.0


class SimulatedClock:
    """Feed frames in bus order; get ``(frame, log time ns)`` back in bus order."""

    def __init__(self, db: Database) -> None:
        self._ticks: TickAssigner[can.Message] = TickAssigner(db)
        tick = db.get_message_by_name(contract.SIM_TICK)
        self._tick_key = contract.message_key(tick)
        self._tick_ns = int(tick.cycle_time or 0) * 1_000_000
        self._oldest_s: float | None = None  # frame time of the oldest frame waiting
        self._last_tick_s: float | None = None  # frame time of the last SIM_TICK

    def feed(self, msg: can.Message) -> list[tuple[can.Message, int]]:
        out = self._stamp(self._ticks.feed(msg, msg))
        if out and self._is_tick(msg):  # an accepted SIM_TICK (it releases what waited)
            self._last_tick_s = msg.timestamp
        if out and out[-1][0] is msg:
            self._oldest_s = None  # everything waiting went with it
        elif self._oldest_s is None:
            self._oldest_s = msg.timestamp
        elif msg.timestamp - self._oldest_s > HOLD_S:
            out += self._late(self._ticks.flush())
            self._oldest_s = None
        return out

    def flush(self) -> list[tuple[can.Message, int]]:
        """What still waits (at the end of the log): stamped as :meth:`feed` would."""
        self._oldest_s = None
        return self._late(self._ticks.flush())

    def _is_tick(self, msg: can.Message) -> bool:
        return contract.frame_key(msg.arbitration_id, msg.is_extended_id) == self._tick_key

    def _stamp(self, items: Iterable[tuple[can.Message, int]]) -> list[tuple[can.Message, int]]:
        return [(m, max(k, 0) * self._tick_ns) for m, k in items]

    def _late(self, items: Iterable[tuple[can.Message, int]]) -> list[tuple[can.Message, int]]:
        last = self._ticks.last
        if last is None or self._last_tick_s is None:
            return [(m, max(0, round(m.timestamp * 1e9))) for m, _ in items]
        base = last * self._tick_ns
        return [
            (m, base + max(0, round((m.timestamp - self._last_tick_s) * 1e9))) for m, _ in items
        ]
