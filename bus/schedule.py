"""Which messages are due at which tick, from the DBC cycle times only.

The tick period T is the cycle time of ``SIM_TICK``. Every other cycle time is a
multiple of T, so a message with cycle time ``c`` is due at tick ``k`` when
``(k * T_ms) % c == 0`` (docs/DESIGN.md, "Time and lock-step"). The pattern repeats
after the least common multiple of all periods (in ticks), so :class:`Schedule`
precomputes one tuple of names per tick of that hyperperiod and :meth:`Schedule.due`
is a single index.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from cantools.database.can import Database

from dbc import contract

#: Messages the runner itself sends for lock-step; never part of an application's schedule.
LOCKSTEP_MESSAGES = frozenset({contract.SIM_TICK, contract.SIM_TICK_ACK})


class Schedule:
    """The transmit schedule of a set of nodes (or of named messages).

    ``nodes``: DBC node names whose messages are scheduled (DBC order is kept);
    ``exclude``: message names left out (by default the lock-step messages, which the
    runner sends itself). ``names`` instead of ``nodes`` schedules exactly those messages.
    """

    def __init__(
        self,
        nodes: Iterable[str] = (),
        *,
        names: Iterable[str] | None = None,
        exclude: Iterable[str] = LOCKSTEP_MESSAGES,
        db: Database | None = None,
    ) -> None:
        db = db or contract.load_database()
        self.tick_period_ms = _cycle_ms(db, contract.SIM_TICK)
        self.tick_period_s = self.tick_period_ms / 1000.0
        self.tick_period_ns = self.tick_period_ms * 1_000_000
        skip = set(exclude)
        if names is None:
            # the OnEvent messages (SecOC authenticators) go with the frames they follow
            sent = contract.messages_sent_by(*nodes, db=db)
            chosen = [m.name for m in sent if contract.is_cyclic(m)]
        else:
            chosen = list(names)
        chosen = [n for n in chosen if n not in skip]
        #: Period of each scheduled message, in ticks.
        self.periods: dict[str, int] = {}
        for name in chosen:
            cycle = _cycle_ms(db, name)
            if cycle % self.tick_period_ms:
                raise ValueError(
                    f"{name}: cycle time {cycle} ms is not a multiple of the tick "
                    f"period {self.tick_period_ms} ms"
                )
            self.periods[name] = cycle // self.tick_period_ms
        self.hyperperiod = math.lcm(1, *self.periods.values())
        self._due: tuple[tuple[str, ...], ...] = tuple(
            tuple(n for n, p in self.periods.items() if k % p == 0) for k in range(self.hyperperiod)
        )

    @property
    def names(self) -> tuple[str, ...]:
        """Every scheduled message, in DBC order."""
        return tuple(self.periods)

    def due(self, tick: int) -> tuple[str, ...]:
        """Names of the messages due at ``tick`` (k >= 0), in DBC order."""
        if tick < 0:
            raise ValueError(f"tick {tick} < 0")
        return self._due[tick % self.hyperperiod]

    def tick_time_s(self, tick: int) -> float:
        """Simulated time of ``tick``, s (``k * T``, computed from integer milliseconds)."""
        return tick * self.tick_period_ms / 1000.0

    def tick_time_ns(self, tick: int) -> int:
        """Simulated time of ``tick``, ns."""
        return tick * self.tick_period_ns


def _cycle_ms(db: Database, name: str) -> int:
    cycle = db.get_message_by_name(name).cycle_time
    if not cycle:
        raise ValueError(f"{name}: no cycle time in the DBC")
    return int(cycle)
