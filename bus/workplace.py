"""The workplace layout (paper §4, Fig. 10a/12): bank, pile, load receiver, start pose.

Shared site description: the plant simulates it physically, the operator plans on it.
Values and their units and sources are in ``workplace.toml``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from bus import config


@dataclass(frozen=True)
class Workplace:
    a: float  # m, the loader leaves the bank along z = a
    b: float  # m, centre of the receiver along its side line; approach line x = b
    receiver_length: float  # m, extent along x, centred on b
    receiver_width: float  # m, extent into z < 0
    receiver_height: float  # m, side board height
    receiver_capacity: float  # kg
    passes: int  # buckets per receiver
    pile_repose_angle: float  # deg
    pile_height: float  # m
    pile_density: float  # kg/m^3
    start_x: float  # m, front axle x at the start (z = a)
    start_theta: float  # deg
    start_bucket_full: bool

    @property
    def receiver_x_min(self) -> float:
        return self.b - self.receiver_length / 2.0

    @property
    def receiver_x_max(self) -> float:
        return self.b + self.receiver_length / 2.0

    @classmethod
    def from_values(cls, v: Mapping[str, Any]) -> Workplace:
        try:
            return cls(
                a=float(v["layout"]["a"]),
                b=float(v["layout"]["b"]),
                receiver_length=float(v["receiver"]["length"]),
                receiver_width=float(v["receiver"]["width"]),
                receiver_height=float(v["receiver"]["height"]),
                receiver_capacity=float(v["receiver"]["capacity"]),
                passes=int(v["receiver"]["passes"]),
                pile_repose_angle=float(v["pile"]["repose_angle"]),
                pile_height=float(v["pile"]["height"]),
                pile_density=float(v["pile"]["density"]),
                start_x=float(v["start"]["x"]),
                start_theta=float(v["start"]["theta"]),
                start_bucket_full=bool(v["start"]["bucket_full"]),
            )
        except KeyError as e:
            raise config.ConfigError(f"workplace: missing parameter {e}") from e


def default_document() -> dict[str, Any]:
    text = resources.files("bus").joinpath("workplace.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def load_values(path: str | Path | None = None, sets: Sequence[str] = ()) -> dict[str, Any]:
    """Plain workplace values: the default file (or ``path``) with ``--set`` overrides applied.

    ``sets`` items are ``section.key=value`` relative to the workplace (``layout.b=15``).
    """
    doc = default_document() if path is None else config.read_toml(path)
    return config.apply_overrides(config.load_parameters(doc), sets)


def load_workplace(path: str | Path | None = None, sets: Sequence[str] = ()) -> Workplace:
    return Workplace.from_values(load_values(path, sets))
