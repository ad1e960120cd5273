"""The workplace layout (paper §4, Fig. 10a/12): bank, pile, load receiver, start pose.

Shared site description: the plant simulates it physically, the operator plans on it.
Values and their units and sources are in ``workplace.toml``.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from dbc import parameters


@dataclass(frozen=True)
class Workplace:
    a: float  # m, the loader leaves the bank along z = a
    b: float  # m, centre of the receiver along its side line; approach line x = b
    receiver_length: float  # m, extent along x, centred on b
    receiver_width: float  # m, extent into z < 0
    receiver_height: float  # m, side board height (top of the boards over ground)
    receiver_floor: float  # m, the body's floor over ground
    receiver_capacity: float  # kg
    passes: int  # buckets per receiver
    pile_repose_angle: float  # deg
    pile_height: float  # m
    pile_density: float  # kg/m^3
    pile_sticky_fraction: float  # 1, share of a fill that clings until shaken loose
    start_x: float  # m, front axle x at the start (z = a)
    start_theta: float  # deg
    start_bucket_full: bool

    @property
    def receiver_x_min(self) -> float:
        return self.b - self.receiver_length / 2.0

    @property
    def receiver_x_max(self) -> float:
        return self.b + self.receiver_length / 2.0

    def dump_position(
        self, cycle: int, bucket_width: float, passes: int, margin: float = 0.0
    ) -> float:
        """b_k, the aim point of pass ``cycle`` along the receiver (x of its approach
        line): ``passes`` buckets of ``bucket_width`` spread evenly over the body's
        length less ``margin`` kept clear at each end (at most what the bucket leaves
        free), ``b_k = x_min + w/2 + m + (k mod passes + 1/2) (length - w - 2m) /
        passes``. The operator aims there; the analysis of a log measures the arrival
        against it."""
        w = min(bucket_width, self.receiver_length)
        n = max(1, passes)
        free = self.receiver_length - w
        m = min(max(0.0, margin), free / 2.0)
        span = free - 2.0 * m
        return self.receiver_x_min + w / 2.0 + m + ((cycle % n) + 0.5) * span / n

    @classmethod
    def from_values(cls, v: Mapping[str, Any]) -> Workplace:
        """The workplace from plain values; :class:`~dbc.parameters.ConfigError` (one line
        naming the parameter) when one is missing or out of its range."""
        parameters.check_ranges(v, workplace_ranges(), "workplace")
        try:
            wp = cls(
                a=float(v["layout"]["a"]),
                b=float(v["layout"]["b"]),
                receiver_length=float(v["receiver"]["length"]),
                receiver_width=float(v["receiver"]["width"]),
                receiver_height=float(v["receiver"]["height"]),
                receiver_floor=float(v["receiver"]["floor_height"]),
                receiver_capacity=float(v["receiver"]["capacity"]),
                passes=_whole(v["receiver"]["passes"], "receiver.passes"),
                pile_repose_angle=float(v["pile"]["repose_angle"]),
                pile_height=float(v["pile"]["height"]),
                pile_density=float(v["pile"]["density"]),
                pile_sticky_fraction=float(v["pile"]["sticky_fraction"]),
                start_x=float(v["start"]["x"]),
                start_theta=float(v["start"]["theta"]),
                start_bucket_full=bool(v["start"]["bucket_full"]),
            )
        except KeyError as e:
            raise parameters.ConfigError(f"workplace: missing parameter {e}") from e
        except (TypeError, ValueError) as e:
            raise parameters.ConfigError(f"workplace: not a number: {e}") from e
        wp.validate()
        return wp

    def validate(self) -> None:
        """Raise :class:`~dbc.parameters.ConfigError` for a value out of its physical range."""
        for name, value in (
            ("layout.a", self.a),
            ("layout.b", self.b),
            ("receiver.length", self.receiver_length),
            ("receiver.width", self.receiver_width),
            ("receiver.height", self.receiver_height),
            ("receiver.floor_height", self.receiver_floor),
            ("receiver.capacity", self.receiver_capacity),
            ("pile.height", self.pile_height),
            ("pile.density", self.pile_density),
        ):
            if not (math.isfinite(value) and value > 0):
                raise parameters.ConfigError(f"workplace: {name} = {value:g}: must be > 0")
        if self.receiver_floor >= self.receiver_height:
            raise parameters.ConfigError(
                f"workplace: receiver.floor_height = {self.receiver_floor:g} m must be below "
                f"the side boards (receiver.height = {self.receiver_height:g} m)"
            )
        if self.passes < 1:
            raise parameters.ConfigError(
                f"workplace: receiver.passes = {self.passes}: must be >= 1"
            )
        if not 0.0 <= self.pile_sticky_fraction < 1.0:
            raise parameters.ConfigError(
                f"workplace: pile.sticky_fraction = {self.pile_sticky_fraction:g}: "
                "must be at least 0 and below 1"
            )
        if not 0 < self.pile_repose_angle < 90:
            raise parameters.ConfigError(
                f"workplace: pile.repose_angle = {self.pile_repose_angle:g}: "
                "must be between 0 and 90 deg (exclusive)"
            )
        for name, value in (("start.x", self.start_x), ("start.theta", self.start_theta)):
            if not math.isfinite(value):
                raise parameters.ConfigError(f"workplace: {name} = {value}: must be finite")


@functools.cache
def workplace_ranges() -> dict[str, tuple[float, float, str]]:
    """The allowed range of every numeric workplace value, from the packaged file."""
    return parameters.parameter_ranges(default_document())


def _whole(value: Any, name: str) -> int:
    """An integer parameter: 4 or 4.0, never 2.5 (a truncated count would pass silently)."""
    number = float(value)
    if isinstance(value, bool) or not (math.isfinite(number) and number.is_integer()):
        raise parameters.ConfigError(f"workplace: {name} = {value!r}: must be a whole number")
    return int(number)


def default_document() -> dict[str, Any]:
    text = resources.files("dbc").joinpath("workplace.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def load_values(path: str | Path | None = None, sets: Sequence[str] = ()) -> dict[str, Any]:
    """Plain workplace values: the default file (or ``path``) with ``--set`` overrides applied.

    ``sets`` items are ``section.key=value`` relative to the workplace (``layout.b=15``).
    """
    doc = default_document() if path is None else parameters.read_toml(path)
    return parameters.apply_overrides(parameters.load_parameters(doc), sets)


def load_workplace(path: str | Path | None = None, sets: Sequence[str] = ()) -> Workplace:
    return Workplace.from_values(load_values(path, sets))
