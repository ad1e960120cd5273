"""A study's results on disk: the journal written as variants finish, and the table.

The study folder::

    study.json       the study as run: its parameters, metrics and every variant's key
    results.jsonl    the journal: one line per finished variant, appended and flushed as
                     it finishes (in finish order, with wall time and worker); --resume
                     reads it and re-runs only the variants whose key has no line
    results.csv      the table: one row per variant, in variant order; refreshed while
    results.json     the study runs (at most every REFRESH_S seconds) and at its end
    results.parquet  (when pyarrow is installed, as it is with rerun-sdk)
    figures/         the PNGs (loaderbus.study.figures)
    logs/            each variant's MCAP log with --keep-logs

A row holds ``variant``, ``name``, ``replicate``, ``key``, the varied parameters, the
replicate draws, ``status`` (ok / failed / missing), ``reason`` and the metrics. The
table carries nothing that depends on how or where a variant ran (no wall time, no
worker), so it is bit-identical across runs and executors: floats are written with
Python's shortest round-trip repr, NaN as an empty CSV field and ``null`` in JSON.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import pyarrow as pa
import pyarrow.parquet as pq

from loaderbus.study.spec import Study, Variant

JOURNAL, CSV, JSON, PARQUET, STUDY = (
    "results.jsonl",
    "results.csv",
    "results.json",
    "results.parquet",
    "study.json",
)
FIXED = ("variant", "name", "replicate", "key")
STATUS = ("status", "reason")
MISSING = "missing"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class Journal:
    """``results.jsonl``: one JSON line per finished variant, flushed at once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] | None = None

    def load(self) -> dict[str, dict[str, Any]]:
        """key -> the last result written for it; a torn last line (a killed run) is
        ignored."""
        out: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return out
        with open(self.path, encoding="utf-8") as f:
            for line in f:
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(entry, dict) and "key" in entry:
                    out[str(entry["key"])] = entry
        return out

    def append(self, result: Mapping[str, Any]) -> None:
        if self._file is None:
            self._repair()
            self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._file.write(json.dumps(result, separators=(",", ":")) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def _repair(self) -> None:
        """End a torn last line, so the next entry starts on its own line."""
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, "rb+") as f:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    f.write(b"\n")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def columns(study: Study) -> list[str]:
    return [*FIXED, *study.param_names, *study.draw_names, *STATUS, *study.metrics]


def row(study: Study, variant: Variant, result: Mapping[str, Any] | None) -> dict[str, Any]:
    """The table's row of one variant (``status = missing`` without a result)."""
    out: dict[str, Any] = {
        "variant": variant.index,
        "name": variant.name,
        "replicate": variant.replicate,
        "key": variant.key,
    }
    out.update({n: variant.params.get(n) for n in study.param_names})
    out.update({n: variant.draws.get(n) for n in study.draw_names})
    metrics = {} if result is None else result.get("metrics") or {}
    out["status"] = MISSING if result is None else str(result["status"])
    out["reason"] = "" if result is None else str(result.get("reason", ""))
    for m in study.metrics:
        v = metrics.get(m)
        out[m] = math.nan if v is None else float(v)
    return out


def table(
    study: Study, variants: Sequence[Variant], results: Mapping[str, Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """One row per variant, in variant order."""
    return [row(study, v, results.get(v.key)) for v in variants]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, list | tuple):
        return json.dumps(v)
    return str(v)


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def csv_bytes(rows: Iterable[Mapping[str, Any]], cols: Sequence[str]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue().encode("utf-8")


def json_bytes(study: Study, rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> bytes:
    doc = {
        "study": study.name,
        "columns": list(cols),
        "rows": [{c: _json_value(r.get(c)) for c in cols} for r in rows],
    }
    return (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode("utf-8")


def _arrow_column(values: list[Any]) -> pa.Array:
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {int} and kinds:
        return pa.array(values, type=pa.int64())
    if kinds <= {int, float} and kinds:
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else _cell(v) for v in values], type=pa.string())


def write_parquet(rows: Sequence[Mapping[str, Any]], cols: Sequence[str], path: Path) -> None:
    arrays = [_arrow_column([r.get(c) for r in rows]) for c in cols]
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.Table.from_arrays(arrays, names=list(cols)), tmp)
    os.replace(tmp, path)


def write_tables(study: Study, rows: Sequence[Mapping[str, Any]], out_dir: Path) -> list[Path]:
    """``results.csv``, ``results.json`` and ``results.parquet``, each written whole and
    renamed into place (a reader never sees half a table)."""
    cols = columns(study)
    _atomic_write(out_dir / CSV, csv_bytes(rows, cols))
    _atomic_write(out_dir / JSON, json_bytes(study, rows, cols))
    paths = [out_dir / CSV, out_dir / JSON]
    with contextlib.suppress(pa.ArrowException, OSError):
        write_parquet(rows, cols, out_dir / PARQUET)
        paths.append(out_dir / PARQUET)
    return paths


def write_study(study: Study, variants: Sequence[Variant], runner: str, out_dir: Path) -> Path:
    doc = {
        **study.to_dict(),
        "runner": runner,
        "columns": columns(study),
        "variant_list": [v.describe() for v in variants],
    }
    path = out_dir / STUDY
    _atomic_write(path, (json.dumps(doc, indent=1, default=str) + "\n").encode("utf-8"))
    return path


def read_table(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``results.json``."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    return [dict(r) for r in doc["rows"]]
