"""Issue 10, point 4: the emptying lifts to dump height, tilts out fully and shakes where
the style asks for it, in 2 to 5 s; judged from the bus frames of whole sessions.

The default gravel is moist: ``pile.sticky_fraction`` of every fill clings to the bucket
until a jolt tears it loose (tests/test_payload_sticking.py has the plant's side). What a
shake buys shows as the carry-back (``carried_back_kg``, PAYLOAD.BucketPayload when phase 6
ends) against the same session without shaking.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bus.mcaplog.reader import load_log
from loaderbus.envelope import EMPTYING_S, run_point
from loaderbus.summary import SessionSummary

#: OPERATOR_STATUS.Phase's raw value of P6_BUCKET_EMPTYING (the DBC's value table).
P6 = 60


def _roll_backs_while_emptying(log: Path) -> list[int]:
    """Per phase-6 span of the log: how many separate strokes the tilt lever (the
    controls' echo on the bus) made towards roll back after the bucket first tipped
    past -20 deg (the shakes; the tilt back before dumping does not count)."""
    m = load_log(log).messages
    status, controls, implement = m["OPERATOR_STATUS"], m["MACHINE_CONTROLS"], m["IMPLEMENT_STATE"]
    in6 = status.signals["Phase"] == P6
    edges = np.flatnonzero(np.diff(in6.astype(int)))
    starts = status.t_s[edges[::2] + 1]
    # the last status frame still in phase 6 (the next one, up to a period later, shows
    # phase 7, whose first move is a roll back)
    ends = status.t_s[edges[1::2]]
    out = []
    for t0, t1 in zip(starts, ends, strict=False):
        sel = (implement.t_s >= t0) & (implement.t_s <= t1)
        tipped = implement.t_s[sel][implement.signals["BucketAngle"][sel] < -20.0]
        if not tipped.size:
            out.append(0)
            continue
        sel = (controls.t_s >= tipped[0]) & (controls.t_s <= t1)
        back = controls.signals["TiltLeverEcho"][sel] > 0.0
        out.append(int(np.count_nonzero(back[1:] & ~back[:-1]) + int(back[:1].sum())))
    return out


def _session(tmp_path: Path, name: str, *sets: str) -> tuple[SessionSummary, list[int]]:
    log = tmp_path / f"{name}.mcap"
    summary, _ = run_point(sets, cycles=2, log=log)
    assert summary.end.reason == "finished", summary.end
    return summary, _roll_backs_while_emptying(log)


@pytest.mark.parametrize(
    ("style", "shakes"), [("rough", 2), ("smooth", 1)], ids=["rough", "smooth"]
)
def test_each_style_shakes_its_bucket_and_carries_back_less(
    tmp_path: Path, style: str, shakes: int
) -> None:
    shaken, strokes = _session(tmp_path, "shaken", f"style.mode={style}")
    still, still_strokes = _session(
        tmp_path,
        "still",
        f"style.mode={style}",
        "emptying.shakes_rough=0",
        "emptying.shakes_smooth=0",
        "emptying.extra_shakes=0",
    )
    assert strokes == [shakes, shakes]
    assert still_strokes == [0, 0]
    for c, control in zip(shaken.cycles, still.cycles, strict=True):
        assert EMPTYING_S[0] <= c.emptying_s <= EMPTYING_S[1]
        assert EMPTYING_S[0] <= control.emptying_s <= EMPTYING_S[1]
        clinging = 0.02 * 1000.0 * control.payload_t  # workplace pile.sticky_fraction
        # shaken, what clung has (mostly) fallen into the truck; unshaken, it rides back
        assert c.carried_back_kg < control.carried_back_kg - 0.3 * clinging
    # and the truck got it: the shaken session put more into it per bucket
    assert shaken.cycles[0].payload_t > still.cycles[0].payload_t


def test_dry_material_needs_no_shake_to_leave_the_bucket(tmp_path: Path) -> None:
    dry, strokes = _session(tmp_path, "dry", "pile.sticky_fraction=0")
    assert strokes == [2, 2]  # the habit of the rough style
    moist, _ = _session(tmp_path, "moist")
    for c, m in zip(dry.cycles, moist.cycles, strict=True):
        assert EMPTYING_S[0] <= c.emptying_s <= EMPTYING_S[1]
        assert c.carried_back_kg <= m.carried_back_kg + 1.0


def test_a_bucket_that_will_not_empty_is_shaken_until_it_does(tmp_path: Path) -> None:
    """Sticky material and a style that does not shake by habit: the operator sees the
    stream stop with the bucket still loaded and shakes it, so the carry-back does not
    grow from pass to pass."""
    summary, strokes = _session(
        tmp_path, "sticky", "pile.sticky_fraction=0.1", "emptying.shakes_rough=0"
    )
    assert all(n >= 1 for n in strokes)
    for c in summary.cycles:
        assert c.carried_back_kg < 0.05 * 1000.0 * c.payload_t
        assert c.emptying_s <= EMPTYING_S[1] + 1.0
