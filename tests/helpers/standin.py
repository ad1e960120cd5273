"""A stand-in python-can interface for the interlock's tests: it stands for hardware
(loaderbus knows nothing about it) and notes every attempt to open it."""

from __future__ import annotations

from typing import Any

import can

#: Channels somebody tried to open, in order.
OPENED: list[str] = []


class StandInBus(can.BusABC):
    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        OPENED.append(str(channel))
        raise can.CanInitializationError("the stand-in has no hardware behind it")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("the stand-in has no hardware behind it")


def register() -> None:
    """Make ``-i standin`` known to python-can (in this process)."""
    can.interfaces.BACKENDS["standin"] = ("helpers.standin", "StandInBus")
    if "standin" not in can.VALID_INTERFACES:
        can.VALID_INTERFACES = frozenset({*can.VALID_INTERFACES, "standin"})
