"""The transmit schedule comes from the DBC cycle times only."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus.schedule import Schedule
from dbc import contract

MACHINE = ("ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE")


def test_tick_period_is_sim_tick_cycle() -> None:
    s = Schedule(MACHINE)
    assert s.tick_period_s == pytest.approx(contract.tick_period_s())
    assert s.tick_period_ns == round(contract.tick_period_s() * 1e9)


def test_periods_in_ticks_from_dbc_cycle_times() -> None:
    db = contract.load_database()
    s = Schedule(MACHINE)
    for name, period in s.periods.items():
        assert period * s.tick_period_ms == db.get_message_by_name(name).cycle_time
    # 20 ms state frames every tick, 100 ms ones every 5th, DM1 once per second
    assert s.periods["EEC1"] == 1
    assert s.periods["LFE1"] == 5
    assert s.periods["DM1_VEHICLE"] == 50


def test_lockstep_messages_are_left_to_the_runner() -> None:
    assert contract.SIM_TICK_ACK not in Schedule(["OPERATOR"]).names
    assert contract.SIM_TICK not in Schedule(["SIMULATOR"]).names
    assert contract.SIM_TICK in Schedule(["SIMULATOR"], exclude=()).names


def test_node_selection_follows_senders() -> None:
    names = set(Schedule(["OPERATOR"]).names)
    assert names == {"MACHINE_CONTROLS", "BJM1", "OPERATOR_STATUS", "DM1_OPERATOR"}


def test_tick_zero_sends_everything_and_counts_per_second() -> None:
    s = Schedule(MACHINE)
    assert set(s.due(0)) == set(s.names)
    per_second = round(1.0 / s.tick_period_s)
    counts = {n: 0 for n in s.names}
    for k in range(per_second):
        for n in s.due(k):
            counts[n] += 1
    db = contract.load_database()
    for n, c in counts.items():
        assert c == 1000 // db.get_message_by_name(n).cycle_time


@given(st.integers(min_value=0, max_value=10**7))
def test_due_matches_the_rule_at_any_tick(k: int) -> None:
    s = _machine_schedule()
    due = s.due(k)
    for m in contract.messages_sent_by(*MACHINE):
        if not contract.is_cyclic(m):  # a SecOC authenticator: sent with its frame only
            assert m.name not in due and m.name not in s.names
            continue
        assert (m.name in due) == ((k * s.tick_period_ms) % m.cycle_time == 0)
    assert list(due) == [n for n in s.names if n in due]  # DBC order


def test_negative_tick_is_an_error() -> None:
    with pytest.raises(ValueError):
        Schedule(MACHINE).due(-1)


_cached: list[Schedule] = []


def _machine_schedule() -> Schedule:
    if not _cached:
        _cached.append(Schedule(MACHINE))
    return _cached[0]
