"""The loaderbus bus: one small broker process, clients on a Unix stream socket.

Why a broker (docs/transports.md has the measurements): a CAN bus has one order of
frames that every node sees, which lock-step, the tick rule and the logger rely on; a
single process that forwards every frame in the order it takes them gives that order,
where a mesh of peers would not. The broker:

- listens on a Unix socket in a directory only its user can enter (mode 0700), so it is
  reachable from this machine and this user only; a network listener is opt-in
  (``--listen``, TLS and a shared token; see :mod:`bus.transports.gateway`);
- reads records (:mod:`bus.transports.wire`) without ever allocating from a length it
  was not checked against, checks every frame (:func:`bus.transports.wire.record_problem`), drops
  a bad one and counts it for its sender alone, and ends the connection of a client
  that breaks the format;
- never blocks: what a client cannot take yet waits in its own buffer; a client whose
  backlog passes ``max_backlog`` bytes and that takes nothing for ``stall_time_s`` is
  dropped (at ten times the bound at once), so no client can stall the others;
- serves at most ``max_clients`` clients;
- gives each local client that asks the shared ring (:mod:`bus.transports.ring`):
  frames between ring clients go through memory, with no process between them (two
  wake-ups a round trip instead of four); the broker writes the frames of clients on the
  socket into the ring and sends them the ring's, in its order.

Run it as ``python -m bus.transports.broker [--socket PATH]``; :class:`BrokerProcess`
(``loaderbus hub``, ``loaderbus run``) starts it as a child that dies with its parent.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import select
import socket
import stat
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from bus.lifecycle import ChildError, ChildProcess, die_with_parent, module_argv
from bus.priority import priority_argument, set_batch_scheduling, set_realtime_priority
from bus.stopping import stop_on_signals
from bus.transports import ring as shared
from bus.transports import wire
from dbc.errors import LinkError

log = logging.getLogger(__name__)

_READ_EVENTS = select.EPOLLIN | select.EPOLLHUP | select.EPOLLERR

#: Clients served at a time.
MAX_CLIENTS = 64
#: Bytes queued for one client beyond which it is dropped if it takes nothing for
#: :data:`STALL_TIME_S` (about 50 000 frames).
MAX_BACKLOG = 2 * 1024 * 1024
STALL_TIME_S = 2.0
#: Seconds a new connection has to say hello.
HELLO_TIMEOUT_S = 5.0
#: How often the broker looks for stalled and silent clients, s.
WATCH_INTERVAL_S = 0.1
#: Bytes read from a socket at a time (into one buffer kept for it: a fresh large
#: buffer per read would cost an mmap and its page faults every time).
READ_SIZE = 64 * 1024
#: Seconds the broker waits for the shared ring's lock before it drops a frame.
RING_LOCK_S = 0.002
#: Name of the default bus.
DEFAULT_NAME = "default"


class BrokerError(LinkError):
    """The broker could not start (a broker already serves the socket, a directory that
    is not the user's own)."""


def runtime_dir() -> Path:
    """Where the user's bus sockets live: ``$XDG_RUNTIME_DIR/loaderbus`` or
    ``/tmp/loaderbus-UID``, created with mode 0700 and refused when it is not the user's
    own or others may enter it."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    path = Path(base) / "loaderbus" if base else Path(f"/tmp/loaderbus-{os.getuid()}")
    with contextlib.suppress(FileExistsError):
        path.mkdir(mode=0o700, parents=False)
    st = path.lstat()
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
        raise BrokerError(f"{path} is not a directory of this user's own")
    if st.st_mode & 0o077:
        raise BrokerError(f"{path} can be entered by other users (mode {st.st_mode & 0o777:o})")
    return path


def socket_path(channel: str | int | None) -> Path:
    """The socket of a bus: a path as given (``/run/x.sock``, ``./bus.sock``), or the
    named bus in :func:`runtime_dir` (``default`` -> ``.../default.sock``)."""
    name = DEFAULT_NAME if channel in (None, "", 0) else str(channel)
    if "://" in name:
        raise ValueError(f"{name!r} is a URL, not a bus name or a socket path")
    if "/" in name or name.endswith(".sock"):
        return Path(name)
    if not name.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise ValueError(f"bus name {name!r}: letters, digits, '-', '_' and '.' only")
    return runtime_dir() / f"{name}.sock"


def listening(path: Path) -> bool:
    """True when a broker accepts connections on ``path`` right now."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        try:
            s.connect(str(path))
        except OSError:
            return False
        return True


class _Client:
    __slots__ = (
        "accepted",
        "fd",
        "gone",
        "inbuf",
        "last_taken",
        "name",
        "number",
        "outbuf",
        "rejected",
        "ring",
        "sock",
        "waiter",
        "welcomed",
        "writing",
    )

    def __init__(self, sock: socket.socket, number: int) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.gone = False  # dropped (a forward loop may still hold it)
        self.number = number
        self.name = f"client {number}"
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.last_taken = time.monotonic()
        self.welcomed = False
        self.writing = False  # registered for EVENT_WRITE (a backlog the socket refused)
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.ring = False  # it reads and writes the shared ring, not the socket
        self.waiter = -1  # its flag in the ring (while on it)


class Broker:
    """The broker's loop, in this process (``serve`` until ``stop`` is set)."""

    def __init__(
        self,
        path: Path,
        *,
        max_clients: int = MAX_CLIENTS,
        max_backlog: int = MAX_BACKLOG,
        stall_time_s: float = STALL_TIME_S,
        ring: bool = True,
    ) -> None:
        self.path = path
        self.max_clients = max_clients
        self.max_backlog = max_backlog
        self.stall_time_s = stall_time_s
        self.frames = 0
        self.rejected = 0
        self._numbers = 0
        self._clients: dict[socket.socket, _Client] = {}
        self._rx = bytearray(READ_SIZE)
        self._rxview = memoryview(self._rx)
        self._by_fd: dict[int, _Client] = {}
        self._receivers: tuple[_Client, ...] = ()  # welcomed clients on the socket, in order
        self._ring_clients: set[_Client] = set()  # welcomed clients on the ring
        self._poll = select.epoll()
        self._listener = self._bind(path)
        self._poll.register(self._listener.fileno(), select.EPOLLIN)
        self._ring: shared.Ring | None = None
        self._wake_fd = -1  # the ring's eventfd, while there is a ring
        self._cursor = 0  # frames of the ring read (forwarded to the socket's clients)
        self._waiters = list(range(shared.WAITERS - 1, -1, -1))  # the ring's free flags
        if ring and shared.SUPPORTED:
            self._ring = shared.Ring.create()
            self._wake_fd = self._ring.wake_fd
            self._poll.register(self._wake_fd, select.EPOLLIN)

    def _bind(self, path: Path) -> socket.socket:
        if path.exists() or path.is_symlink():
            if listening(path):
                raise BrokerError(f"a broker already serves {path}")
            if not stat.S_ISSOCK(path.lstat().st_mode):
                raise BrokerError(f"{path} exists and is not a socket")
            path.unlink()  # a socket left by a broker that was killed
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            sock.bind(str(path))
        finally:
            os.umask(old)
        sock.listen(self.max_clients)
        sock.setblocking(False)
        return sock

    # ------------------------------------------------------------------ the loop
    def serve(self, stop: threading.Event) -> None:
        next_watch = 0.0
        listener = self._listener.fileno()
        by_fd = self._by_fd
        try:
            while not stop.is_set():
                for fd, events in self._poll.poll(0.2):
                    if fd == listener:
                        self._accept()
                        continue
                    if fd == self._wake_fd:  # a ring client wrote: to the socket's clients
                        with contextlib.suppress(BlockingIOError):
                            os.eventfd_read(fd)
                        self._ring.woken()  # type: ignore[union-attr]
                        self._drain()
                        continue
                    client = by_fd.get(fd)
                    if client is None:  # dropped earlier in this batch
                        continue
                    if events & _READ_EVENTS:
                        self._read(client)
                    if events & select.EPOLLOUT and fd in by_fd:
                        self._write(client)
                now = time.monotonic()
                if now >= next_watch:  # housekeeping a few times a second, not per frame
                    self._watch(now)
                    next_watch = now + WATCH_INTERVAL_S
        finally:
            self.close()

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if len(self._clients) >= 2 * self.max_clients:  # welcomed or still saying hello
            log.warning("refused a connection: %d open already", len(self._clients))
            sock.close()
            return
        sock.setblocking(False)
        self._numbers += 1
        client = _Client(sock, self._numbers)
        self._clients[sock] = client
        self._by_fd[client.fd] = client
        self._poll.register(client.fd, select.EPOLLIN)

    def _read(self, client: _Client) -> None:
        try:
            n = client.sock.recv_into(self._rx)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, f"read failed: {exc}")
            return
        if not n:
            self._drop(client, None)
            return
        buf = client.inbuf
        try:
            if buf:  # the rest of a record read before: join them (rare)
                buf += self._rxview[:n]
                used = self._records(client, buf, len(buf))
                del buf[:used]
            else:  # the common case: whole records, taken from the read buffer itself
                used = self._records(client, self._rx, n)
                buf += self._rxview[used:n]
        except wire.ProtocolError as exc:
            self._drop(client, f"not the loaderbus protocol ({exc})")

    def _records(self, client: _Client, buf: bytearray, size: int) -> int:
        """Take every complete record of ``buf[:size]`` and forward its good frames to
        every other client; the bytes used. Each frame is checked once, here."""
        used = 0
        spans: list[tuple[int, int]] = []  # the good frames
        clean = True  # every record so far is a good frame
        for kind, start, end in wire.split(buf, size):
            used = end
            if kind == wire.FRAME:
                problem = wire.record_problem(buf, start, end)
                if problem is None:
                    spans.append((start, end))
                    continue
                self._reject(client, problem)
            elif kind == wire.HELLO and not client.welcomed:
                self._welcome(client, bytes(buf[start + 4 : end]))
            elif kind == wire.RING and client.welcomed:
                self._ring_record(client, bytes(buf[start + 3 : end]))
            clean = False
        if not spans:
            return used
        client.accepted += len(spans)
        self.frames += len(spans)
        # into the ring, and everyone gets them from there; if its lock is held, the ring
        # is given up and they are forwarded here
        frames: bytes | bytearray | memoryview
        if self._ring is not None:
            left = self._publish(client, buf, spans)
            if left is None:
                return used
            frames = b"".join(buf[a:b] for a, b in spans[left:])  # what it did not take
        elif not clean:
            frames = b"".join(buf[a:b] for a, b in spans)
        else:  # all of it: sent as it was read
            frames = self._rxview[:used] if buf is self._rx else bytes(buf[:used])
        for other in self._receivers:  # a snapshot: a failed write drops its client
            if other is not client and not other.gone:
                self._forward(other, frames)
        return used

    def _publish(self, client: _Client, buf: bytearray, spans: list[tuple[int, int]]) -> int | None:
        """Write the good frames ``spans`` of ``buf`` (from a client on the socket) into
        the ring, then forward the ring's frames to the socket's clients. If the ring's
        lock is held (the broker never waits long for it), the ring is given up: the
        index in ``spans`` of the first frame it did not take."""
        assert self._ring is not None
        for i, (start, end) in enumerate(spans):
            if not self._ring.publish(buf[start:end], client.number, RING_LOCK_S):
                self._abandon_ring("its lock is held (a writer stopped inside its write?)")
                return i
        self._drain()
        return None

    def _ring_record(self, client: _Client, body: bytes) -> None:
        """A RING record from a client: empty, a request for the ring; ``0``, it has left
        the ring (it found the lock held), and so does everyone."""
        if body == b"\x00":
            if client.ring:
                self._abandon_ring(f"{client.name} found its lock held")
            return
        self._give_ring(client)

    def _abandon_ring(self, why: str) -> None:
        """Give the ring up for good: a writer stopped inside its write holds its lock,
        and no other writer may wait for it. Every ring client is told (a RING record
        ``0``) and served on the socket from now on, in the broker's one order."""
        ring = self._ring
        if ring is None:
            return
        log.warning("the shared ring is given up: %s; every client on the socket now", why)
        self._ring = None
        with contextlib.suppress(OSError, ValueError):
            self._poll.unregister(self._wake_fd)
        self._wake_fd = -1
        moved = sorted(self._ring_clients, key=lambda c: c.number)
        self._ring_clients.clear()
        for c in moved:
            c.ring = False
            self._waiters.append(c.waiter)
        self._set_receivers((*self._receivers, *moved))
        off = wire.encode(wire.RING, b"\x00")
        for c in moved:
            if not c.gone:
                self._forward(c, off)
        ring.close()

    def _welcome(self, client: _Client, hello: bytes) -> None:
        if len(self._receivers) + len(self._ring_clients) >= self.max_clients:
            raise wire.ProtocolError(f"{self.max_clients} clients served already")
        client.name = hello.decode("utf-8", "replace") + f" (client {client.number})"
        client.welcomed = True
        self._set_receivers((*self._receivers, client))
        client.outbuf += wire.welcome(client.number)
        self._write(client)
        log.info("%s connected", client.name)

    def _give_ring(self, client: _Client) -> None:
        """Answer a RING request: the ring's memfd and eventfd, or an empty RING (no ring
        here, or the WELCOME still waits in the client's backlog)."""
        ring = self._ring
        if ring is None or client.ring or client.outbuf or not self._waiters:
            client.outbuf += wire.encode(wire.RING, b"")
            self._write(client)
            return
        waiter = self._waiters.pop()
        body = bytes([wire.VERSION, waiter])
        try:
            socket.send_fds(client.sock, [wire.encode(wire.RING, body)], [ring.fd, ring.wake_fd])
        except OSError as exc:
            self._waiters.append(waiter)
            self._drop(client, f"write failed: {exc}")
            return
        client.ring, client.waiter = True, waiter
        self._ring_clients.add(client)
        self._set_receivers(tuple(c for c in self._receivers if c is not client))
        log.info("%s on the shared ring", client.name)

    def _set_receivers(self, receivers: tuple[_Client, ...]) -> None:
        """The socket's clients; while there are any, ring writers wake the broker."""
        self._receivers = receivers
        ring = self._ring
        if ring is not None and bool(receivers) != ring.bridge:
            if receivers:  # the first: it gets the frames from now on
                self._cursor = ring.head()
            ring.bridge = bool(receivers)

    def _drain(self) -> None:
        """Forward the ring's frames to the clients on the socket, each frame to every
        one of them but its writer, checked as every frame is."""
        ring = self._ring
        if ring is None or not self._receivers:
            return
        while True:
            records, self._cursor, lost = ring.take(self._cursor)
            if lost:
                log.warning("the socket's clients missed %d frame(s) of the ring", lost)
            if not records:
                return
            good: list[tuple[int, bytes]] = []
            for writer, record in records:
                problem = wire.frame_record_problem(record)
                if problem is None:
                    good.append((writer, record))
                    continue
                sender = self._client_numbered(writer)  # the cold path: look it up
                if sender is not None:
                    self._reject(sender, problem)
                else:
                    self.rejected += 1
            for other in self._receivers:
                if not other.gone:
                    out = b"".join(r for w, r in good if w != other.number)
                    if out:
                        self._forward(other, out)

    def _client_numbered(self, number: int) -> _Client | None:
        """The client with ``number``, on the socket or the ring; None once it is gone."""
        for c in (*self._receivers, *self._ring_clients):
            if c.number == number:
                return c
        return None

    def _reject(self, client: _Client, problem: str) -> None:
        client.rejected[problem] += 1
        self.rejected += 1
        n = client.rejected[problem]
        if n in (1, 10, 100, 1000) or n % 10000 == 0:
            log.warning("%s: dropped %d frame(s): %s", client.name, n, problem)

    def _forward(self, client: _Client, out: bytes | bytearray | memoryview) -> None:
        """Queue ``out`` for ``client``: written at once when nothing waits before it
        (the common case: no copy into its backlog), the rest kept in its backlog."""
        if client.outbuf:
            client.outbuf += out
            self._write(client)
            return
        try:
            sent = client.sock.send(out)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop(client, f"write failed: {exc}")
            return
        if sent < len(out):
            if sent:
                client.last_taken = time.monotonic()
            client.outbuf += memoryview(out)[sent:]
            self._want_write(client, True)

    def _write(self, client: _Client) -> None:
        if not client.outbuf:
            return
        try:
            sent = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop(client, f"write failed: {exc}")
            return
        if sent:
            del client.outbuf[:sent]
            client.last_taken = time.monotonic()
        self._want_write(client, bool(client.outbuf))

    def _want_write(self, client: _Client, writing: bool) -> None:
        if writing != client.writing:  # one epoll_ctl only when the interest changes
            client.writing = writing
            events = select.EPOLLIN | (select.EPOLLOUT if writing else 0)
            with contextlib.suppress(OSError, ValueError):
                self._poll.modify(client.fd, events)

    def _watch(self, now: float) -> None:
        self._drain()  # whatever a wake-up raced past
        for client in list(self._clients.values()):
            if not client.welcomed and now - client.last_taken > HELLO_TIMEOUT_S:
                self._drop(client, f"no hello within {HELLO_TIMEOUT_S:g} s")
                continue
            backlog = len(client.outbuf)
            if backlog <= self.max_backlog:
                client.last_taken = now if not backlog else client.last_taken
                continue
            idle = now - client.last_taken
            if idle >= self.stall_time_s or backlog > 10 * self.max_backlog:
                self._drop(client, f"{backlog} bytes undelivered, none taken for {idle:.1f} s")

    def _drop(self, client: _Client, reason: str | None) -> None:
        client.gone = True
        self._set_receivers(tuple(c for c in self._receivers if c is not client))
        if client in self._ring_clients:
            self._ring_clients.discard(client)
            self._waiters.append(client.waiter)
        self._clients.pop(client.sock, None)
        self._by_fd.pop(client.fd, None)
        with contextlib.suppress(OSError, ValueError):
            self._poll.unregister(client.fd)
        with contextlib.suppress(OSError):
            client.sock.close()
        summary = ""
        if client.rejected:
            summary = f"; dropped {sum(client.rejected.values())} bad frame(s): " + ", ".join(
                f"{n} x {r}" for r, n in client.rejected.items()
            )
        if reason is None and not client.welcomed:  # a probe (``listening``): no client
            log.debug("%s closed before its hello", client.name)
        elif reason is None:
            log.info("%s left after %d frames%s", client.name, client.accepted, summary)
        else:
            log.warning("%s dropped: %s%s", client.name, reason, summary)

    def close(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client, None)
        with contextlib.suppress(OSError, ValueError):
            self._poll.unregister(self._listener.fileno())
        self._listener.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        if self._ring is not None:
            self._ring.close()
        self._poll.close()


class BrokerProcess(ChildProcess):
    """A ``python -m bus.transports.broker`` child on ``path`` (it dies with this process)."""

    name = "broker"

    def __init__(self, path: Path, *, options: Sequence[str] = (), **kwargs: object) -> None:
        super().__init__(
            module_argv("bus.transports.broker", "--socket", str(path), *options),
            ready=lambda: listening(path),
            **kwargs,  # type: ignore[arg-type]
        )
        self.path = path

    def start(self) -> BrokerProcess:
        if self.running():
            return self
        if listening(self.path):
            raise BrokerError(f"a broker already serves {self.path}")
        self.spawn()
        try:
            self.wait_ready()
        except ChildError as exc:
            raise BrokerError(str(exc)) from None
        return self

    def describe(self) -> str:
        return f"broker on {self.path} (pid {self.pid})"

    def __enter__(self) -> BrokerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m bus.transports.broker",
        description="The loaderbus bus broker: every frame to every other client, in one "
        "order, checked, never blocking.",
    )
    p.add_argument(
        "--socket",
        default=None,
        help=f"the socket (default: {DEFAULT_NAME!r} in the user's runtime directory)",
    )
    p.add_argument("--max-clients", type=int, default=MAX_CLIENTS)
    p.add_argument("--max-backlog", type=int, default=MAX_BACKLOG, help="bytes")
    p.add_argument("--stall-time", type=float, default=STALL_TIME_S, metavar="S")
    p.add_argument(
        "--no-ring",
        action="store_true",
        help="no shared ring: every client on the socket, every frame through the broker "
        "(four wake-ups a round trip instead of two; for comparison)",
    )
    p.add_argument(
        "--rt-priority",
        type=priority_argument,
        default=0,
        metavar="N",
        help="forward under SCHED_FIFO at priority N (1-99), beside ECUs run so",
    )
    p.add_argument(
        "--scheduling",
        choices=("batch", "normal"),
        default="batch",
        help="batch (default): a woken broker does not preempt the sender, so bursts are "
        "forwarded in one read (twice the fan-out on 2 cores); normal: the fair scheduler's "
        "default; --rt-priority overrides both",
    )
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()
    args = parse_args(argv)
    logging.basicConfig(
        level=["WARNING", "INFO", "DEBUG"][min(args.verbose, 2)],
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s broker: %(message)s",
    )
    try:
        if args.rt_priority:
            set_realtime_priority(args.rt_priority)
        elif args.scheduling == "batch":
            set_batch_scheduling()
        path = socket_path(args.socket)
        broker = Broker(
            path,
            max_clients=args.max_clients,
            max_backlog=args.max_backlog,
            stall_time_s=args.stall_time,
            ring=not args.no_ring,
        )
    except (BrokerError, ValueError, OSError) as exc:
        print(f"broker: {exc}", file=sys.stderr)
        return 1
    with stop_on_signals() as stop:  # a handler that takes no lock (bus.stopping)
        log.info("serving %s", path)
        broker.serve(stop)
    if broker.rejected:
        log.warning("dropped %d bad frame(s) in all", broker.rejected)
    return 0


if __name__ == "__main__":
    sys.exit(main())
