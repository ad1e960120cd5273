"""The broker on the network, opt-in: TLS and a shared token, or nothing.

The broker itself only listens on a Unix socket that only its user can reach. To let
another machine on the bus, ``loaderbus hub --listen HOST:PORT --tls-cert C --tls-key K
--token-file T`` starts this gateway beside it: it accepts TLS connections, requires the
first record of each (:data:`bus.transports.wire.TOKEN`) to carry the shared secret
(compared in constant time; anything else ends the connection), and then relays the
client's records to the broker and the broker's to the client, unchanged (the broker
checks every frame as for any client). No TLS, no token: no listener.

A client says ``-i loaderbus -c tls://HOST:PORT`` with ``token_file`` (and ``ca_file``
for a certificate not signed by a known authority) in its bus options
(``CAN_CONFIG='{"token_file": "...", "ca_file": "..."}'`` or ``~/.canrc``).
"""

from __future__ import annotations

import argparse
import contextlib
import hmac
import logging
import selectors
import socket
import ssl
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from bus.lifecycle import ChildError, ChildProcess, die_with_parent, module_argv
from bus.stopping import stop_on_signals
from bus.transports import wire
from bus.transports.base import port_accepts
from dbc.errors import BadInput, LinkError

log = logging.getLogger(__name__)

#: Seconds a network client has for the TLS handshake and its token.
AUTH_TIMEOUT_S = 10.0
#: Network clients at a time.
MAX_CLIENTS = 16
#: Shortest shared secret accepted.
MIN_TOKEN = 16


class GatewayError(LinkError):
    """The gateway could not start."""


def read_token(path: str | Path) -> bytes:
    """The shared secret in ``path`` (surrounding white space stripped), at least
    :data:`MIN_TOKEN` bytes; :class:`dbc.errors.BadInput` otherwise."""
    try:
        token = Path(path).read_bytes().strip()
    except OSError as exc:
        raise BadInput(f"token file {path}: {exc.strerror or exc}") from exc
    if len(token) < MIN_TOKEN:
        raise BadInput(f"token file {path}: the token must be at least {MIN_TOKEN} bytes")
    return token


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6)."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise BadInput(f"--listen {text!r}: expected HOST:PORT")
    return host.strip("[]"), int(port)


def _relay(a: socket.socket, b: socket.socket) -> None:
    """Copy bytes both ways until either side closes."""
    sel = selectors.DefaultSelector()
    sel.register(a, selectors.EVENT_READ, b)
    sel.register(b, selectors.EVENT_READ, a)
    try:
        while True:
            for key, _ in sel.select():
                src: socket.socket = key.fileobj  # type: ignore[assignment]
                try:
                    data = src.recv(65536)
                except (ssl.SSLWantReadError, BlockingIOError):
                    continue
                if not data:
                    return
                key.data.sendall(data)
    except (OSError, ssl.SSLError) as exc:
        log.info("relay ended: %s", exc)
    finally:
        sel.close()


def _authenticate(conn: ssl.SSLSocket, token: bytes) -> bytes | None:
    """Read the first record: the token. Returns what came after it, or None."""
    conn.settimeout(AUTH_TIMEOUT_S)
    buf = bytearray()
    while True:
        chunk = conn.recv(4096)
        if not chunk:
            return None
        buf += chunk
        try:
            records = list(wire.split(buf))
        except wire.ProtocolError:
            return None
        if records:
            kind, start, end = records[0]
            body = bytes(buf[start + wire.HEAD_SIZE : end])
            if kind != wire.TOKEN or not hmac.compare_digest(body, token):
                return None
            return bytes(buf[end:])
        if len(buf) > wire.MAX_RECORD + wire.HEAD_SIZE:
            return None


class Gateway:
    """TLS listener relaying authenticated clients to the broker on ``socket_path``."""

    def __init__(
        self,
        host: str,
        port: int,
        socket_path: Path,
        context: ssl.SSLContext,
        token: bytes,
        max_clients: int = MAX_CLIENTS,
    ) -> None:
        self.socket_path = socket_path
        self.context = context
        self.token = token
        self.max_clients = max_clients
        self._slots = threading.BoundedSemaphore(max_clients)
        self.listener = socket.create_server((host, port))
        self.listener.settimeout(0.2)

    def serve(self, stop: threading.Event) -> None:
        with self.listener:
            while not stop.is_set():
                try:
                    raw, peer = self.listener.accept()
                except TimeoutError:
                    continue
                if not self._slots.acquire(blocking=False):
                    log.warning("refused %s: %d network clients already", peer, self.max_clients)
                    raw.close()
                    continue
                threading.Thread(target=self._client, args=(raw, peer), daemon=True).start()

    def _client(self, raw: socket.socket, peer: object) -> None:
        try:
            raw.settimeout(AUTH_TIMEOUT_S)
            try:
                conn = self.context.wrap_socket(raw, server_side=True)
            except (ssl.SSLError, OSError) as exc:
                log.warning("%s: TLS handshake failed: %s", peer, exc)
                return
            with conn:
                rest = _authenticate(conn, self.token)
                if rest is None:
                    log.warning("%s: refused (no valid token)", peer)
                    return
                conn.settimeout(None)
                with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as local:
                    local.connect(str(self.socket_path))
                    if rest:
                        local.sendall(rest)
                    log.info("%s: authenticated, relaying to %s", peer, self.socket_path)
                    _relay(conn, local)
        except OSError as exc:
            log.info("%s: %s", peer, exc)
        finally:
            with contextlib.suppress(OSError):
                raw.close()
            self._slots.release()


def server_context(cert: str | Path, key: str | Path) -> ssl.SSLContext:
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except (OSError, ssl.SSLError) as exc:
        raise BadInput(f"TLS certificate {cert} / key {key}: {exc}") from exc
    return ctx


class GatewayProcess(ChildProcess):
    """A ``python -m bus.transports.gateway`` child (it dies with this process)."""

    name = "gateway"

    def __init__(
        self, listen: str, socket_path: Path, cert: Path, key: Path, token_file: Path, **kw: object
    ) -> None:
        host, port = parse_address(listen)
        argv = module_argv("bus.transports.gateway", "--listen", listen)
        argv += ["--socket", str(socket_path), "--tls-cert", str(cert), "--tls-key", str(key)]
        argv += ["--token-file", str(token_file)]
        super().__init__(argv, ready=lambda: port_accepts(host, port, 0.2), **kw)  # type: ignore[arg-type]
        self.listen = listen

    def start(self) -> GatewayProcess:
        try:
            super().start()
        except ChildError as exc:
            raise GatewayError(str(exc)) from None
        return self

    def describe(self) -> str:
        return f"TLS gateway on {self.listen} (pid {self.pid})"


def main(argv: Sequence[str] | None = None) -> int:
    die_with_parent()
    p = argparse.ArgumentParser(prog="python -m bus.transports.gateway", description=__doc__)
    p.add_argument("--listen", required=True, metavar="HOST:PORT")
    p.add_argument("--socket", required=True, help="the broker's socket")
    p.add_argument("--tls-cert", required=True)
    p.add_argument("--tls-key", required=True)
    p.add_argument("--token-file", required=True)
    p.add_argument("--max-clients", type=int, default=MAX_CLIENTS)
    args = p.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s gateway: %(message)s",
    )
    try:
        host, port = parse_address(args.listen)
        gateway = Gateway(
            host,
            port,
            Path(args.socket),
            server_context(args.tls_cert, args.tls_key),
            read_token(args.token_file),
            args.max_clients,
        )
    except (BadInput, OSError) as exc:
        print(f"gateway: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, BadInput) else 1
    with stop_on_signals() as stop:  # a handler that takes no lock (bus.stopping)
        log.info("listening on %s (TLS, token) for %s", args.listen, args.socket)
        gateway.serve(stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
