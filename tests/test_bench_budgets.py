"""The budget table of ``make bench`` (bench/budget.py, bench/budgets.py): which way a
budget is met, how a shortfall is stated, and that a failed benchmark shows as failed."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import budget  # noqa: E402
import budgets  # noqa: E402


def test_a_budget_is_met_in_its_own_direction() -> None:
    fast = budget.Budget("1", "speed", 250.0, 200.0, "x", "higher")
    slow = budget.Budget("1", "speed", 40.0, 200.0, "x", "higher")
    small = budget.Budget("2", "cost", 30.0, 50.0, "us", "lower")
    big = budget.Budget("2", "cost", 150.0, 50.0, "us", "lower")
    assert (fast.met, slow.met, small.met, big.met) == (True, False, True, False)
    assert slow.shortfall == "5.0x short"
    assert big.shortfall == "3.0x over"
    assert fast.shortfall == small.shortfall == ""
    assert budget.Budget("9", "memory", None, 1.0, "MiB", "lower").met is None


def test_report_writes_every_budget_with_its_verdict(tmp_path: Path) -> None:
    rows = [budget.Budget("6a", "p99", 0.7, 1.0, "ms", "lower"),
            budget.Budget("6b", "p99 loaded", 6.9, 2.0, "ms", "lower")]  # fmt: skip
    out = tmp_path / "x.json"
    budget.report("realtime", rows, {"idle": {"ticks": 10}}, out)
    doc = json.loads(out.read_text())
    assert [(b["number"], b["met"]) for b in doc["budgets"]] == [("6a", True), ("6b", False)]
    assert doc["figures"] == {"idle": {"ticks": 10}}
    assert doc["machine"]["cores"] >= 1


def test_the_table_shows_shortfalls_and_failed_benchmarks() -> None:
    good = {"budgets": [{**asdict(budget.Budget("5", "studies", 50.0, 200.0, "v/min", "higher")),
                         "met": False}]}  # fmt: skip
    lines = budgets.table({"study": good, "memory": None}, {"memory": "failed with exit code 1"})
    text = "\n".join(lines)
    assert "NOT MET (4.0x)" in text
    assert "FAILED" in text and "failed with exit code 1" in text


@pytest.mark.parametrize("name", sorted(budgets.BENCHES))
def test_every_benchmark_in_the_table_exists_and_takes_json(name: str) -> None:
    source = (BENCH / f"{name}.py").read_text(encoding="utf-8")
    assert "add_json_argument" in source and "report(" in source


def test_the_table_goes_between_the_readme_markers_and_nowhere_else(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\nbefore\n{budgets.BEGIN}\nold table\n{budgets.END}\nafter\n")
    budgets.write_readme(readme, ["```", "new table", "```"])
    text = readme.read_text()
    assert "old table" not in text and "new table" in text
    assert text.startswith("# x\nbefore\n") and text.endswith(f"{budgets.END}\nafter\n")
    budgets.write_readme(readme, ["again"])  # idempotent: the markers stay
    assert readme.read_text().count(budgets.BEGIN) == 1 and "new table" not in readme.read_text()
    (tmp_path / "bare.md").write_text("no markers\n")
    with pytest.raises(SystemExit, match="markers"):
        budgets.write_readme(tmp_path / "bare.md", ["x"])


def test_only_re_measures_its_budgets_and_keeps_the_others(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def row(number: str, value: float) -> dict[str, object]:
        return {**asdict(budget.Budget(number, "x", value, 1.0, "u", "lower")), "met": value <= 1}

    out, readme = tmp_path / "budgets.json", tmp_path / "README.md"
    earlier = {"memory": {"budgets": [row("9", 0.5)]}, "transports": {"budgets": [row("T1", 7.0)]}}
    out.write_text(json.dumps({"quick": False, "benches": earlier}))
    readme.write_text(f"{budgets.BEGIN}\n{budgets.END}\n")
    monkeypatch.setattr(
        budgets, "run_bench", lambda name, args, tmp: ({"budgets": [row("T1", 0.25)]}, "")
    )
    assert budgets.main(["--only", "transports", "--out", str(out), "--readme", str(readme)]) == 0
    doc = json.loads(out.read_text())
    assert doc["benches"]["transports"]["budgets"][0]["value"] == 0.25  # re-measured
    assert doc["benches"]["memory"]["budgets"][0]["value"] == 0.5  # kept from before
    text = readme.read_text()
    assert "transports measured" in text and "the rest from the run of" in text
    # a quick run never borrows a full run's figures
    assert budgets.main(["--only", "transports", "--quick", "--out", str(out)]) == 0
    assert list(json.loads(out.read_text())["benches"]) == ["transports"]
