"""Session summary from a decoded log: cycle boundaries, integrals, reversing point."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

import dbc
from loaderbus.summary import format_summary, summarize

PHASES = [  # (start_s, raw phase value), the paper's numbering x 10
    (0.0, 0),
    (2.0, 11),
    (3.0, 20),
    (10.0, 30),
    (12.0, 40),
    (13.0, 50),
    (20.0, 51),
    (22.0, 60),
    (25.0, 70),
    (30.0, 90),
    (40.0, 10),
    (45.0, 11),
    (46.0, 20),
]


@dataclass
class Series:
    t_s: np.ndarray
    signals: dict[str, np.ndarray]


@dataclass
class Log:
    dbc_text: str
    messages: dict[str, Series] = field(default_factory=dict)


def speed_at(t: np.ndarray) -> np.ndarray:
    """Reverse at 2 m/s from 3 s to 12 s, a linear ramp to +2 m/s at 13 s, then forward."""
    v = np.zeros_like(t)
    v[(t >= 3.0) & (t < 12.0)] = -2.0
    ramp = (t >= 12.0) & (t < 13.0)
    v[ramp] = -2.0 + 4.0 * (t[ramp] - 12.0)
    v[(t >= 13.0) & (t < 20.0)] = 2.0
    return v


def make_log() -> Log:
    t = np.round(np.arange(0.0, 60.0 + 1e-9, 0.02), 6)
    phase = np.zeros_like(t)
    for start, raw in PHASES:
        phase[t >= start] = raw
    count = np.where(t >= 25.0, 1.0, 0.0)
    receiver = np.clip((t - 23.0) / 2.0, 0.0, 1.0) * 8000.0
    log = Log(dbc.dbc_text())
    log.messages["OPERATOR_STATUS"] = Series(t, {"Phase": phase, "CycleCount": count})
    log.messages["VEHICLE_MOTION"] = Series(t, {"Speed": speed_at(t)})
    log.messages["VEHICLE_POSE"] = Series(
        t,
        {"PositionX": 5.0 + 0.1 * t, "PositionZ": 10.0 - 0.1 * t, "Orientation": 0.5 * t},
    )
    log.messages["IMPLEMENT_STATE"] = Series(t, {"BucketHeight": 0.1 * t})
    log.messages["LFE1"] = Series(t, {"EngineFuelRate": np.full_like(t, 36.0)})
    log.messages["PAYLOAD"] = Series(t, {"ReceiverPayload": receiver})
    return log


def test_cycles_split_at_the_next_loading_after_emptying() -> None:
    s = summarize(make_log())
    assert [c.completed for c in s.cycles] == [True, False]
    assert s.cycles[0].duration_s == pytest.approx(40.0)
    assert s.cycles[1].start_s == pytest.approx(40.0)
    assert [p.phase for p in s.cycles[1].phases] == [
        "P1_BUCKET_FILLING",
        "P1A_TILT_BACK",
        "P2_LEAVING_BANK",
    ]


def test_reversing_point_is_the_sign_change_from_reverse_to_forward() -> None:
    c = summarize(make_log()).cycles[0]
    assert c.reversing_point is not None
    assert c.reversing_point.x_m == pytest.approx(5.0 + 1.25, abs=1e-6)
    assert c.reversing_point.z_m == pytest.approx(10.0 - 1.25, abs=1e-6)
    # 9 s at 2 m/s, then half a second of the ramp at a mean of 1 m/s
    assert c.reverse_distance_m == pytest.approx(18.5, abs=0.01)


def test_integrals_and_arrival() -> None:
    s = summarize(make_log())
    c = s.cycles[0]
    # 18 m + 1 m (ramp) + 14 m forward
    assert c.distance_m == pytest.approx(33.0, abs=0.01)
    assert c.fuel_l == pytest.approx(40.0 * 36.0 / 3600.0)
    assert c.payload_t == pytest.approx(8.0)
    assert c.wait_at_receiver_s == pytest.approx(2.0)
    assert c.arrival is not None
    assert c.arrival.x_m == pytest.approx(7.0)
    assert c.arrival.bucket_height_m == pytest.approx(2.0)
    assert c.arrival.theta_deg == pytest.approx(10.0)
    t = s.totals
    assert t.tonnes == pytest.approx(8.0)
    assert t.duration_s == pytest.approx(60.0)
    assert t.tonnes_per_hour == pytest.approx(8.0 / (60.0 / 3600.0))
    assert t.tonnes_per_litre == pytest.approx(8.0 / 0.6)


def test_summary_dict_has_the_documented_keys_and_prints() -> None:
    s = summarize(make_log())
    d = s.to_dict()
    cycle = d["cycles"][0]
    for key in (
        "completed",
        "duration_s",
        "distance_m",
        "reversing_point",
        "reverse_distance_m",
        "arrival",
        "wait_at_receiver_s",
        "fuel_l",
        "payload_t",
        "phases",
    ):
        assert key in cycle
    assert set(cycle["arrival"]) == {
        "x_m",
        "z_m",
        "theta_deg",
        "bucket_height_m",
        "articulation_deg",
        "rear_theta_deg",
        "speed_mps",
        "aim_x_m",
        "lateral_offset_m",
    }
    assert set(cycle["reversing_point"]) == {"x_m", "z_m"}
    assert set(cycle["phases"][0]) == {"phase", "start_s", "end_s"}
    for key in ("tonnes", "fuel_l", "duration_s", "tonnes_per_hour", "tonnes_per_litre"):
        assert key in d["totals"]
    text = format_summary(s)
    assert (
        "t/h" in text and len(text.splitlines()) == 2 + 2 + 2 + 1  # + how it ended
    )  # head, rule, 2 cycles, rule, total


def test_empty_log_gives_an_empty_summary() -> None:
    s = summarize(Log(dbc.dbc_text()))
    assert s.cycles == [] and s.totals.tonnes == 0.0
