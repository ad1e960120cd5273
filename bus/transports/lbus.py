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

On this machine (the broker's Unix socket, Linux on x86-64) the client asks for the
broker's shared ring (:mod:`bus.transports.ring`) and sends and receives through it, in
the same one order, with no process between it and the other clients; ``ring=False``
keeps it on the socket. A reader on the ring looks for the next frame for up to
``spin_us`` (50 µs; 0: never) before it sleeps, so that an answer that comes at once
costs no wake-up; it stops spinning for :data:`SPIN_OFF_S` when a spin was descheduled
(busy CPUs) or :data:`SPIN_MISSES` spins in a row saw nothing come. On the ring it
looks at the socket every :data:`LINK_CHECK_S` to see that the broker is still there (a
broker gone ends the ring as it ends the socket), and :meth:`LoaderbusBus.fileno` is -1
(nothing to select on: python-can's notifier reads in a thread).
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
from bus.transports import ring as shared
from bus.transports import wire
from bus.transports.broker import READ_SIZE, socket_path

log = logging.getLogger(__name__)

#: Seconds between reconnection attempts: from the first to the most.
BACKOFF_FIRST_S = 0.05
BACKOFF_MAX_S = 1.0
#: Seconds to wait for the broker's WELCOME.
WELCOME_TIMEOUT_S = 5.0
#: Seconds a reader on the ring looks for the next frame before it sleeps (``spin_us``).
SPIN_S = 50e-6
#: Seconds without spinning after a spin was descheduled (it took over four times its
#: length and 100 µs more: the CPUs are busy, and spinning only keeps the peer off its
#: CPU) or after :data:`SPIN_MISSES` spins in a row saw nothing come (the peer answers
#: later than a spin lasts: it would only cost CPU).
SPIN_OFF_S = 0.5
SPIN_MISSES = 10
#: Seconds between looks at the socket while on the shared ring (is the broker there?).
LINK_CHECK_S = 0.02


class LoaderbusBus(can.BusABC):
    """A client of the loaderbus broker; see the module docstring."""

    def __init__(
        self,
        channel: str | int | None = None,
        *,
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        reconnect: bool = True,
        ring: bool = True,
        spin_us: float = SPIN_S * 1e6,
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
        self.use_ring = ring and shared.SUPPORTED and self.tls is None
        self.spin_s = max(0.0, float(spin_us)) * 1e-6
        self._spin_off_until = 0.0  # monotonic: no spinning before this
        self._misses = 0  # spins in a row that saw nothing come
        self.number = 0  # the broker's number of this client (in the WELCOME)
        self.lost = 0  # frames the ring overwrote before this client read them
        self.bad = 0  # damaged frames found in the ring (dropped)
        self._ring: shared.Ring | None = None
        self._ring_off = False  # the broker said it gave the ring up
        self._cursor = 0  # frames of the ring read
        self._check_at = 0.0  # monotonic: the next look at the socket while on the ring
        self.client_name = name or f"pid {os.getpid()}"
        self.dropped = 0  # frames sent while the broker was gone (or the ring locked)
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

    @property
    def on_ring(self) -> bool:
        """Whether frames go through the shared ring (else through the socket)."""
        return self._ring is not None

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
        ring: shared.Ring | None = None
        try:
            ask = wire.encode(wire.RING, b"") if self.use_ring else b""
            sock.sendall(wire.hello(self.client_name) + ask)
            self._buf.clear()
            welcomed, answered = False, not self.use_ring
            while not (welcomed and answered):
                if self.tls is None:
                    chunk, fds, _flags, _addr = socket.recv_fds(sock, READ_SIZE, 2)
                else:
                    chunk, fds = sock.recv(READ_SIZE), []
                if fds and (ring is not None or len(fds) != 2 or not self.use_ring):
                    for fd in fds:
                        os.close(fd)
                    raise wire.ProtocolError(f"{len(fds)} descriptor(s) not asked for")
                if not chunk:
                    raise ConnectionResetError("the broker closed the connection")
                self._buf += chunk
                for kind, start, end in wire.split(self._buf):
                    if kind == wire.WELCOME:
                        welcomed, self.number = True, wire.client_number(self._buf, start)
                    elif kind == wire.RING and not answered:
                        answered = True
                        if fds:  # u8 version | u8 this reader's flag
                            waiter = self._buf[start + 4] if end - start >= 5 else -1
                            ring = shared.Ring(fds[0], fds[1], waiter)
                            fds = []
                if fds:  # descriptors that came with no RING record
                    for fd in fds:
                        os.close(fd)
                    raise wire.ProtocolError("descriptors without their RING record")
        except BaseException:
            if ring is not None:
                ring.close()
            sock.close()
            raise
        if ring is not None:
            self._ring, self._cursor = ring, ring.head()
            self._check_at = time.monotonic() + LINK_CHECK_S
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
        self._close_ring()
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

    def _leave_ring(self, why: str, *, tell: bool) -> None:
        """Off the ring for the rest of this connection: frames through the broker."""
        self._close_ring()
        log.warning("left the shared ring (%s): frames go through the broker", why)
        if tell and self._sock is not None:
            try:
                self._sock.sendall(wire.encode(wire.RING, b"\x00"))
            except OSError as exc:
                self._lost(exc)

    def _close_ring(self) -> None:
        if self._ring is not None:
            self._ring.close()
            self._ring = None

    def _link_checked(self, now: float) -> bool:
        """On the ring: look at the socket every :data:`LINK_CHECK_S` (a broker gone
        ends the ring too); whether the link still stands."""
        if now >= self._check_at:
            self._check_at = now + LINK_CHECK_S
            self._read()  # nothing waits but an end of file (or a record to ignore)
        return self._ring is not None

    # ---------------------------------------------------------------- receiving
    def _take_ring(self) -> int:
        """Queue the ring's frames since the last look; the head seen."""
        ring = self._ring
        assert ring is not None
        records, self._cursor, lost = ring.take(self._cursor)
        if lost:
            self.lost += lost
            log.warning("%d frame(s) overwritten in the ring before they were read", lost)
        if records:
            stamp = None if self.preserve_timestamps else time.time()
            pending, channel, me = self._pending, self.channel_info, self.number
            own = self.receive_own_messages
            for writer, record in records:
                if writer == me and not own:
                    continue
                problem = wire.frame_record_problem(record)
                if problem is not None:
                    self.bad += 1
                    log.warning("dropped a damaged frame of the ring: %s", problem)
                    continue
                msg = wire.decode_frame(record, 0, len(record), timestamp=stamp, channel=channel)
                if writer == me:
                    msg.is_rx = False
                pending.append(msg)
        return self._cursor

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
                # the broker gave its ring up (a RING record 0): the socket from now on
                self._ring_off |= kind == wire.RING and buf[start + 3 : end] == b"\x00"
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
        if self._ring_off:
            self._ring_off = False
            if self._ring is not None:
                self._leave_ring("the broker gave it up", tell=False)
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
            if self._ring is not None:
                if not self._ring_wait(deadline):
                    return None, False  # the timeout passed
                continue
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

    def _ring_wait(self, deadline: float | None) -> bool:
        """On the ring: take what came, else look for the next frame for up to
        ``spin_us``, then sleep until one comes, the next look at the socket is due, or
        ``deadline`` (monotonic; None: for ever); False once the deadline has passed."""
        ring = self._ring
        assert ring is not None
        cursor = self._take_ring()
        if self._pending:
            return True
        now = time.monotonic()
        if not self._link_checked(now):
            return True  # the broker is gone: the caller reconnects
        wait = self._check_at - now
        if deadline is not None:
            if deadline <= now:
                return False
            wait = min(wait, deadline - now)
        if not self._spin(ring, cursor, min(wait, self.spin_s), now):
            ring.wait(cursor, wait)
        return True

    def _spin(self, ring: shared.Ring, cursor: int, spin: float, now: float) -> bool:
        """Spin up to ``spin`` s for a frame past ``cursor`` unless spinning is off;
        whether one came. Off for :data:`SPIN_OFF_S` after a spin was descheduled or
        :data:`SPIN_MISSES` spins in a row saw nothing."""
        if spin <= 0.0 or now < self._spin_off_until:
            return False
        t0 = time.perf_counter()
        came = ring.spin(cursor, spin)
        overran = time.perf_counter() - t0 > 4.0 * spin + 100e-6
        self._misses = 0 if came else self._misses + 1
        if overran or self._misses >= SPIN_MISSES:
            self._spin_off_until = now + SPIN_OFF_S
            self._misses = 0
        return came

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
        if self._ring is not None and self._link_checked(time.monotonic()):
            if self._ring.publish(record, self.number):  # back in order if asked
                return
            # its lock is held (a writer stopped inside its write): the broker is told,
            # gives the ring up for everyone, and this frame goes through it
            self._leave_ring("its lock is held", tell=True)
        if self._sock is None:  # the look at the socket found the broker gone
            self.dropped += 1
            return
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
        return -1 if self._sock is None or self._ring is not None else self._sock.fileno()

    def shutdown(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
        self._close_ring()
        super().shutdown()
