"""The ``loaderbus`` python-can interface: a client of the broker (:mod:`bus.transports.broker`).

Registered as a python-can plug-in (entry point ``can.interface``), so every python-can
tool connects by name: ``can.Bus(interface="loaderbus", channel="default")``, ``python -m
can.logger -i loaderbus -c default``. The channel names a bus (``default``, a socket in the
user's runtime directory) or gives a socket's path.

A lost broker is not the end: with ``reconnect=True`` (the default) the bus keeps trying,
with backoff, while ``recv`` returns nothing and ``send`` drops frames (counted in
:attr:`LoaderbusBus.dropped`), so an ECU keeps its safe state and a logger keeps its file
until the broker is back. :attr:`LoaderbusBus.link_events` records every change
(``("lost", t)``, ``("restored", t)``, wall-clock seconds) for a logger to keep; with
``reconnect=False`` a lost broker raises :class:`can.CanOperationError`.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import select
import socket
import ssl
import time
from pathlib import Path
from typing import Any

import can

from bus.frames import copy_frame, frame_problem
from bus.transports import wire
from bus.transports.broker import READ_SIZE, socket_path

log = logging.getLogger(__name__)

#: Seconds between reconnection attempts: from the first to the most.
BACKOFF_FIRST_S = 0.05
BACKOFF_MAX_S = 1.0
#: Seconds to wait for the broker's WELCOME.
WELCOME_TIMEOUT_S = 5.0


class LoaderbusBus(can.BusABC):
    """A client of the loaderbus broker; see the module docstring."""

    def __init__(
        self,
        channel: str | int | None = None,
        *,
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        reconnect: bool = True,
        name: str | None = None,
        token_file: str | None = None,
        ca_file: str | None = None,
        **kwargs: Any,
    ) -> None:
        text = "" if channel is None else str(channel)
        self.tls: tuple[str, int] | None = None
        if text.startswith("tls://"):
            host, _, port = text.removeprefix("tls://").rstrip("/").rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"channel {text!r}: expected tls://HOST:PORT")
            if token_file is None:
                raise ValueError(f"channel {text!r} needs token_file (the shared secret)")
            self.tls = (host.strip("[]"), int(port))
            self._token = Path(token_file).read_bytes().strip()
            self._tls_context = ssl.create_default_context(cafile=ca_file)
            self.path = Path(text)
        else:
            self.path = socket_path(channel)
        self.channel_info = f"loaderbus {text if self.tls else self.path}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self.reconnect = reconnect
        self.client_name = name or f"pid {os.getpid()}"
        self.dropped = 0  # frames sent while the broker was gone
        self.link_events: list[tuple[str, float]] = []
        self._pending: collections.deque[can.Message] = collections.deque()
        self._buf = bytearray()
        self._rx = bytearray(READ_SIZE)
        self._rxview = memoryview(self._rx)
        self._sock: socket.socket | None = None
        self._poller = select.poll()
        self._behind = False  # the last read found several records (more may wait)
        self._retry_at = 0.0
        self._backoff = BACKOFF_FIRST_S
        super().__init__(channel=str(self.path), **kwargs)
        try:
            self._connect()
        except OSError as exc:
            super().shutdown()
            raise can.CanInitializationError(
                f"no loaderbus broker on {self.path}: {exc.strerror or exc}"
            ) from exc

    @property
    def connected(self) -> bool:
        return self._sock is not None

    # ---------------------------------------------------------------- connection
    def _open(self) -> socket.socket:
        if self.tls is None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.settimeout(WELCOME_TIMEOUT_S)
            try:
                sock.connect(str(self.path))
            except BaseException:
                sock.close()
                raise
            return sock
        raw = socket.create_connection(self.tls, timeout=WELCOME_TIMEOUT_S)
        try:
            sock = self._tls_context.wrap_socket(raw, server_hostname=self.tls[0])
            sock.sendall(wire.encode(wire.TOKEN, self._token))
        except BaseException:
            raw.close()
            raise
        return sock

    def _connect(self) -> None:
        sock = self._open()
        try:
            sock.sendall(wire.hello(self.client_name))
            self._buf.clear()
            while True:
                chunk = sock.recv(READ_SIZE)
                if not chunk:
                    raise ConnectionResetError("the broker closed the connection")
                self._buf += chunk
                if any(kind == wire.WELCOME for kind, _, _ in wire.split(self._buf)):
                    break
        except BaseException:
            sock.close()
            raise
        sock.settimeout(None)  # blocking sends; receives poll with MSG_DONTWAIT
        self._poller = select.poll()
        self._poller.register(sock, select.POLLIN)
        self._behind = True
        self._sock = sock
        used, _ = self._take(self._buf, len(self._buf))
        del self._buf[:used]
        self._backoff = BACKOFF_FIRST_S

    def _lost(self, exc: BaseException) -> None:
        if self._sock is None:
            return
        with contextlib.suppress(OSError):
            self._sock.close()
        self._sock = None
        self._buf.clear()
        self.link_events.append(("lost", time.time()))
        if not self.reconnect:
            raise can.CanOperationError(f"loaderbus broker on {self.path} gone: {exc}") from exc
        log.warning("loaderbus broker on %s gone (%s): reconnecting", self.path, exc)
        self._retry_at = time.monotonic()

    def _try_reconnect(self) -> bool:
        now = time.monotonic()
        if now < self._retry_at:
            return False
        try:
            self._connect()
        except OSError:
            self._retry_at = now + self._backoff
            self._backoff = min(self._backoff * 2.0, BACKOFF_MAX_S)
            return False
        self.link_events.append(("restored", time.time()))
        log.warning("loaderbus broker on %s is back", self.path)
        return True

    # ---------------------------------------------------------------- receiving
    def _take(self, buf: bytearray, size: int) -> tuple[int, int]:
        """Queue the frames of the complete records of ``buf[:size]``; the bytes used and
        the records seen."""
        used = records = 0
        stamp = None if self.preserve_timestamps else time.time()
        pending, channel = self._pending, self.channel_info
        for kind, start, end in wire.split(buf, size):
            used = end
            records += 1
            if kind != wire.FRAME:
                continue
            problem = wire.record_problem(buf, start, end)
            if problem is None:
                pending.append(wire.decode_frame(buf, start, end, timestamp=stamp, channel=channel))
            else:  # the broker checks every frame; this one is damaged
                log.warning("dropped a frame from the broker: %s", problem)
        return used, records

    def _read(self) -> bool:
        """Take what the socket holds; whether anything came."""
        assert self._sock is not None
        try:
            if self.tls is None:
                n = self._sock.recv_into(self._rx, READ_SIZE, socket.MSG_DONTWAIT)
            else:  # TLS: select said readable (or decrypted bytes wait in the SSL layer)
                n = self._sock.recv_into(self._rx, READ_SIZE)
        except (BlockingIOError, InterruptedError, ssl.SSLWantReadError):
            return False
        except OSError as exc:
            self._lost(exc)
            return False
        if not n:
            self._lost(ConnectionResetError("closed by the broker"))
            return False
        buf = self._buf
        try:
            if buf:  # the rest of a record read before: join them
                buf += self._rxview[:n]
                used, records = self._take(buf, len(buf))
                del buf[:used]
            else:  # the common case: whole records, taken from the read buffer itself
                used, records = self._take(self._rx, n)
                buf += self._rxview[used:n]
        except wire.ProtocolError as exc:
            self._lost(exc)
            return False
        self._behind = records > 1  # more than one waited: the reader is behind a burst
        return True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """:meth:`can.BusABC.recv`; without filters, the next frame at once (a frame
        waiting is returned without the base class's filter loop around it)."""
        if self._filters is None:
            return self._recv_internal(timeout)[0]
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        pending = self._pending
        if pending:
            return pending.popleft(), False
        left = None if timeout is None else max(0.0, timeout)  # a negative one: a poll
        deadline = None if left is None else time.monotonic() + left
        while not pending:
            if self._sock is not None:
                # after a read that found several frames, more may wait already: read
                # first, and poll only when nothing does (one system call a read)
                if self._behind and self.tls is None and (self._read() or self._sock is None):
                    continue
                self._behind = False
                buffered = self.tls is not None and self._sock.pending()  # type: ignore[attr-defined]
                if buffered or self._ready(left):
                    self._read()  # may end in the middle of a record: then wait on
                if pending or deadline is None:
                    continue
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None, False  # the timeout passed
                continue
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if self._try_reconnect():
                continue
            wait = max(0.0, self._retry_at - time.monotonic())
            if left is not None and left <= wait:
                time.sleep(left)
                return None, False
            time.sleep(wait)
        return pending.popleft(), False

    def _ready(self, timeout: float | None) -> bool:
        """Wait up to ``timeout`` s (None: for ever) for the socket to be readable."""
        return bool(self._poller.poll(None if timeout is None else timeout * 1000.0))

    # ---------------------------------------------------------------- sending
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        problem = frame_problem(msg)
        if problem is not None:
            raise ValueError(f"not a CAN frame: {problem}")
        if self._sock is None and not self._try_reconnect():
            self.dropped += 1
            return
        assert self._sock is not None
        record = wire.encode_frame(msg)
        try:
            self._sock.sendall(record)  # the broker always reads: this never waits long
        except OSError as exc:
            self.dropped += 1
            self._lost(exc)
            return
        if self.receive_own_messages:
            own = copy_frame(msg, timestamp=time.time(), channel=self.channel_info, is_rx=False)
            self._pending.append(own)

    def fileno(self) -> int:
        return -1 if self._sock is None else self._sock.fileno()

    def shutdown(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
        super().shutdown()
