"""The envelope (README, "The envelope"): one session per point, judged from its frames.

:func:`run_point` runs a session bus-less (:func:`loaderbus.cosim.run_cosim`) or over the
in-process bus (:func:`loaderbus.session.run_session`), logs it, summarises it as
``loaderbus run`` does, and :func:`check_cycle` judges each cycle's summary against the
issue's points 1-5 (arrival, path vs Eq. 5-7, harmony, emptying, return to the bank).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bus.mcaplog.reader import load_log
from bus.mcaplog.writer import McapLogWriter
from loaderbus import scenario
from loaderbus.cosim import run_cosim
from loaderbus.session import SessionResult, run_session
from loaderbus.summary import CycleSummary, SessionSummary, summarize
from operator_ecu import geometry

#: Tolerances of points 1-5 (issue 10).
FRAME_TOL_DEG = 4.0
ARTICULATION_TOL_DEG = 3.0
ARRIVAL_SPEED_MPS = 0.3
PATH_FACTOR = 1.5
REVERSE_EXTRA_M = 3.0
LIFTED_BY = 0.7  # dump height reached in the last 30 % of the outbound distance
WAIT_MAX_S = 2.0
EMPTYING_S = (2.0, 5.0)
BANK_LINE_TOL_M = 1.0
BANK_HEADING_TOL_DEG = 5.0
BANK_ARTICULATION_TOL_DEG = 5.0


def run_point(
    sets: Sequence[str],
    cycles: int = 1,
    over_bus: bool = False,
    max_sim_time_s: float | None = None,
    log: Path | None = None,
) -> tuple[SessionSummary, dict[str, Any]]:
    """One session with ``--set`` items; its summary and effective configuration (the
    bus log kept at ``log`` if given)."""
    cfg = scenario.build(None, list(sets))
    runner: Callable[..., SessionResult] = run_session if over_bus else run_cosim
    limit = max_sim_time_s if max_sim_time_s is not None else 60.0 + 60.0 * cycles
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bus.mcap" if log is None else log
        writer = McapLogWriter(path, config=cfg.to_dict(), background_flush=False)
        try:
            runner(
                cfg.plant,
                cfg.operator,
                cfg.workplace,
                cycles=cycles,
                max_sim_time_s=limit,
                listeners=[writer],
            )
        finally:
            writer.stop()
        return summarize(load_log(path)), cfg.to_dict()


def check_cycle(c: CycleSummary, cfg: dict[str, Any], last: bool) -> list[str]:
    """What cycle ``c`` misses of points 1-5 (empty: all met)."""
    out: list[str] = []
    ar = c.arrival
    wp = cfg["workplace"]
    if ar is None:
        return ["no arrival at the receiver"]
    if abs(ar.theta_deg - 90.0) > FRAME_TOL_DEG or abs(ar.rear_theta_deg - 90.0) > FRAME_TOL_DEG:
        out.append(f"1: frames at {ar.theta_deg:.1f}/{ar.rear_theta_deg:.1f} deg")
    if abs(ar.articulation_deg) > ARTICULATION_TOL_DEG:
        out.append(f"1: articulation {ar.articulation_deg:.1f} deg")
    if abs(ar.speed_mps) >= ARRIVAL_SPEED_MPS:
        out.append(f"1: speed {ar.speed_mps:.2f} m/s")
    half = 0.5 * cfg["plant"]["bucket"]["width"]
    b, length = wp["layout"]["b"], wp["receiver"]["length"]
    if ar.x_m - half < b - length / 2 - 1e-6 or ar.x_m + half > b + length / 2 + 1e-6:
        out.append(f"1: cutting edge {ar.x_m - half:.2f}..{ar.x_m + half:.2f} past the body")
    r_a, r_b, alpha = geometry.aim_at_origin(wp["layout"]["a"], ar.aim_x_m)
    eq57 = r_a * alpha + r_b * (geometry.HALF_PI - alpha)
    if not c.outbound_distance_m <= PATH_FACTOR * eq57:
        out.append(f"2: outbound {c.outbound_distance_m:.1f} m vs Eq. 5-7 {eq57:.1f} m")
    if not c.reverse_distance_m <= PATH_FACTOR * r_a * alpha + REVERSE_EXTRA_M:
        out.append(f"2: reverse {c.reverse_distance_m:.1f} m vs arc {r_a * alpha:.1f} m")
    if not c.lifted_at >= LIFTED_BY:
        out.append(f"3: dump height at {c.lifted_at:.2f} of the outbound distance")
    if c.wait_at_receiver_s > WAIT_MAX_S:
        out.append(f"3: waited {c.wait_at_receiver_s:.1f} s in 5a")
    if not EMPTYING_S[0] <= c.emptying_s <= EMPTYING_S[1]:
        out.append(f"4: emptying {c.emptying_s:.1f} s")
    if not last:
        bank = c.bank_arrival
        if bank is None:
            out.append("5: no return to the bank")
        elif (
            abs(bank.z_m - wp["layout"]["a"]) > BANK_LINE_TOL_M
            or abs(bank.theta_deg) > BANK_HEADING_TOL_DEG
            or abs(bank.articulation_deg) > BANK_ARTICULATION_TOL_DEG
        ):
            out.append(
                f"5: bank at z {bank.z_m:.2f}, theta {bank.theta_deg:.1f}, "
                f"articulation {bank.articulation_deg:.1f}"
            )
    if math.isnan(c.outbound_distance_m):
        out.append("2: no outbound distance")
    return out
