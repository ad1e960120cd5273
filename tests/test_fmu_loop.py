"""Our operator FMU against our plant FMU, in fmpy, agrees with the bus-less session; the
README's closed loop runs where loaderbus cannot be imported.

Tolerances (:data:`TOLERANCE`; the FMUs see unquantised values every tick where the bus
quantises to the DBC's resolutions and sends PAYLOAD, CCVS1, ETC2 and LFE1 every 100 ms):

- reversing point (reverse -> forward) and arrival at the receiver: within 0.25 s and
  0.25 m, the arrival heading within 2 deg;
- the payload on the receiver when the cycle completes: within 5 % of the bus-less
  session's. The session starts with an empty bucket (issue 10), so the fill happens in
  the loop, and how much the bucket takes depends on the moment the operator leaves the
  pile, which the FMUs' unquantised, every-tick values shift (2 % held while the first
  bucket was preset full).

Measured when written (full first bucket): reversing point and arrival identical, payload
7495 kg against 7512 kg (0.2 %); with the empty-bucket start: reversing and arrival within
tolerance, payload 6795 kg against 7013 kg (3.1 %).
"""

from __future__ import annotations

import os
import re
import sys
import sysconfig
from pathlib import Path

import pytest
from helpers.fmus import export_ours
from helpers.processes import ROOT, run

from dbc.workplace import load_values
from loaderbus.fmu.loop import FmuLoop, cycle_marks, session_trace
from operator_ecu.params import load_operator
from plant_ecu.params import load_machine

TOLERANCE = {"t_s": 0.25, "m": 0.25, "deg": 2.0, "payload": 0.05}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return export_ours(tmp_path_factory.mktemp("fmus"))


def test_operator_fmu_against_plant_fmu_agrees_with_the_busless_session(
    fmus: tuple[Path, Path],
) -> None:
    ref = cycle_marks(
        session_trace(load_machine(), load_operator(), load_values(), cycles=1, max_sim_time_s=120)
    )
    with FmuLoop(*fmus, operator_parameters={"operator.session.cycles": 1}) as loop:
        got = cycle_marks(loop.run(cycles=1, max_sim_time_s=120))
    tol = TOLERANCE
    assert got.reversing_t_s == pytest.approx(ref.reversing_t_s, abs=tol["t_s"])
    assert got.reversing_x_m == pytest.approx(ref.reversing_x_m, abs=tol["m"])
    assert got.reversing_z_m == pytest.approx(ref.reversing_z_m, abs=tol["m"])
    assert got.arrival_t_s == pytest.approx(ref.arrival_t_s, abs=tol["t_s"])
    assert got.arrival_x_m == pytest.approx(ref.arrival_x_m, abs=tol["m"])
    assert got.arrival_z_m == pytest.approx(ref.arrival_z_m, abs=tol["m"])
    assert got.arrival_theta_deg == pytest.approx(ref.arrival_theta_deg, abs=tol["deg"])
    assert got.payload_kg == pytest.approx(ref.payload_kg, rel=tol["payload"])
    assert got.payload_kg > 0.8 * 7800.0  # a real bucket's worth, not a trickle


def _readme_script() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(
        r"<!-- fmu-loop:begin -->\n```python\n(.*?)```\n<!-- fmu-loop:end -->", text, re.S
    )
    assert block is not None, "README has no fmu-loop block"
    return block.group(1)


def test_the_readme_closed_loop_runs_with_fmpy_alone(
    fmus: tuple[Path, Path], tmp_path: Path
) -> None:
    for fmu in fmus:
        (tmp_path / fmu.name).write_bytes(fmu.read_bytes())
    script = tmp_path / "closed_loop.py"
    script.write_text(_readme_script())
    # -S: no site-packages processing, so the editable loaderbus install is not importable;
    # fmpy, numpy and cantools come from the venv's site-packages on PYTHONPATH
    env = {
        "PATH": os.environ.get("PATH", ""),
        "PYTHONPATH": sysconfig.get_paths()["purelib"],
        "TMPDIR": str(tmp_path),
        "PYTHONUNBUFFERED": "1",
    }
    probe = run([sys.executable, "-S", "-c", "import loaderbus"], timeout=60, env=env, cwd=tmp_path)
    assert probe.returncode != 0, "loaderbus is importable: the check proves nothing"
    done = run([sys.executable, "-S", str(script)], timeout=300, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0].startswith("reversing point at t = "), done.stdout
    cycle = re.match(
        r"loading cycle completed at t = ([\d.]+) s: (\d+) kg on the receiver", lines[-1]
    )
    assert cycle is not None, done.stdout
    assert float(cycle.group(1)) < 60.0 and int(cycle.group(2)) > 0.8 * 7800
