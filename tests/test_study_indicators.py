"""The study's indicators: the counting rules on small signals, then a real session's
frames (in memory and written to MCAP and read back: the same numbers)."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from bus.mcaplog.reader import DecodedLog, load_log
from loaderbus import scenario
from loaderbus.analysis import Sampled
from loaderbus.cosim import run_cosim
from loaderbus.session import SessionResult
from loaderbus.study import indicators as ind
from loaderbus.study.inprocess import decoded, write_log
from loaderbus.summary import summarize


def test_an_action_is_one_movement_in_one_direction() -> None:
    # push (3 samples rising), hold, release (2 falling), push the other way
    u = np.array([0, 0.3, 0.6, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0, -0.5, -1.0])
    assert ind.actions(u) == 3
    assert ind.travel(u) == pytest.approx(3.0)
    assert ind.sign_changes(u) == 1  # raise, then lower: one reversal across neutral
    assert ind.actions(np.zeros(5)) == 0 and ind.travel(np.zeros(1)) == 0.0


def test_full_throttle_time_is_held_between_samples() -> None:
    s = Sampled(np.array([0.0, 1.0, 3.0, 4.0]), np.array([1.0, 0.5, 1.0, 0.0]))
    assert ind.held_time(s, 0.0, 5.0, 0.98) == pytest.approx(2.0)  # [0,1) and [3,4)
    assert ind.held_time(s, 0.5, 3.5, 0.98) == pytest.approx(1.0)


def test_straightness_is_one_for_the_ideal_and_zero_for_lifting_at_one_end() -> None:
    s = np.linspace(0.0, 20.0, 41)
    assert ind.straightness(s, 0.8 + 0.15 * s) == pytest.approx(1.0)
    late = np.where(s < 20.0, 0.8, 3.8)  # drove flat, lifted at the receiver (5a)
    assert ind.straightness(np.append(s, 20.0), np.append(late, 3.8)) == pytest.approx(
        0.0, abs=0.05
    )
    assert math.isnan(ind.straightness(s, np.full(s.shape, 2.0)))  # no lift: undefined


def test_steady_cycles_drop_the_first_and_last_of_three_or_more() -> None:
    assert ind.steady_cycles([True]) == [0]
    assert ind.steady_cycles([True, True, False]) == [0, 1]
    assert ind.steady_cycles([True, True, True, True]) == [1, 2]


@cache
def _session() -> tuple[DecodedLog, SessionResult]:
    cfg = scenario.defaults()
    result = run_cosim(cfg.plant, cfg.operator, cfg.workplace, cycles=1, max_sim_time_s=60.0)
    return decoded(result, cfg.to_dict()), result


def test_a_single_cycle_gives_plausible_indicators_from_its_frames() -> None:
    log, _ = _session()
    i = ind.indicators(log)
    v = i.values()
    s = summarize(log)
    assert v["steady_cycles"] == 1
    assert v["productivity_tph"] == pytest.approx(s.totals.tonnes_per_hour)
    assert v["efficiency_tpl"] == pytest.approx(s.totals.tonnes_per_litre)
    # forward into the pile to fill (the session starts with an empty bucket), reverse out
    # of the bank, forward to the receiver: two changes of direction
    assert v["direction_changes"] == 2
    assert v["lever_actions"] > 5 and v["lever_travel"] > 2.0 and v["pedal_actions"] > 2
    assert v["control_effort"] == pytest.approx(v["lever_travel"] + v["pedal_travel"])
    assert 0.0 < v["full_throttle_share"] < 1.0  # the rough style floors it, not always
    assert v["wait_5a_s"] == 0.0 and v["spill_kg"] < 50.0 and v["collision"] == 0.0
    assert 0.0 < v["harmony_straightness"] <= 1.0
    cycle = s.cycles[0]
    assert cycle.distance_m >= v["path_length_m"] > 0.8 * cycle.distance_m
    assert v["leaving_bucket_height_m"] < 1.2


def test_the_indicators_read_the_same_from_the_written_log(tmp_path: Path) -> None:
    log, result = _session()
    path = tmp_path / "v.mcap"
    write_log(result, log.config, path)
    back = ind.indicators(load_log(path)).values()
    same = ind.indicators(log).values()
    assert back.keys() == same.keys()
    for k, x in same.items():
        assert back[k] == pytest.approx(x, nan_ok=True), k
