"""The loaderbus CAN contract: ``wheel_loader.dbc``, shipped as package data.

The DBC file is the one contract between the operator side and the machine side.
Locate it with :func:`dbc_path` (works from a source tree and from an installed wheel).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DBC_NAME = "wheel_loader.dbc"


def dbc_text() -> str:
    """The contract's DBC text, read from the installed package."""
    return resources.files(__name__).joinpath(DBC_NAME).read_text(encoding="utf-8")


def dbc_path() -> Path:
    """A filesystem path of the contract (the packaged file itself; packages are not zipped)."""
    path = resources.files(__name__).joinpath(DBC_NAME)
    return Path(str(path))
