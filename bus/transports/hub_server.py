"""The hub's server: python-can-remote's wire protocol, with its holes closed.

``python -m can_remote`` (0.3.0) serves any file on the machine by request path
(``GET /../../etc/shadow``), lets one frame with an out-of-range id or dlc stop its
fan-out to every client for good, allocates whatever length a WebSocket header
announces, accepts any browser page's connection and any number of connections, and
builds each client's bus from the configuration the client sends. This server speaks
the same protocol to the same clients (``can.Bus(interface="remote", ...)``) and:

- serves no files at all: every plain HTTP request is answered 404;
- refuses a WebSocket whose ``Origin`` is not explicitly allowed (browsers always send
  one; python-can-remote's client sends none), and more than ``max_clients``
  connections at a time;
- reads at most :data:`MAX_MESSAGE_BYTES` per WebSocket frame; a longer announced
  length closes that connection (1009) before anything is allocated;
- checks every frame a client sends (:func:`bus.frames.frame_problem`) before any other
  client sees it; a bad one is dropped and counted for its sender alone;
- ignores the bus configuration a client asks for: every client gets the hub's own
  ``virtual`` channel;
- drops a client that stopped reading (a backlog over :data:`MAX_BACKLOG` frames and
  nothing taken for :data:`STALL_TIME_S`), so that a stalled client can neither stall
  the others nor grow the hub's memory;
- bounds periodic tasks per client (count and smallest period).

Run it as ``python -m bus.transports.hub_server --host 127.0.0.1 --port 54701``;
:class:`bus.transports.hub.Hub` does that for you.
"""

from __future__ import annotations

import argparse
import base64
import binascii
import contextlib
import hashlib
import json
import logging
import socket
import struct
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from http.server import BaseHTTPRequestHandler, HTTPServer
from socketserver import ThreadingMixIn
from typing import Any

import can
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import BINARY, CLOSE, PING, PONG, TEXT, WebSocket, WebsocketClosed

from bus.frames import frame_problem
from bus.lifecycle import die_with_parent
from bus.stopping import Stop, stop_on_signals

log = logging.getLogger(__name__)

#: Largest WebSocket payload accepted from a client (a CAN FD frame as JSON is < 1 KiB).
MAX_MESSAGE_BYTES = 4096
#: Connections served at a time (ECUs, logger, tools); more are answered 503.
MAX_CLIENTS = 32
#: Seconds a connection may take to finish its HTTP and bus handshake.
HANDSHAKE_TIMEOUT_S = 10.0
#: A client with more frames queued than this that has taken none for
#: :data:`STALL_TIME_S` counts as stalled and is dropped; with ten times as many queued
#: it is dropped at once (the hub's memory stays bounded).
MAX_BACKLOG = 20_000
STALL_TIME_S = 2.0
#: Periodic tasks one client may run on the hub, and their shortest period.
MAX_PERIODIC_TASKS = 64
MIN_PERIOD_S = 0.001
#: The hub's ``virtual`` channel (every client's bus is on it).
CHANNEL = "loaderbus-hub"

_WS_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
_PROTOCOLS = ("can.binary+json.v1", "can.json.v1")


class MessageTooBig(WebsocketClosed):
    """A client announced a WebSocket frame longer than the hub accepts."""


class BoundedWebSocket(WebSocket):
    """The server side of one WebSocket, reading at most ``max_bytes`` per frame."""

    def __init__(self, sock: socket.socket, protocol: str, max_bytes: int) -> None:
        super().__init__(None, protocol, sock=sock)
        self.max_bytes = max_bytes

    def read_frame(self) -> tuple[int, bytearray]:
        b1, b2 = self._read_exactly(2)
        opcode = b1 & 0xF
        masked = b2 & 0x80
        length = b2 & 0x7F
        if length == 126:
            (length,) = struct.unpack(">H", self._read_exactly(2))
        elif length == 127:
            (length,) = struct.unpack(">Q", self._read_exactly(8))
        if length > self.max_bytes:
            with contextlib.suppress(OSError):
                self.close(1009, "message too big")
            raise MessageTooBig(1009, f"frame of {length} bytes announced")
        mask = self._read_exactly(4) if masked else None
        data = self._read_exactly(length)
        if mask is not None:
            data = bytearray(b ^ mask[i & 3] for i, b in enumerate(data))
        return opcode, data

    def read(self) -> str | bytearray:
        while True:
            opcode, data = self.read_frame()
            if opcode == TEXT:
                return data.decode("utf-8")
            if opcode == BINARY:
                return data
            if opcode == PING:
                self.send_frame(PONG, data)
            elif opcode == CLOSE:
                status = struct.unpack_from(">H", data)[0] if len(data) >= 2 else 1000
                with contextlib.suppress(OSError):
                    self.close(status, "")
                raise WebsocketClosed(status, "closed by the client")


class ClientProtocol(RemoteProtocolBase):
    """One client of the hub: its frames onto the hub's bus, the others' back to it."""

    def __init__(self, server: HubServer, websocket: BoundedWebSocket, peer: str) -> None:
        super().__init__(websocket)
        self.server = server
        self.peer = peer
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.running = False
        self.last_delivery = time.monotonic()
        self._tasks: dict[int, Any] = {}
        event = self.recv(HANDSHAKE_TIMEOUT_S)
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            raise WebsocketClosed(1002, "no bus request")
        # The client's configuration is ignored on purpose: every client is on our channel.
        self.bus = can.Bus(interface="virtual", channel=server.channel)
        self.send("bus_response", {"channel_info": f"loaderbus hub {server.channel}"})

    # ---------------------------------------------------------------- from the client
    def recv(self, timeout: float | None = None) -> Any:
        """The next event or frame from the client; None for nothing or a malformed one."""
        if not self._ws.wait(timeout):
            return None
        data = self._ws.read()
        try:
            if isinstance(data, bytearray):
                return _binary_frame(data)
            event = json.loads(data)
            if not isinstance(event, dict) or not isinstance(event.get("type"), str):
                raise ValueError("event is not an object with a type")
            if event["type"] == "message":
                return can.Message(**_frame_fields(event.get("payload")))
            return event
        except (ValueError, TypeError, KeyError, struct.error, OverflowError) as exc:
            self._reject(f"malformed event ({type(exc).__name__})")
            return None

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1
        self.server.count_rejected()
        if self.rejected[reason] in (1, 10, 100, 1000) or self.rejected[reason] % 10000 == 0:
            n = self.rejected[reason]
            log.warning("client %s: dropped %d frame(s): %s", self.peer, n, reason)

    def run(self) -> None:
        self.running = True
        sender = threading.Thread(target=self._send_to_client, daemon=True, name="hub-send")
        sender.start()
        try:
            self._receive_from_client()
        except (WebsocketClosed, OSError) as exc:
            log.info("client %s: %s", self.peer, exc)
        finally:
            self.running = False
            sender.join(3.0)
            for task in self._tasks.values():
                with contextlib.suppress(Exception):
                    task.stop()
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            if self.rejected:
                log.warning(
                    "client %s left; %d frame(s) forwarded, %d dropped (%s)",
                    self.peer,
                    self.accepted,
                    sum(self.rejected.values()),
                    ", ".join(f"{n} x {r}" for r, n in self.rejected.items()),
                )

    def _receive_from_client(self) -> None:
        while self.running:
            event = self.recv(0.5)
            if event is None:
                continue
            if isinstance(event, can.Message):
                self._forward(event)
            elif event["type"] == "periodic_start":
                self._periodic_start(event.get("payload"))
            elif event["type"] == "periodic_stop":
                task = self._tasks.pop(event.get("payload"), None)
                if task is not None:
                    task.stop()

    def _forward(self, msg: can.Message) -> None:
        problem = frame_problem(msg)
        if problem is not None:
            self._reject(problem)
            return
        self.bus.send(msg)
        self.accepted += 1

    def _periodic_start(self, payload: Any) -> None:
        try:
            msg = can.Message(**_frame_fields(payload["msg"]))
            period = float(payload["period"])
            duration = payload.get("duration")
            duration = None if duration is None else float(duration)
        except (ValueError, TypeError, KeyError, OverflowError) as exc:
            self._reject(f"malformed periodic task ({type(exc).__name__})")
            return
        problem = frame_problem(msg)
        if problem is None and not MIN_PERIOD_S <= period < 3600:
            problem = f"period {period!r} s outside [{MIN_PERIOD_S}, 3600)"
        new_task = msg.arbitration_id not in self._tasks
        if problem is None and new_task and len(self._tasks) >= MAX_PERIODIC_TASKS:
            problem = f"more than {MAX_PERIODIC_TASKS} periodic tasks"
        if problem is not None:
            self._reject(problem)
            return
        if msg.arbitration_id in self._tasks:
            self._tasks[msg.arbitration_id].modify_data(msg)
        else:
            self._tasks[msg.arbitration_id] = self.bus.send_periodic(msg, period, duration)

    # ---------------------------------------------------------------- to the client
    def backlog(self) -> int:
        queue = getattr(self.bus, "queue", None)
        return 0 if queue is None else int(queue.qsize())

    def _send_to_client(self) -> None:
        while self.running:
            msg = self.bus.recv(0.5)
            if msg is None:
                continue
            try:
                self.send_msg(msg)
            except (OSError, WebsocketClosed):
                break
            except Exception as exc:  # never let one frame end a client's delivery
                log.warning("client %s: frame not delivered: %r", self.peer, exc)
            self.last_delivery = time.monotonic()
        self.running = False

    def drop(self, reason: str) -> None:
        """Disconnect this client (from another thread)."""
        log.warning("client %s dropped: %s", self.peer, reason)
        self.running = False
        with contextlib.suppress(OSError):
            self._ws.socket.shutdown(socket.SHUT_RDWR)


def _binary_frame(data: bytearray) -> can.Message | None:
    if not data or data[0] != 1:
        raise ValueError("unknown binary message type")
    timestamp, arb_id, dlc, flags = struct.unpack_from(">dIBB", data, 1)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arb_id,
        dlc=dlc,
        is_extended_id=bool(flags & 0x1),
        is_remote_frame=bool(flags & 0x2),
        is_error_frame=bool(flags & 0x4),
        is_fd=bool(flags & 0x8),
        bitrate_switch=bool(flags & 0x10),
        error_state_indicator=bool(flags & 0x20),
        data=bytes(data[15:]),
        check=False,
    )


#: The can.Message keyword arguments a client may set (python-can-remote's JSON form).
_FRAME_FIELDS = frozenset(
    (
        "timestamp",
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "dlc",
        "data",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
        "channel",
    )
)


def _frame_fields(payload: Any) -> dict[str, Any]:
    if not isinstance(payload, dict):
        raise TypeError("frame is not an object")
    unknown = set(payload) - _FRAME_FIELDS
    if unknown:
        raise KeyError(f"unknown frame fields {sorted(unknown)}")
    fields = dict(payload)
    fields.pop("channel", None)
    data = fields.get("data", b"")
    if not isinstance(data, list | str) or len(data) > 64:
        raise ValueError("data must be a list of at most 64 byte values")
    fields["data"] = bytes(data) if isinstance(data, list) else bytes.fromhex(data)
    fields["check"] = False
    return fields


class HubRequestHandler(BaseHTTPRequestHandler):
    """One connection: a WebSocket upgrade to the bus, or a 404."""

    server: HubServer
    protocol_version = "HTTP/1.1"
    server_version = "loaderbus-hub"
    sys_version = ""
    disable_nagle_algorithm = True
    timeout = HANDSHAKE_TIMEOUT_S

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("%s " + format, self.address_string(), *args)

    def do_GET(self) -> None:
        if self.headers.get("Upgrade", "").lower() != "websocket":
            self.send_error(404, "this hub serves no files")
            return
        origin = self.headers.get("Origin")
        if origin is not None and origin not in self.server.allowed_origins:
            log.warning("refused a WebSocket from %s, Origin %r", self.address_string(), origin)
            self.send_error(403, "origin not allowed")
            return
        key = self.headers.get("Sec-WebSocket-Key", "")
        try:
            if len(base64.b64decode(key, validate=True)) != 16:
                raise ValueError(key)
        except (binascii.Error, ValueError):
            self.send_error(400, "bad Sec-WebSocket-Key")
            return
        offered = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "").split(",")]
        protocol = next((p for p in _PROTOCOLS if p in offered), "can.json.v1")
        self.send_response(101)
        self.send_header("Upgrade", "websocket")
        self.send_header("Connection", "Upgrade")
        accept = base64.b64encode(hashlib.sha1(key.encode("ascii") + _WS_GUID).digest())
        self.send_header("Sec-WebSocket-Accept", accept.decode())
        self.send_header("Sec-WebSocket-Protocol", protocol)
        self.end_headers()
        self.wfile.flush()
        self.close_connection = True
        websocket = BoundedWebSocket(self.request, protocol, self.server.max_message_bytes)
        peer = self.address_string()
        try:
            client = ClientProtocol(self.server, websocket, peer)
        except (WebsocketClosed, OSError, ValueError) as exc:
            log.info("client %s gave up before its bus request: %s", peer, exc)
            return
        self.request.settimeout(None)  # the bus phase blocks; the handshake did not
        log.info("client %s connected", peer)
        with self.server.tracking(client):
            client.run()
        log.info("client %s disconnected", peer)


class HubServer(ThreadingMixIn, HTTPServer):
    """The hub: one thread pair per client, every client on one ``virtual`` channel."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(
        self,
        host: str,
        port: int,
        *,
        max_clients: int = MAX_CLIENTS,
        allowed_origins: Sequence[str] = (),
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        max_backlog: int = MAX_BACKLOG,
        stall_time_s: float = STALL_TIME_S,
        channel: str = CHANNEL,
    ) -> None:
        self.stall_time_s = stall_time_s
        self.max_clients = max_clients
        self.allowed_origins = frozenset(allowed_origins)
        self.max_message_bytes = max_message_bytes
        self.max_backlog = max_backlog
        self.channel = channel
        self.rejected_frames = 0
        self._connections = 0
        self._clients: set[ClientProtocol] = set()
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        super().__init__((host, port), HubRequestHandler)
        self._watchdog = threading.Thread(target=self._watch_backlogs, daemon=True)
        self._watchdog.start()

    def count_rejected(self) -> None:
        with self._lock:
            self.rejected_frames += 1

    @contextlib.contextmanager
    def tracking(self, client: ClientProtocol) -> Any:
        with self._lock:
            self._clients.add(client)
        try:
            yield
        finally:
            with self._lock:
                self._clients.discard(client)

    def process_request(self, request: Any, client_address: Any) -> None:
        with self._lock:
            full = self._connections >= self.max_clients
            if not full:
                self._connections += 1
        if full:
            log.warning("refused %s: %d connections already", client_address, self.max_clients)
            with contextlib.suppress(OSError):
                request.sendall(
                    b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\n"
                    b"Connection: close\r\n\r\n"
                )
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except Exception:
            self._release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._release()

    def _release(self) -> None:
        with self._lock:
            self._connections -= 1

    def _watch_backlogs(self) -> None:
        while not self._stopping.wait(0.1):
            with self._lock:
                clients = list(self._clients)
            now = time.monotonic()
            for client in clients:
                backlog = client.backlog()
                if not client.running or backlog <= self.max_backlog:
                    continue
                idle = now - client.last_delivery
                if idle >= self.stall_time_s or backlog > 10 * self.max_backlog:
                    client.drop(f"{backlog} frames undelivered, none taken for {idle:.1f} s")

    def server_close(self) -> None:
        self._stopping.set()
        super().server_close()


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m bus.transports.hub_server",
        description="The loaderbus hub: python-can-remote's protocol on a virtual bus, "
        "hardened (no files served, frames checked, sizes and connections bounded).",
    )
    p.add_argument("-H", "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("-p", "--port", type=int, default=54701, help="TCP port (default 54701)")
    p.add_argument(
        "--max-clients",
        type=int,
        default=MAX_CLIENTS,
        help=f"connections served at a time (default {MAX_CLIENTS})",
    )
    p.add_argument(
        "--max-backlog",
        type=int,
        default=MAX_BACKLOG,
        help=f"frames queued for one client beyond which it is dropped if it takes none "
        f"for --stall-time (default {MAX_BACKLOG})",
    )
    p.add_argument(
        "--stall-time",
        type=float,
        default=STALL_TIME_S,
        metavar="S",
        help=f"seconds without taking a frame that make a backlogged client stalled "
        f"(default {STALL_TIME_S:g})",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="a browser Origin allowed to connect (repeatable; default: none)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()
    args = parse_args(argv)
    logging.basicConfig(
        level=["WARNING", "INFO", "DEBUG"][min(args.verbose, 2)],
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s hub: %(message)s",
    )
    try:
        server = HubServer(
            args.host,
            args.port,
            max_clients=args.max_clients,
            max_backlog=args.max_backlog,
            stall_time_s=args.stall_time,
            allowed_origins=args.allow_origin,
        )
    except OSError as exc:
        reason = exc.strerror or exc
        print(f"hub: cannot listen on {args.host}:{args.port}: {reason}", file=sys.stderr)
        return 1
    # the handler takes no lock (bus.stopping); a thread turns the stop into a shutdown
    with stop_on_signals() as stop:
        threading.Thread(target=_shutdown_on, args=(stop, server), daemon=True).start()
        log.info("listening on %s:%d", args.host, args.port)
        try:
            server.serve_forever(poll_interval=0.2)
        finally:
            server.server_close()
            if server.rejected_frames:
                log.warning("dropped %d bad frame(s) in all", server.rejected_frames)
    return 0


def _shutdown_on(stop: Stop, server: HubServer) -> None:
    stop.wait()
    server.shutdown()


if __name__ == "__main__":
    sys.exit(main())
