"""The ``remote`` interface: python-can-remote clients of a hub (:mod:`bus.transports.hub`).

The hub is this provider's business: its default channel ``ws://127.0.0.1:54701/``, the
check that a hub listens before a client connects, starting one on demand on a loopback
address, and the one-line message when it goes away (python-can-remote raises
``WebsocketClosed`` on recv, ``BrokenPipeError`` on send, and ``OSError`` 107 from
``shutdown()`` once the hub is gone).
"""

from __future__ import annotations

import contextlib
import logging
import socket
from typing import ClassVar
from urllib.parse import urlparse

import can
from can_remote.websocket import WebsocketClosed

from bus.transports.base import BusError, BusSpec, Provider, Server, port_accepts
from bus.transports.hub import DEFAULT_PORT, Hub, ensure_hub, is_loopback, remote_channel

log = logging.getLogger(__name__)

#: Channel of the default hub.
DEFAULT_CHANNEL = remote_channel("127.0.0.1", DEFAULT_PORT)


def remote_address(spec: BusSpec) -> tuple[str, int] | None:
    """Host and port of a ``remote`` channel (``ws://host:port/``), else None."""
    if spec.interface != "remote" or spec.channel is None:
        return None
    text = str(spec.channel)
    url = urlparse(text if "://" in text else f"ws://{text}")
    if url.hostname is None:
        return None
    return url.hostname, url.port or DEFAULT_PORT


class RemoteProvider(Provider):
    interface = "remote"
    link_errors: ClassVar[tuple[type[BaseException], ...]] = (
        can.CanError,
        OSError,
        WebsocketClosed,
    )

    def default_channel(self) -> str:
        return DEFAULT_CHANNEL

    def check(self, spec: BusSpec) -> None:
        address = remote_address(spec)
        if address is None:
            raise BusError(
                f"interface remote needs a channel like {DEFAULT_CHANNEL}, got {spec.channel!r}"
            )
        if not port_accepts(*address):
            raise BusError(
                f"no hub listening on {spec.channel} (interface remote) — start one with "
                f"`loaderbus hub --host {address[0]} --port {address[1]}`"
            )

    def start_server(self, spec: BusSpec) -> Server | None:
        address = remote_address(spec)
        return None if address is None else ensure_hub(*address)

    def may_be_physical(self, spec: BusSpec) -> bool:
        address = remote_address(spec)
        # our own hub on this machine hosts a virtual bus; a hub elsewhere may bridge one
        return address is None or not is_loopback(address[0])

    def private_server(self) -> tuple[Server, BusSpec]:
        hub = Hub(port=0).start()
        return hub, hub.spec

    def lost_message(self, spec: BusSpec, exc: BaseException) -> str:
        gone = isinstance(exc, ConnectionError | EOFError | WebsocketClosed)
        how = "closed the connection" if gone else f"failed: {exc}"
        return f"bus lost: hub at {spec.channel} {how}"

    def close(self, bus: can.BusABC) -> None:
        try:
            bus.shutdown()
        except Exception as exc:  # the hub is gone; nothing left to do but free our side
            log.debug("bus %s shut down with %r (hub already gone?)", bus.channel_info, exc)
            sock = getattr(bus, "socket", None)
            if isinstance(sock, socket.socket):
                with contextlib.suppress(OSError):
                    sock.close()
            can.BusABC.shutdown(bus)  # mark it shut down, stop periodic tasks
