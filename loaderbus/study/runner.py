"""One variant of a study: a session from configuration data, judged from its frames.

:func:`run_task` is what every executor calls, in this process, in a pool worker or on a
Dask worker: it takes a *task*, plain data (JSON-able: the variant's whole configuration,
the cycles, the time limit, the runner), never a model object, and returns the variant's
*result*, plain data too::

    task   = {"index", "key", "config": {plant, operator, workplace}, "cycles",
              "max_time", "runner": "cosim" | "bus" | "processes", "log": path or None}
    result = {"index", "key", "status": "ok" | "failed", "reason", "metrics": {...},
              "summary": summary.json's content, "indicators": {...},
              "wall_s", "cpu_s", "sim_time_s", "host", "pid"}

Runners: ``cosim`` (:func:`loaderbus.cosim.run_cosim`, the bus-less master: the
default), ``bus`` (:func:`loaderbus.session.run_session` over an in-process virtual
bus), ``processes`` (:func:`loaderbus.launcher.run`: the bus, logger and both ECUs as
processes). All three give frames; the summary (:func:`loaderbus.summary.summarize`),
the indicators and the metrics are computed from the decoded frames alike.

A variant fails, with its reason, when the site or machine is refused (a ``BadInput``
while building the session), the session raises, the machine collided (the bus's
VEHICLE_MOTION.Collision), or the operator did not complete its cycles within the time
limit (liveness). Every failure is a result, never an exception: the study goes on.
"""

from __future__ import annotations

import importlib
import math
import os
import socket
import time
from collections.abc import Callable, Mapping
from functools import cache
from typing import Any

from bus.mcaplog.reader import DecodedLog
from dbc.errors import BadInput, RunError
from loaderbus.study import indicators as indicators_mod
from loaderbus.study import metrics as metrics_mod
from loaderbus.summary import summarize

#: The runners, by name: module and function (imported when first used, so a worker
#: that runs bus-less sessions never loads the launcher and its viewer).
RUNNERS: dict[str, tuple[str, str]] = {
    "cosim": ("loaderbus.study.inprocess", "run_cosim_task"),
    "bus": ("loaderbus.study.inprocess", "run_bus_task"),
    "processes": ("loaderbus.study.processes", "run_processes_task"),
}
OK, FAILED = "ok", "failed"


class InjectedFault(RunError):
    """A fault a test asked for (``task["fault"] == "raise"``)."""


def judge(
    ind: indicators_mod.Indicators, session: Mapping[str, float], task: Mapping[str, Any]
) -> str:
    """Why a finished session counts as failed ("" when it does not)."""
    if ind.collision:
        return f"collision: {ind.collision_kind}"
    done = session.get("cycles_completed", math.nan)
    cycles = int(task["cycles"])
    if not done >= cycles:
        shown = "no" if math.isnan(done) else f"only {int(done)} of {cycles}"
        return (
            f"liveness: {shown} cycles completed within {float(task['max_time']):g} s "
            "of simulated time"
        )
    return ""


SessionRunner = Callable[[Mapping[str, Any]], tuple[DecodedLog, dict[str, float]]]


@cache
def session_runner(name: str) -> SessionRunner:
    """The function that runs a session for runner ``name`` (:data:`RUNNERS`)."""
    if name not in RUNNERS:
        raise BadInput(f"unknown runner {name!r}; use one of {', '.join(RUNNERS)}")
    module, func = RUNNERS[name]
    runner: SessionRunner = getattr(importlib.import_module(module), func)
    return runner


def _fault(task: Mapping[str, Any]) -> None:
    fault = task.get("fault")
    if fault == "exit":
        os._exit(70)  # a worker that dies: only the executor can tell
    if fault == "raise":
        raise InjectedFault("injected fault (test)")


def base_result(task: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "index": int(task["index"]),
        "key": str(task["key"]),
        "status": FAILED,
        "reason": "",
        "metrics": {},
        "summary": None,
        "indicators": None,
        "wall_s": 0.0,
        "cpu_s": 0.0,
        "sim_time_s": 0.0,
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }


def failed(task: Mapping[str, Any], reason: str) -> dict[str, Any]:
    """The result of a variant that produced nothing but a reason."""
    return {**base_result(task), "reason": reason}


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one variant (see the module docstring); never raises for a failed variant."""
    out = base_result(task)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        _fault(task)
        log, session = session_runner(str(task["runner"]))(task)
        summary = summarize(log).to_dict()
        ind = indicators_mod.indicators(log)
        out["summary"] = summary
        out["indicators"] = ind.to_dict()
        out["metrics"] = metrics_mod.values(summary, ind, session)
        out["sim_time_s"] = session["sim_time_s"]
        out["reason"] = judge(ind, session, task)
        out["status"] = FAILED if out["reason"] else OK
    except BadInput as e:
        out["reason"] = f"refused: {' '.join(str(e).split())}"
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:
        out["reason"] = f"error: {type(e).__name__}: {' '.join(str(e).split())}"
    out["wall_s"] = time.perf_counter() - wall0
    out["cpu_s"] = time.process_time() - cpu0
    return out
