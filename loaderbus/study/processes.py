"""A variant's session as separate processes (``--processes``): the bus, logger, operator-ecu
and plant-ecu started by :func:`loaderbus.launcher.run`, its MCAP log read back.

The launcher stops the processes when it sees the operator done, some ticks after the
fact (it looks every 0.25 s of wall time), so the log is cut after the tick in which the
operator first reported its cycles complete (OPERATOR_STATUS goes out every tick): where
the in-process runners stop. Then the three runners judge the same frames.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from bus.mcaplog.reader import DecodedLog, decode_frames, load_log
from dbc import contract
from dbc.errors import RunError
from loaderbus import analysis, launcher


def trimmed(log: DecodedLog, cycles: int) -> DecodedLog:
    """``log`` up to the end of the tick in which OPERATOR_STATUS first counted
    ``cycles`` (unchanged if it never did), decoded anew."""
    count = analysis.sampled(log, "cycle_count")
    reached = np.flatnonzero(count.v >= cycles)
    if reached.size == 0:
        return log
    t_done = float(count.t[reached[0]])
    keep = np.flatnonzero(log.frames.t_s <= t_done + 1e-9)
    if keep.size == len(log.frames):
        return log
    frames = [log.frames.frame(int(i)) for i in keep]
    table, series = decode_frames(frames, analysis.database_from_text(log.dbc_text))
    return DecodedLog(log.dbc_text, log.config, table, series, log.complete)


def run_processes_task(task: Mapping[str, Any]) -> tuple[DecodedLog, dict[str, float]]:
    """Run the variant as ECU processes; the configuration goes to them as a scenario
    file holding the whole effective configuration."""
    with tempfile.TemporaryDirectory(prefix="loaderbus-variant-") as tmp:
        out = Path(tmp) / "run"
        scenario_file = Path(tmp) / "variant.toml"
        scenario_file.write_text(tomli_w.dumps(task["config"]), encoding="utf-8")
        result = launcher.run(
            launcher.RunOptions(
                out_dir=out,
                cycles=int(task["cycles"]),
                scenario_file=scenario_file,
                max_sim_time_s=float(task["max_time"]),
                report=False,
            )
        )
        if result.interrupted:
            raise KeyboardInterrupt
        log_path = out / "bus.mcap"
        if not log_path.exists():
            raise RunError("; ".join(result.errors) or "the processes wrote no log")
        log = trimmed(load_log(log_path), int(task["cycles"]))
        if task.get("log"):
            Path(task["log"]).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(log_path, task["log"])
    # "only N of M cycles completed" is judged from the frames, as for every runner
    problems = [e for e in result.errors if not e.startswith("only ")]
    problems += [f"{c.name} exited with {c.returncode}" for c in result.children if c.returncode]
    if problems:
        raise RunError("; ".join(problems))
    ticks = log.messages.get(contract.SIM_TICK)
    ends = [float(m.t_s[-1]) for m in log.messages.values() if len(m.t_s)]
    count = analysis.sampled(log, "cycle_count")
    session = {
        "sim_time_s": max(ends, default=0.0),
        "cycles_completed": float(count.v.max()) if len(count) else math.nan,
        "ticks": float(len(ticks.t_s)) if ticks is not None else math.nan,
        "frames": float(len(log.frames)),
    }
    return log, session
