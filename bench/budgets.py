"""Every performance budget in one table (``make bench``; README, "Performance").

Runs each benchmark below as its own process with ``--json``, in this order, then prints
one table: each budget's figure against its limit, measured in this run, met or by how
much it falls short. Writes the table and every benchmark's figures to
``runs/bench/budgets.json``. Nothing here asserts a speed; the exit code is 1 only when a
benchmark itself failed.

    .venv/bin/python bench/budgets.py            # the full lengths (about 20 minutes)
    .venv/bin/python bench/budgets.py --quick    # shortened runs (about 3 minutes)
    .venv/bin/python bench/budgets.py --only realtime --only memory   # the rest: as before
    .venv/bin/python bench/budgets.py --readme README.md   # and the table into the README
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "runs" / "bench" / "budgets.json"

#: benchmark: (its full-length arguments, its --quick arguments)
BENCHES: dict[str, tuple[list[str], list[str]]] = {
    "plant_step": (["--seconds", "60"], ["--seconds", "10"]),
    "cosim_speed": (["--cycles", "1"], ["--cycles", "1"]),
    "run_speed": (["--cycles", "2", "--ticks", "2000"], ["--cycles", "1", "--ticks", "1000"]),
    "study": (["--variants", "24"], ["--variants", "8"]),
    "realtime": (["--seconds", "300"], ["--seconds", "30", "--other-seconds", "20"]),
    "logger": ([], ["--frames", "50000", "--seconds", "3", "--repeat", "2"]),
    "replay_timing": (["--sim-s", "60"], ["--sim-s", "10"]),
    "memory": (["--sim-s", "3600"], ["--sim-s", "300"]),
    "transports": ([], ["--pings", "1000", "--burst", "20000"]),
}


def run_bench(name: str, args: list[str], tmp: Path) -> tuple[dict[str, Any] | None, str]:
    out = tmp / f"{name}.json"
    argv = [sys.executable, str(ROOT / "bench" / f"{name}.py"), *args, "--json", str(out)]
    print(f"== {name}: {' '.join(argv[1:-2])}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, stdin=subprocess.DEVNULL)
    took = time.perf_counter() - t0
    if proc.returncode != 0 or not out.exists():
        return None, f"failed with exit code {proc.returncode} after {took:.0f} s"
    doc = json.loads(out.read_text(encoding="utf-8"))
    doc["took_s"] = took
    doc["date"] = time.strftime("%Y-%m-%d")
    return doc, ""


def previous_run(path: Path) -> tuple[bool, dict[str, dict[str, Any]]]:
    """The earlier run written to ``path`` (whether it was quick, and its benchmarks), so
    that ``--only`` re-measures some budgets and keeps the others' figures."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False, {}
    made = time.strftime("%Y-%m-%d", time.localtime(path.stat().st_mtime))
    benches = {k: {"date": made, **v} for k, v in doc.get("benches", {}).items() if v is not None}
    return bool(doc.get("quick")), benches


def _value(row: dict[str, Any]) -> str:
    v = row["value"]
    return "n/a" if v is None else f"{v:.4g}"


def table(docs: dict[str, dict[str, Any] | None], errors: dict[str, str]) -> list[str]:
    rows: list[list[str]] = [["#", "budget", "measured", "limit", "", "note"]]
    for name, doc in docs.items():
        if doc is None:
            rows.append(["", name, "-", "-", "FAILED", errors[name]])
            continue
        for b in doc["budgets"]:
            op = ">=" if b["better"] == "higher" else "<="
            met = {True: "met", False: "NOT MET", None: "n/a"}[b["met"]]
            if b["met"] is False and b["value"]:
                value, limit = b["value"], b["limit"]
                factor = limit / value if b["better"] == "higher" else value / limit
                met += f" ({factor:.1f}x)"
            rows.append([b["number"], b["what"], f"{_value(b)} {b['unit']}",
                         f"{op} {b['limit']:g}", met, b["note"]])  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return lines


BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def write_readme(path: Path, block: list[str]) -> None:
    """Replace what stands between the markers in ``path`` with ``block``."""
    text = path.read_text(encoding="utf-8")
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"{path}: no {BEGIN} ... {END} markers")
    body = "\n".join(block)
    path.write_text(text[: start + len(BEGIN)] + "\n" + body + "\n" + text[end:], encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="shortened runs")
    p.add_argument("--only", action="append", choices=sorted(BENCHES), help="only these")
    p.add_argument("--out", type=Path, default=OUT, help=f"JSON output (default {OUT})")
    p.add_argument(
        "--readme",
        type=Path,
        default=None,
        metavar="PATH",
        help="also put the table between the bench:begin/end markers of this file",
    )
    args = p.parse_args(argv)
    chosen = [n for n in BENCHES if not args.only or n in args.only]
    docs: dict[str, dict[str, Any] | None] = {}
    errors: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in chosen:
            full, quick = BENCHES[name]
            docs[name], errors[name] = run_bench(name, quick if args.quick else full, Path(tmp))
    kept: list[str] = []
    if args.only:  # the budgets not re-measured keep the figures of the run before
        was_quick, before = previous_run(args.out)
        if was_quick == args.quick:
            kept = [n for n in BENCHES if n not in docs and n in before]
            docs = {n: docs.get(n) or before[n] for n in BENCHES if n in docs or n in kept}
    lines = table(docs, errors)
    print()
    print(f"performance budgets ({'quick' if args.quick else 'full'} run, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}):")  # fmt: skip
    print("\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"quick": args.quick, "table": lines, "benches": docs}, indent=1) + "\n",
        encoding="utf-8",
    )
    print(f"(figures in {args.out})")
    if args.readme is not None:
        kind = "quick" if args.quick else "full"
        head = f"`make bench`, {kind} run, {time.strftime('%Y-%m-%d')}:"
        if kept:
            dates = ", ".join(sorted({str((docs[n] or {}).get("date")) for n in kept}))
            today = time.strftime("%Y-%m-%d")
            head = f"`make bench`, {kind} run; {', '.join(chosen)} measured {today}, "
            head += f"the rest from the run of {dates}:"
        write_readme(args.readme, [head, "", "```", *lines, "```"])
    return 1 if any(d is None for d in docs.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
