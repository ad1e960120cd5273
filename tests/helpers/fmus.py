"""FMUs for the tests: loaderbus's own (exported in-process) and the foreign test plant
(``tests/data/fmu/articulated_loader.py``, built with ``pythonfmu build`` as its team
would), and ways to break one."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from dbc.workplace import load_values
from loaderbus.fmu import export
from operator_ecu.params import load_operator
from plant_ecu.params import load_machine

DATA = Path(__file__).resolve().parents[1] / "data" / "fmu"
#: The foreign plant's source and its mapping file.
ARTICULATED_SOURCE = DATA / "articulated_loader.py"
ARTICULATED_MAP = DATA / "articulated_loader.toml"


def export_ours(directory: Path) -> tuple[Path, Path]:
    """(operator.fmu, plant.fmu) with the packaged parameters."""
    workplace = load_values()
    op = export.export("operator", directory / "operator.fmu", load_operator(), workplace)
    plant = export.export("plant", directory / "plant.fmu", load_machine(), workplace)
    return op.path, plant.path


def build_with_pythonfmu(source: Path, directory: Path) -> Path:
    """``pythonfmu build -f SOURCE -d DIRECTORY`` in a child process; the FMU."""
    directory.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [sys.executable, "-m", "pythonfmu", "build", "-f", str(source), "-d", str(directory)],
        check=True,
        capture_output=True,
        timeout=120,
        cwd=directory,
    )
    (fmu,) = directory.glob("*.fmu")
    return fmu


def rewrite(
    src: Path,
    dst: Path,
    member: str,
    old: str,
    new: str,
    renames: dict[str, str] | None = None,
) -> Path:
    """A copy of the FMU ``src`` with ``old`` replaced by ``new`` in ``member`` (and
    members renamed by ``renames``; ``old`` is replaced in those too)."""
    renames = renames or {}
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == member or item.filename in renames:
                text = data.decode("utf-8")
                if item.filename == member:
                    assert old in text, f"{old!r} not in {member}"
                data = text.replace(old, new).encode("utf-8")
            zout.writestr(renames.get(item.filename, item.filename), data)
    return dst


def copy(src: Path, dst: Path) -> Path:
    shutil.copy2(src, dst)
    return dst
