"""The same DBC serves real ECU firmware: ``cantools generate_c_source`` output compiles
warning-free as C99."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import dbc

GCC = shutil.which("gcc")


@pytest.mark.skipif(GCC is None, reason="gcc is not installed")
@pytest.mark.parametrize("options", [[], ["--no-floating-point-numbers"]], ids=["float", "int"])
def test_generated_c_compiles(tmp_path: Path, options: list[str]) -> None:
    assert GCC is not None
    gen = subprocess.run(
        [sys.executable, "-m", "cantools", "generate_c_source", *options, "-o", str(tmp_path),
         str(dbc.dbc_path())],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert gen.returncode == 0, gen.stderr
    sources = sorted(tmp_path.glob("*.c"))
    headers = sorted(tmp_path.glob("*.h"))
    assert len(sources) == 1 and len(headers) == 1, [p.name for p in tmp_path.iterdir()]
    header = headers[0].read_text()
    for name in ("eec1", "machine_controls", "sim_tick", "dm1_vehicle"):
        assert f"_{name}_pack(" in header, name  # one pack function per message
    obj = tmp_path / "wheel_loader.o"
    cc = subprocess.run(
        [GCC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(sources[0]), "-o", str(obj)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert cc.returncode == 0, cc.stderr
    assert obj.stat().st_size > 0
