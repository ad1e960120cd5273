"""Run a study: its variants on an executor, the journal and table as they finish,
``--resume``, the figures at the end (the library under ``loaderbus study``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from loaderbus.study import results, runner, spec
from loaderbus.study.executors import Executor, PoolExecutor
from loaderbus.study.progress import StudyProgress
from loaderbus.study.spec import Study, StudyError, Variant

#: Seconds between two refreshes of the table while the study runs.
REFRESH_S = 2.0
LOGS = "logs"


@dataclass
class Options:
    out_dir: Path
    runner: str = "cosim"
    resume: bool = False
    keep_logs: bool = False
    figures: bool = True
    quiet: bool = False
    extra_sets: Sequence[str] = ()


@dataclass
class Outcome:
    """What a study run left: the table's rows, counts and where everything is."""

    out_dir: Path
    rows: list[dict[str, Any]]
    variants: list[Variant]
    ran: int  # variants run now
    resumed: int  # variants whose result was taken from the journal
    interrupted: bool
    wall_s: float
    cpu_s: float  # summed over the variants run now (their sessions' processes)
    workers: int
    figures: list[Path] = field(default_factory=list)
    results: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == runner.FAILED]

    @property
    def missing(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == results.MISSING]


def log_path(out_dir: Path, v: Variant) -> Path:
    return out_dir / LOGS / f"{v.index:05d}-{v.key}.mcap"


def tasks_for(
    study: Study, variants: Sequence[Variant], options: Options, skip: Mapping[str, Any]
) -> list[dict[str, Any]]:
    """The tasks still to run (a key run once even if two variants share it)."""
    keep = set(range(len(variants))) if options.keep_logs else set(study.overlay)
    seen: set[str] = set(skip)
    out = []
    for v in variants:
        if v.key in seen:
            continue
        seen.add(v.key)
        task: dict[str, Any] = {
            "index": v.index,
            "key": v.key,
            "config": v.config,
            "cycles": study.cycles,
            "max_time": study.max_time,
            "runner": options.runner,
            "log": str(log_path(options.out_dir, v)) if v.index in keep else None,
        }
        if v.index in study.faults:
            task["fault"] = study.faults[v.index]
        out.append(task)
    return out


def _prepare(out_dir: Path, resume: bool) -> None:
    journal = out_dir / results.JOURNAL
    if journal.exists() and not resume:
        raise StudyError(
            f"{out_dir} holds the results of an earlier run; --resume to complete it, or "
            "--out another folder"
        )
    out_dir.mkdir(parents=True, exist_ok=True)


def run_study(
    study: Study,
    options: Options,
    executor: Executor | None = None,
    stop: threading.Event | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    figure_writer: Callable[[Study, Outcome], list[Path]] | None = None,
) -> Outcome:
    """Run every variant not yet in the journal; write the journal, table and figures."""
    variants = spec.variants(study, options.extra_sets)
    out_dir = options.out_dir
    _prepare(out_dir, options.resume)
    results.write_study(study, variants, options.runner, out_dir)
    journal = results.Journal(out_dir / results.JOURNAL)
    done = journal.load() if options.resume else {}
    known = {v.key for v in variants}
    done = {k: r for k, r in done.items() if k in known}
    tasks = tasks_for(study, variants, options, done)
    executor = executor or PoolExecutor()
    stop = stop or threading.Event()
    resumed_failed = sum(1 for v in variants if done.get(v.key, {}).get("status") == runner.FAILED)
    counts = _counts(variants, tasks)
    wall0 = time.monotonic()
    last_refresh = [0.0]
    cpu = [0.0]
    progress = StudyProgress(
        len(variants),
        resumed=len(variants) - sum(counts.values()),
        resumed_failed=resumed_failed,
        quiet=options.quiet,
        title=study.name,
    )

    def finished(result: dict[str, Any]) -> None:
        journal.append({**result, "runner": options.runner})
        done[result["key"]] = result
        cpu[0] += float(result.get("cpu_s", 0.0))
        for _ in range(counts.get(result["key"], 1)):
            progress.update(result["status"] == runner.OK)
        if on_result is not None:
            on_result(result)
        if time.monotonic() - last_refresh[0] > REFRESH_S:
            results.write_tables(study, results.table(study, variants, done), out_dir)
            last_refresh[0] = time.monotonic()

    try:
        with progress:
            executor.run(tasks, finished, stop)
    finally:
        journal.close()
        rows = results.table(study, variants, done)
        results.write_tables(study, rows, out_dir)
    outcome = Outcome(
        out_dir=out_dir,
        rows=rows,
        variants=variants,
        ran=sum(1 for t in tasks if t["key"] in done),
        resumed=len(variants) - sum(counts.values()),
        interrupted=stop.is_set(),
        wall_s=time.monotonic() - wall0,
        cpu_s=cpu[0],
        workers=int(getattr(executor, "workers", 0)),
        results=done,
    )
    if options.figures and figure_writer is not None and not outcome.interrupted:
        outcome.figures = figure_writer(study, outcome)
    return outcome


def _counts(variants: Sequence[Variant], tasks: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """key -> how many variants each task stands for (identical configurations)."""
    todo = {t["key"] for t in tasks}
    out: dict[str, int] = {}
    for v in variants:
        if v.key in todo:
            out[v.key] = out.get(v.key, 0) + 1
    return out
