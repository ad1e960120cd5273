"""Gaps in a logger's bus link: when the logger lost the bus, for how long, and where in
the session (simulated time) that was.

The logger writes a ``lost`` and a ``restored`` event (``DecodedLog.events``, wall clock)
around each gap; frames carry their wall-clock receive time beside their simulated time,
so a gap is placed in the session by the last frame received before it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LinkGap:
    """One gap: wall-clock times (s since the epoch), its length, and the simulated time
    of the last frame before it (``None`` when none was logged yet)."""

    lost_wall_s: float
    restored_wall_s: float | None  # None: the log ended before the link came back
    at_s: float | None
    detail: str = ""

    @property
    def duration_s(self) -> float | None:
        return None if self.restored_wall_s is None else self.restored_wall_s - self.lost_wall_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "lost_wall_s": self.lost_wall_s,
            "restored_wall_s": self.restored_wall_s,
            "duration_s": self.duration_s,
            "at_s": self.at_s,
            "detail": self.detail,
        }


def link_gaps(log: Any) -> list[LinkGap]:
    """The gaps of ``log``'s bus link, from its ``events`` (none when it has none)."""
    gaps: list[LinkGap] = []
    lost: tuple[float, str] | None = None
    for ev in sorted(getattr(log, "events", ()), key=lambda e: e.t_wall_s):
        if ev.event == "lost" and lost is None:
            lost = (ev.t_wall_s, ev.detail)
        elif ev.event == "restored" and lost is not None:
            gaps.append(LinkGap(lost[0], ev.t_wall_s, _sim_time_at(log, lost[0]), lost[1]))
            lost = None
    if lost is not None:
        gaps.append(LinkGap(lost[0], None, _sim_time_at(log, lost[0]), lost[1]))
    return gaps


def _sim_time_at(log: Any, t_wall_s: float) -> float | None:
    """Simulated time of the last frame received at or before ``t_wall_s``."""
    t_ns = int(t_wall_s * 1e9)
    best: tuple[int, float] | None = None
    for series in _series(log):
        i = int(np.searchsorted(series.log_time_ns, t_ns, side="right")) - 1
        if i >= 0:
            cand = (int(series.log_time_ns[i]), float(series.t_s[i]))
            if best is None or cand > best:
                best = cand
    return None if best is None else best[1]


def _series(log: Any) -> Iterable[Any]:
    return (s for s in log.messages.values() if len(s.log_time_ns) and hasattr(s, "t_s"))


def describe(gaps: list[LinkGap]) -> str:
    """One line for the run's printed summary ('' without gaps)."""
    if not gaps:
        return ""
    parts = []
    for g in gaps:
        where = "before the first frame" if g.at_s is None else f"at t = {g.at_s:.1f} s"
        length = "not restored" if g.duration_s is None else f"{g.duration_s:.2f} s"
        parts.append(f"{where} ({length})")
    n = len(gaps)
    return f"bus link lost {n} {'time' if n == 1 else 'times'}: " + ", ".join(parts)
