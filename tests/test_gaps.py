"""Gaps in the logger's bus link, placed in the session by the frames around them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bus.mcaplog.reader import LinkEvent, load_log
from loaderbus import gaps
from loaderbus.summary import format_summary, summarize
from loaderbus.viz import rerun_log


@dataclass
class _Series:
    t_s: np.ndarray
    log_time_ns: np.ndarray
    signals: dict = field(default_factory=dict)


@dataclass
class _Log:
    messages: dict
    events: list


def _log(events: list[LinkEvent]) -> _Log:
    # frames every 20 ms of simulated time, received 1 000 s + 10 ms per frame of wall time
    t_s = np.arange(100) * 0.02
    wall_ns = (1000.0 + np.arange(100) * 0.01) * 1e9
    return _Log({"A": _Series(t_s, wall_ns.astype(np.int64))}, events)


def test_a_gap_is_placed_at_the_last_frame_before_it() -> None:
    log = _log([LinkEvent("lost", 1000.305, "sock"), LinkEvent("restored", 1002.0)])
    (gap,) = gaps.link_gaps(log)
    assert gap.at_s == 30 * 0.02  # the frame received at 1000.30 s
    assert gap.duration_s is not None and abs(gap.duration_s - 1.695) < 1e-9
    assert gap.detail == "sock"
    assert gap.to_dict()["duration_s"] == gap.duration_s
    assert "lost 1 time: at t = 0.6 s (1.70 s)" in gaps.describe([gap])


def test_an_unrestored_gap_and_one_before_any_frame() -> None:
    log = _log([LinkEvent("lost", 999.0), LinkEvent("restored", 999.5), LinkEvent("lost", 1001)])
    first, second = gaps.link_gaps(log)
    assert first.at_s is None and first.duration_s == 0.5
    assert second.restored_wall_s is None and second.duration_s is None
    assert second.at_s == 99 * 0.02
    text = gaps.describe([first, second])
    assert "2 times" in text and "before the first frame" in text and "not restored" in text


def test_no_events_no_gaps() -> None:
    assert gaps.link_gaps(_log([])) == []
    assert gaps.describe([]) == ""
    # a restored without a lost (a log started mid-gap) is not a gap
    assert gaps.link_gaps(_log([LinkEvent("restored", 1000.0)])) == []


def test_the_summary_and_the_view_show_a_gap_in_a_real_log(tmp_path: Path) -> None:
    decoded = load_log(Path(__file__).parent / "data" / "golden" / "lockstep_2s.mcap")
    series = max(decoded.messages.values(), key=lambda s: len(s.log_time_ns))
    i = len(series.log_time_ns) // 2
    lost = float(series.log_time_ns[i]) / 1e9
    decoded.events = [LinkEvent("lost", lost), LinkEvent("restored", lost + 0.5)]
    summary = summarize(decoded)
    (gap,) = summary.link_gaps
    assert gap.at_s is not None and 0.0 < gap.at_s < 2.0
    assert summary.to_dict()["link_gaps"][0]["at_s"] == gap.at_s
    assert "bus link lost 1 time" in format_summary(summary)
    assert rerun_log.write_rrd(decoded, tmp_path / "g.rrd")["/log/bus_link"] == 1
