"""The operator releases a lever whose function has stopped moving (end stop, relief)."""

from __future__ import annotations

from operator_ecu.end_stops import LeverRelease


def test_a_moving_function_keeps_its_lever() -> None:
    g = LeverRelease(min_motion=0.01, hold_time=0.3)
    for k in range(100):
        assert g.apply(k * 0.02, 1.0, 0.5 + 0.005 * k) == 1.0


def test_a_stopped_function_is_released_after_the_hold_time_until_the_command_changes() -> None:
    g = LeverRelease(min_motion=0.01, hold_time=0.3)
    out = [g.apply(k * 0.02, 1.0, 4.0) for k in range(30)]
    first_zero = out.index(0.0)
    assert 0.3 <= first_zero * 0.02 < 0.35
    assert all(v == 0.0 for v in out[first_zero:])
    # centring and pushing again gives the lever back (and the other way round at once)
    assert g.apply(0.7, 0.0, 4.0) == 0.0
    assert g.apply(0.72, 1.0, 4.0) == 1.0
    assert g.apply(0.74, -1.0, 4.0) == -1.0


def test_a_known_end_position_releases_at_once() -> None:
    g = LeverRelease(min_motion=0.5, hold_time=0.3)
    assert g.apply(0.0, 1.0, 30.0, high_end=45.0) == 1.0
    assert g.apply(0.02, 1.0, 45.0, high_end=45.0) == 0.0
    assert g.apply(0.04, -1.0, 45.0, low_end=-45.0, high_end=45.0) == -1.0


def test_a_function_is_not_judged_stalled_while_the_hand_has_yet_to_move_its_lever() -> None:
    """A reversal waits a reaction time with the lever centred: the function stands
    still, but not against a stop, and the lever must not be let go for it (it was, with
    a reaction time above the hold time, and the shake's roll back never came)."""
    g = LeverRelease(min_motion=0.5, hold_time=0.3)
    # commanded +1 for 0.4 s while the hand still has the lever centred
    for k in range(20):
        assert g.apply(k * 0.02, 1.0, -40.0, lever=0.0) == 1.0
    # the lever is pushed now: the function moves and keeps it ...
    for k in range(20, 30):
        assert g.apply(k * 0.02, 1.0, -40.0 + (k - 19) * 1.0, lever=1.0) == 1.0
    # ... and a real stall, the lever pushed, still releases it after the hold time
    out = [g.apply(k * 0.02, 1.0, -29.0, lever=1.0) for k in range(30, 60)]
    assert 0.0 in out and 0.28 <= out.index(0.0) * 0.02 <= 0.34
