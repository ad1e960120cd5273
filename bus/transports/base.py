"""What every transport shares: the bus description, its errors, and the provider hooks.

A :class:`Provider` is what loaderbus knows about one python-can interface beyond
opening it: its default channel, what to check before opening (a hub that must be
listening), a server to start on demand, what a lost link looks like and how to say
it in one line, how to close a bus whose peer is gone, and whether it can be a bus with
a real machine on it. The registry in :mod:`bus.transports` maps interface names to
providers; an interface without one gets :class:`Provider`'s defaults.
"""

from __future__ import annotations

import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import can

from dbc.errors import LinkError

#: Where each value of a :class:`BusSpec` came from (for messages and ``--help``).
SOURCES = ("flag", "environment", "config file", "default")


class BusError(LinkError, can.CanInitializationError):
    """A bus could not be opened; the message names interface, channel and a remedy."""


class BusLost(LinkError, can.CanOperationError):
    """The link to a bus in use broke (the hub died); the message is one line for users
    (``bus lost: ...``)."""

    prefix = ""


@dataclass(frozen=True)
class BusSpec:
    """Everything needed to open one bus: interface, channel, bitrate and extra kwargs."""

    interface: str
    channel: str | int | None = None
    bitrate: int | None = None
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    #: Which layer chose the interface (one of :data:`SOURCES`).
    source: str = "default"

    def describe(self) -> str:
        """``interface on channel`` for log lines and error messages."""
        where = f" on {self.channel}" if self.channel is not None else ""
        return f"{self.interface}{where}"


class Server(Protocol):
    """A transport's server process (a hub), started on demand; stop it when done."""

    def describe(self) -> str:
        """Where it serves, for messages (``hub on ws://127.0.0.1:54701/ (pid 4242)``)."""
        ...

    def running(self) -> bool: ...

    def stop(self) -> int | None: ...


def port_accepts(host: str, port: int, timeout: float = 0.5) -> bool:
    """True when a TCP connection to ``host:port`` is accepted right now."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


class Provider:
    """The hooks of one interface; the defaults fit a plain python-can interface."""

    #: The python-can interface name.
    interface: ClassVar[str] = ""
    #: True when buses of this interface connect only within one process.
    in_process: ClassVar[bool] = False
    #: What ``recv``/``send`` raise when the link is gone.
    link_errors: ClassVar[tuple[type[BaseException], ...]] = (can.CanError, OSError)

    def default_channel(self) -> str | None:
        """The channel used when nothing names one."""
        return None

    def check(self, spec: BusSpec) -> None:
        """Raise :class:`BusError` (with a remedy) when ``spec`` cannot be opened now."""

    def open_hint(self, spec: BusSpec) -> str:
        """Advice added to a failed open's message."""
        return ""

    def start_server(self, spec: BusSpec) -> Server | None:
        """Start what ``spec`` needs to be opened (a hub) if it is not running; None
        when nothing was started."""
        return None

    def private_server(self) -> tuple[Server, BusSpec] | None:
        """A server of this transport's own on a free address, for one session (stop it
        when done), and the spec of its bus; None when the transport needs no server."""
        return None

    def lost_message(self, spec: BusSpec, exc: BaseException) -> str:
        """One line saying which bus was lost and how (``exc``: what recv/send raised)."""
        return f"bus lost: {spec.describe()}: {exc}"

    def close(self, bus: can.BusABC) -> None:
        """Shut ``bus`` down (it may raise; :func:`bus.transports.close_bus` absorbs it)."""
        bus.shutdown()

    def may_be_physical(self, spec: BusSpec) -> bool:
        """Whether ``spec`` may be a bus with a real machine on it (the interlock asks):
        True unless this interface is known to be simulation only."""
        return True
