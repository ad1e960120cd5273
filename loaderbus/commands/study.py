"""``loaderbus study``: run a study, many variants of one session, into a table and figures."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from loaderbus.command import stop_on_signals
from loaderbus.study import builtin, driver, figures, results, runner, spec
from loaderbus.study.executors import DaskExecutor, Executor, PoolExecutor
from loaderbus.study.sensitivity import effects

#: One line for ``loaderbus --help``.
HELP = "run a study: variants of a session over a grid or sample, as a table and figures"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Run every variant of a study file (TOML: a base scenario, the parameters to vary, "
    "the metrics; see the README) as a lock-step session, in parallel over this "
    "machine's cores or on a Dask cluster. Results are written as variants finish: "
    "results.jsonl, results.csv, results.json (and .parquet) in the study folder, then "
    "figures. Built-in studies: " + ", ".join(builtin.NAMES) + "."
)

#: Variants up to which the table is printed at the end.
PRINT_ROWS = 40


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("study", metavar="FILE|NAME", help="a study file, or a built-in study name")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="study folder (default: studies/<name>/)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="complete an earlier run in the same folder: run only the variants missing "
        "from its results.jsonl (matched by the hash of each variant's configuration)",
    )
    p.add_argument(
        "-j",
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="worker processes (default: one per core)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run the variants on this Dask distributed scheduler instead",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument(
        "--over-bus",
        action="store_true",
        help="each session over an in-process virtual bus (default: bus-less co-simulation)",
    )
    how.add_argument(
        "--processes",
        action="store_true",
        help="each session as separate ECU processes over a hub (spot checks)",
    )
    p.add_argument(
        "--keep-logs", action="store_true", help="keep every variant's MCAP log in logs/"
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one parameter of every variant (repeatable)",
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress display")


def load_study(name: str) -> spec.Study:
    if name in builtin.NAMES and not Path(name).exists():
        return builtin.load(name)
    return spec.load(name)


def _executor(args: argparse.Namespace, out_dir: Path) -> Executor:
    if args.scheduler:
        return DaskExecutor(args.scheduler)
    if args.jobs is not None and args.jobs < 1:
        raise spec.StudyError(f"--jobs must be at least 1, got {args.jobs}")
    return PoolExecutor(args.jobs, log_path=out_dir / "workers.log")


def _label(study: spec.Study, v: spec.Variant) -> str:
    parts = [v.name] if v.name else []
    parts += [f"{k} = {val}" for k, val in v.params.items()]
    return ", ".join(parts) or f"variant {v.index}"


def write_figures(study: spec.Study, outcome: driver.Outcome) -> list[Path]:
    full = [(outcome.results.get(v.key) or {}).get("metrics") or {} for v in outcome.variants]
    logs = [
        (_label(study, v), driver.log_path(outcome.out_dir, v))
        for v in outcome.variants
        if v.index in study.overlay and driver.log_path(outcome.out_dir, v).exists()
    ]
    return figures.write_all(study, outcome.rows, full, outcome.out_dir, logs)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def format_table(study: spec.Study, rows: Sequence[Mapping[str, Any]]) -> str:
    """The table as text: one line per variant (parameters, status, metrics)."""
    cols = ["variant", *study.param_names, *study.draw_names, "status", *study.metrics]
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ["  ".join(x.rjust(w) for x, w in zip(line, widths, strict=True)) for line in cells]
    for r in rows:
        if r["status"] == runner.FAILED:
            lines.append(f"variant {r['variant']} failed: {r['reason']}")
    return "\n".join(lines)


def format_spread(study: spec.Study, rows: Sequence[Mapping[str, Any]]) -> str:
    """Per metric over the successful variants: min, median, max and the sensitivity's
    leading parameter."""
    ok = [r for r in rows if r["status"] == runner.OK]
    lines = [f"{'metric':>32} {'min':>10} {'median':>10} {'max':>10}  moved most by"]
    eff = effects(ok, [*study.param_names, *study.draw_names], list(study.metrics)) if ok else []
    for m in study.metrics:
        vals = sorted(float(r[m]) for r in ok if not math.isnan(float(r[m])))
        if not vals:
            continue
        top = next((e for e in eff if e.metric == m and not math.isnan(e.swing)), None)
        lead = "" if top is None else f"{top.parameter} (swing {top.swing:.3g}, S1 {top.s1:.2f})"
        lines.append(
            f"{m:>32} {vals[0]:>10.4g} {vals[len(vals) // 2]:>10.4g} {vals[-1]:>10.4g}  {lead}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    study = load_study(args.study)
    out_dir = args.out or Path("studies") / study.name
    runner_name = "processes" if args.processes else "bus" if args.over_bus else "cosim"
    options = driver.Options(
        out_dir=out_dir,
        runner=runner_name,
        resume=args.resume,
        keep_logs=args.keep_logs,
        figures=not args.no_figures,
        quiet=args.quiet,
        extra_sets=args.sets,
    )
    with stop_on_signals() as stop:
        outcome = driver.run_study(
            study, options, _executor(args, out_dir), stop, figure_writer=write_figures
        )
    return report(study, outcome, stop.exit_code(0))


def report(study: spec.Study, outcome: driver.Outcome, code: int, stream: Any = None) -> int:
    out = stream or sys.stdout
    rows = outcome.rows
    if len(rows) <= PRINT_ROWS:
        print(format_table(study, rows), file=out)
    if len(rows) > 2:
        print(format_spread(study, rows), file=out)
    n_failed, n_missing = len(outcome.failed), len(outcome.missing)
    rate = 60.0 * outcome.ran / outcome.wall_s if outcome.wall_s > 0 else 0.0
    print(
        f"{study.name}: {len(rows) - n_failed - n_missing} ok, {n_failed} failed, "
        f"{n_missing} missing of {len(rows)} variants; {outcome.ran} run now in "
        f"{outcome.wall_s:.1f} s ({rate:.1f} variants/min), {outcome.resumed} resumed",
        file=out,
    )
    print(f"table: {outcome.out_dir / results.CSV}", file=out)
    if outcome.interrupted:
        print(
            f"interrupted: what finished is kept; complete it with --resume --out "
            f"{outcome.out_dir}",
            file=out,
        )
    return code
