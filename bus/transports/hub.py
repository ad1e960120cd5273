"""The bus hub: a server speaking python-can-remote's protocol, as a child process.

The child is :mod:`bus.transports.hub_server` (python-can-remote's protocol with its holes closed:
no files served, every frame checked before fan-out, sizes and connections bounded).
Every client of the hub gets its own ``virtual`` bus inside the server process, so all
clients see each other's frames, in order, over TCP, nothing lost. The hub binds to
127.0.0.1 unless told otherwise.

    with Hub(port=free_port()) as hub:
        bus = open_bus(hub.spec)

:func:`ensure_hub` starts one on demand for a ``remote`` spec on a loopback address where
nothing listens yet; the caller stops the returned :class:`Hub` when done.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
from collections.abc import Sequence
from types import TracebackType
from typing import IO

from bus.lifecycle import ChildError, ChildProcess, module_argv
from bus.transports.base import BusSpec, port_accepts
from dbc.errors import LinkError

log = logging.getLogger(__name__)

#: Port of the default hub (python-can-remote's own default).
DEFAULT_PORT = 54701


def remote_channel(host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> str:
    """The ``remote`` channel URL of a hub at ``host:port``."""
    return f"ws://{host}:{port}/"


#: Seconds to wait for a new hub to accept connections.
START_TIMEOUT_S = 15.0
#: Seconds between SIGTERM and SIGKILL when stopping a hub.
STOP_GRACE_S = 3.0


class HubError(LinkError, RuntimeError):
    """A hub could not be started (port taken, child died, timeout)."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nobody listens on right now (the kernel's choice).

    Never the default hub port :data:`DEFAULT_PORT` (54701): a test or a
    private hub on it would collide with the user's default hub.
    """
    while True:
        port = _kernel_port(host)
        if port != DEFAULT_PORT:
            return port


def _kernel_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Hub(ChildProcess):
    """A ``python -m bus.transports.hub_server`` child process on ``host:port`` (it dies
    with this process: :mod:`bus.lifecycle`).

    ``port=0`` picks a free port at :meth:`start` (then ``port`` holds the real one).
    ``stderr``: where the child's log goes; ``None`` (default) keeps it in a temporary
    file that is quoted in start errors and removed on :meth:`stop`. ``options``: more
    :mod:`bus.transports.hub_server` flags (``--max-clients``, ``--max-backlog``,
    ``--allow-origin``).
    """

    name = "hub"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        start_timeout: float = START_TIMEOUT_S,
        stop_grace: float = STOP_GRACE_S,
        stderr: IO[bytes] | int | None = None,
        options: Sequence[str] = (),
    ) -> None:
        super().__init__(
            [],
            ready=lambda: port_accepts(self.host, self.port, timeout=0.2),
            start_timeout=start_timeout,
            stop_grace=stop_grace,
            output=stderr,
        )
        self.host = host
        self.options = tuple(options)
        self.port = port

    @property
    def channel(self) -> str:
        """The ``remote`` channel URL clients use."""
        return remote_channel(self.host, self.port)

    #: Same as :attr:`channel`.
    url = channel

    @property
    def spec(self) -> BusSpec:
        """A :class:`BusSpec` for a client of this hub."""
        return BusSpec(interface="remote", channel=self.channel, source="flag")

    def command(self) -> list[str]:
        return module_argv(
            "bus.transports.hub_server", "-H", self.host, "-p", str(self.port), *self.options
        )

    def start(self) -> Hub:
        """Start the child and wait until the port accepts connections."""
        if self.running():
            return self
        if self.port == 0:
            self.port = free_port(self.host)
        if port_accepts(self.host, self.port, timeout=0.2):
            raise HubError(
                f"port {self.port} on {self.host} is already in use (another hub? "
                f"then use it with -c {self.channel}, or pick another --port)"
            )
        self.argv = self.command()
        self.spawn()
        try:
            self.wait_ready()
        except ChildError as exc:
            text = str(exc)
            taken = "Address already in use" in text
            text = text.replace("hub exited", f"hub on {self.host}:{self.port} exited").replace(
                "was not ready within", "did not accept connections within"
            )
            if "did not accept" in text:
                text = text.replace("hub did not", f"hub on {self.host}:{self.port} did not")
            if taken:
                text = text.replace(" at start", " at start (the port is taken)", 1)
            raise HubError(text) from None
        assert self.process is not None
        log.info("hub pid %d listening on %s", self.process.pid, self.channel)
        return self

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after the grace period; reap the child. Idempotent.

        Returns the child's exit code (None if it was never started).
        """
        code = super().stop()
        if code is not None:
            log.info("hub on %s stopped (exit %s)", self.channel, code)
        return code

    def __enter__(self) -> Hub:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def describe(self) -> str:
        return f"hub on {self.channel} (pid {self.pid})"

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.running() else "stopped"
        return f"Hub({self.host!r}, {self.port}, {state})"


def ensure_hub(host: str, port: int) -> Hub | None:
    """Start a hub on ``host:port`` if it is a loopback address and nothing listens there.

    Returns the started :class:`Hub` (stop it when done), or None when nothing had to be
    started (a remote address, or a hub already listening).
    """
    if not is_loopback(host):
        log.debug("not starting a hub for non-loopback %s:%d", host, port)
        return None
    if port_accepts(host, port, timeout=0.2):
        log.debug("a hub already listens on %s:%d", host, port)
        return None
    bind = "127.0.0.1" if host == "localhost" else host
    hub = Hub(bind, port)
    try:
        hub.start()
    except HubError:
        # Lost a race with another process starting the same hub: use theirs.
        if port_accepts(host, port, timeout=0.5):
            return None
        raise
    log.info("started a hub on demand on %s", hub.channel)
    return hub
