"""The built-in studies, shipped as study files: ``fig15``, ``fig16``, ``fig17`` (the
paper's adaptation experiments) and ``robustness`` (the envelope)."""

from __future__ import annotations

import tomllib
from importlib import resources

from loaderbus.study import spec

NAMES = ("fig15", "fig16", "fig17", "robustness")


def text(name: str) -> str:
    """The study file of a built-in study."""
    return resources.files(__name__).joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load(name: str) -> spec.Study:
    """A built-in study, parsed."""
    if name not in NAMES:
        raise spec.StudyError(f"no built-in study {name!r}; built in: {', '.join(NAMES)}")
    return spec.parse(tomllib.loads(text(name)), source=f"built-in {name}", default_name=name)
