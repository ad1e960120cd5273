"""The operator's hands (:mod:`operator_ecu.levers`): dwell, no quick reversal, rate limit,
and the two measures the closed-loop tests and the bench use."""

from __future__ import annotations

import itertools

import pytest

from operator_ecu.levers import Hand, quick_changes, reversals

DT = 0.02


def drive(hand: Hand, commands: list[float], t0: float = 0.0) -> list[float]:
    return [hand.apply(round(t0 + i * DT, 9), c) for i, c in enumerate(commands)]


def test_rough_hand_holds_every_position_for_the_dwell() -> None:
    hand = Hand(dwell=0.2, reversal_time=0.0)
    chatter = [1.0, 0.0] * 50  # a decision toggling at the 50 Hz step rate
    out = drive(hand, chatter)
    t = [i * DT for i in range(len(out))]
    assert out[0] == 1.0  # the first push is not delayed
    assert quick_changes(t, out, 0.2) == 0
    changes = sum(1 for a, b in itertools.pairwise(out) if a != b)
    assert 0 < changes <= len(out) * DT / 0.2 + 1  # at most one change per dwell


def test_no_reversal_within_the_reaction_time_the_lever_is_centred_first() -> None:
    hand = Hand(dwell=0.0, reversal_time=0.2)
    out = drive(hand, [1.0] * 5 + [-1.0] * 20)
    assert out[:5] == [1.0] * 5
    # last pushed at step 4 (t = 0.08): centred until t = 0.28, then across
    assert out[5:14] == [0.0] * 9
    assert out[14:] == [-1.0] * 11
    t = [i * DT for i in range(len(out))]
    assert reversals(t, out, 0.2) == 0
    assert reversals(t, out, 0.21) == 1  # the measure sees the reversal just outside


def test_release_is_at_once_without_dwell_and_a_hold_is_forced() -> None:
    hand = Hand(dwell=0.2, reversal_time=0.2)
    assert hand.apply(0.0, 1.0) == 1.0
    assert hand.apply(0.02, 0.0) == 1.0  # still within the dwell
    assert hand.force(0.04, 0.0) == 0.0  # the hold: centred now
    assert hand.apply(0.06, 1.0) == 0.0  # the dwell counts from the forced position
    assert hand.apply(0.24, 1.0) == 1.0


def test_smooth_hand_moves_at_its_rate_and_stops_on_the_command() -> None:
    hand = Hand(dwell=0.0, reversal_time=0.2, rate=4.0)
    out = drive(hand, [1.0] * 30)
    steps = [b - a for a, b in itertools.pairwise(out)]
    assert max(steps) == pytest.approx(4.0 * DT)
    assert out[-1] == 1.0 and out.index(1.0) == 13  # 1 / (4/s) = 0.25 s, 13 steps of 20 ms
    back = drive(hand, [-0.5] * 40, t0=30 * DT)
    t = [i * DT for i in range(70)]
    assert back[-1] == -0.5
    assert reversals(t, out + back, 0.2) == 0  # through zero, then a reaction time centred


def test_measures_count_what_they_say() -> None:
    t = [i * DT for i in range(8)]
    v = [0.0, 1.0, 0.0, -1.0, -1.0, 0.0, 0.0, 1.0]
    assert reversals(t, v, 0.1) == 2  # 1 -> -1 after 0.04 s and -1 -> 1 after 0.06 s
    assert reversals(t, v, 0.05) == 1
    # changes at 0.02, 0.04, 0.06, 0.10, 0.14: gaps 0.02, 0.02, 0.04, 0.04
    assert quick_changes(t, v, 0.05) == 4
    assert quick_changes(t, v, 0.03) == 2
