"""The hub's holes, attacked as a tester would, on loopback: each one stays closed.

python-can-remote 0.3.0's own server served any file by request path, stopped its fan-out
for good after one frame with an out-of-range id, allocated whatever a WebSocket header
announced, accepted any browser origin and any number of connections; the loaderbus hub
(:mod:`bus.transports.hub_server`) must do none of that.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from bus.transports import close_bus, open_bus
from bus.transports.hub import Hub

SECRET = "loaderbus-secret-3f1c9a"


def _http(port: int, request: bytes, timeout: float = 10.0) -> bytes:
    """Send one raw HTTP request; everything the server answers until it closes or waits."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(request)
        chunks = []
        s.settimeout(2.0)
        try:
            while chunk := s.recv(65536):
                chunks.append(chunk)
        except TimeoutError:
            pass
        return b"".join(chunks)


def _get(port: int, path: str) -> bytes:
    return _http(
        port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode()
    )


def _status(response: bytes) -> int:
    return int(response.split(b" ", 2)[1])


def _upgrade(origin: str | None = None) -> bytes:
    key = base64.b64encode(os.urandom(16)).decode()
    lines = [
        "GET / HTTP/1.1",
        "Host: 127.0.0.1",
        "Upgrade: websocket",
        "Connection: Upgrade",
        f"Sec-WebSocket-Key: {key}",
        "Sec-WebSocket-Version: 13",
        "Sec-WebSocket-Protocol: can.json.v1",
    ]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _ws_frame(payload: bytes, opcode: int = 0x1) -> bytes:
    """One masked client frame (RFC 6455)."""
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        head = struct.pack(">BB", 0x80 | opcode, 0x80 | n)
    elif n < 65536:
        head = struct.pack(">BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        head = struct.pack(">BBQ", 0x80 | opcode, 0x80 | 127, n)
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


class RawClient:
    """A hand-made WebSocket client of the hub that sends whatever it is told to."""

    def __init__(self, port: int, origin: str | None = None, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:  # before connecting, so that the window stays small
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(10.0)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall(_upgrade(origin))
        self.head = self._read_head()

    def _read_head(self) -> bytes:
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = self.sock.recv(1)
            if not chunk:
                break
            data += chunk
        return data

    @property
    def status(self) -> int:
        return _status(self.head)

    def send_event(self, event: object) -> None:
        self.sock.sendall(_ws_frame(json.dumps(event).encode()))

    def join(self) -> dict[str, object]:
        self.send_event({"type": "bus_request", "payload": {"config": {}}})
        return self.read_event()

    def read_frame(self) -> tuple[int, bytes]:
        b1, b2 = self._exactly(2)
        n = b2 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", self._exactly(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", self._exactly(8))
        return b1 & 0xF, self._exactly(n)

    def read_event(self) -> dict[str, object]:
        opcode, data = self.read_frame()
        assert opcode == 0x1, opcode
        event = json.loads(data)
        assert isinstance(event, dict)
        return event

    def _exactly(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise EOFError("connection closed")
            buf += chunk
        return buf

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw(hub: Hub) -> Iterator[list[RawClient]]:
    clients: list[RawClient] = []
    yield clients
    for c in clients:
        c.close()


# ------------------------------------------------------------------ files
@pytest.mark.parametrize(
    "path",
    [
        "/../../../../../../../../../etc/passwd",
        "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "/index.html",
        "/assets/bundle.js",
        "/",
    ],
)
def test_hub_serves_no_file(hub: Hub, path: str) -> None:
    response = _get(hub.port, path)
    assert _status(response) == 404
    assert b"root:" not in response
    assert b"<html" not in response.lower() or b"serves no files" in response


def test_a_secret_next_to_the_hub_is_not_served(hub: Hub, tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text(SECRET)
    for path in (f"/../../../../../../../../..{secret}", str(secret), f"/..{secret}"):
        response = _get(hub.port, path)
        assert _status(response) == 404
        assert SECRET.encode() not in response


# ------------------------------------------------------------------ frames
POISON = [
    {"arbitration_id": 2**32, "is_extended_id": True, "dlc": 0, "data": []},
    {"arbitration_id": 2**29, "is_extended_id": True, "dlc": 0, "data": []},
    {"arbitration_id": 0x800, "is_extended_id": False, "dlc": 0, "data": []},
    {"arbitration_id": -1, "is_extended_id": True, "dlc": 0, "data": []},
    {"arbitration_id": 0x100, "is_extended_id": True, "dlc": 300, "data": [1]},
    {"arbitration_id": 0x100, "is_extended_id": True, "dlc": 9, "data": list(range(9))},
    {"arbitration_id": 0x100, "is_extended_id": True, "dlc": 1, "data": [256]},
    {"arbitration_id": 0x100, "is_extended_id": True, "is_error_frame": True, "dlc": 0, "data": []},
    {"arbitration_id": "0x100", "is_extended_id": True, "dlc": 0, "data": []},
    {"arbitration_id": 0x100, "dlc": 0, "data": [], "bustype": "socketcan"},
    {"arbitration_id": 0x100, "timestamp": "nan", "dlc": 0, "data": []},
]


def test_poison_frames_are_dropped_and_the_bus_goes_on(hub: Hub, raw: list[RawClient]) -> None:
    a, b = open_bus(hub.spec), open_bus(hub.spec)
    try:
        attacker = RawClient(hub.port)
        raw.append(attacker)
        assert attacker.status == 101
        assert attacker.join()["type"] == "bus_response"
        for payload in POISON:
            attacker.send_event({"type": "message", "payload": payload})
        attacker.sock.sendall(_ws_frame(b"{not json"))
        attacker.sock.sendall(_ws_frame(b'["a list"]'))
        # binary form: dlc 255 announced for 2 data bytes
        binary = bytes([1]) + struct.pack(">dIBB", 0.0, 0x100, 255, 1) + b"\x01\x02"
        attacker.sock.sendall(_ws_frame(binary, opcode=0x2))
        # one good frame from the attacker, then one from a: both reach b, nothing else
        attacker.send_event(
            {
                "type": "message",
                "payload": {
                    "arbitration_id": 0x18FF0001,
                    "is_extended_id": True,
                    "dlc": 1,
                    "data": [7],
                },
            }
        )
        a.send(can.Message(arbitration_id=0x18FF0002, data=b"\x08"))
        got = []
        deadline = time.monotonic() + 10.0
        while len(got) < 2 and time.monotonic() < deadline:
            msg = b.recv(0.5)
            if msg is not None:
                got.append(msg)
        # (two senders: their frames may interleave either way)
        assert sorted((m.arbitration_id, bytes(m.data)) for m in got) == [
            (0x18FF0001, b"\x07"),
            (0x18FF0002, b"\x08"),
        ]
        assert b.recv(0.3) is None  # no poison arrived later either
        # the attacker was not disconnected: it still gets a's frames
        a.send(can.Message(arbitration_id=0x18FF0003, data=b"\x09"))
        event = attacker.read_event()
        assert event["type"] == "message"
        # and b still receives a's frames (the fan-out did not stop)
        assert b.recv(5.0) is not None
    finally:
        close_bus(a)
        close_bus(b)


# ------------------------------------------------------------------ sizes
def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_announced_length_is_never_allocated(hub: Hub, raw: list[RawClient]) -> None:
    assert hub.pid is not None
    before = _rss_kib(hub.pid)
    for _ in range(2):
        attacker = RawClient(hub.port)
        raw.append(attacker)
        attacker.join()
        # 14-byte header: FIN+binary, masked, 64-bit length of 1 GiB, mask
        attacker.sock.sendall(struct.pack(">BBQ", 0x82, 0xFF, 1 << 30) + b"\0\0\0\0")
        opcode, data = attacker.read_frame()
        assert opcode == 0x8  # the hub closes the connection ...
        assert struct.unpack(">H", data[:2])[0] == 1009  # ... as "message too big"
    assert _rss_kib(hub.pid) - before < 64 * 1024
    with open_bus(hub.spec) as a, open_bus(hub.spec) as b:  # and it still serves
        a.send(can.Message(arbitration_id=0x18FF0001, data=b"\x01"))
        assert b.recv(5.0) is not None


# ------------------------------------------------------------------ origins, connections
def test_a_browser_origin_is_refused(hub: Hub, raw: list[RawClient]) -> None:
    page = RawClient(hub.port, origin="http://evil.example")
    raw.append(page)
    assert page.status == 403
    local_page = RawClient(hub.port, origin=f"http://127.0.0.1:{hub.port}")
    raw.append(local_page)
    assert local_page.status == 403
    tool = RawClient(hub.port)  # python-can-remote's client sends no Origin
    raw.append(tool)
    assert tool.status == 101


def test_an_allowed_origin_connects(free_port: int) -> None:
    with Hub(port=free_port, options=["--allow-origin", "http://127.0.0.1:9000"]):
        page = RawClient(free_port, origin="http://127.0.0.1:9000")
        try:
            assert page.status == 101
        finally:
            page.close()


def test_connection_count_is_bounded(free_port: int) -> None:
    with Hub(port=free_port, options=["--max-clients", "3"]) as hub:
        idle = [socket.create_connection(("127.0.0.1", free_port)) for _ in range(3)]
        try:
            # the kernel completes a connection before the hub accepts it: until the hub
            # has taken all three, a fourth may still get in (and leaves at once)
            deadline = time.monotonic() + 10.0
            while (status := _status(_http(free_port, _upgrade()))) != 503:
                assert status == 101
                assert time.monotonic() < deadline, "a fourth connection is still served"
                time.sleep(0.05)
        finally:
            for s in idle:
                s.close()
        # once they are gone the hub serves again
        deadline = time.monotonic() + 10.0
        while True:
            try:
                bus = open_bus(hub.spec)
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        close_bus(bus)


def test_a_stalled_client_is_dropped_and_stalls_nobody(free_port: int) -> None:
    n = 20_000
    LEAD = 2_000  # below 10 x the --max-backlog of 500
    with Hub(port=free_port, options=["--max-backlog", "500", "--stall-time", "0.5"]) as hub:
        stalled = RawClient(free_port, rcvbuf=4096)
        try:
            stalled.join()  # ... and then never reads
            a, b = open_bus(hub.spec), open_bus(hub.spec)
            try:
                seen: list[int] = []

                def read() -> None:
                    deadline = time.monotonic() + 60.0
                    while len(seen) < n and time.monotonic() < deadline:
                        msg = b.recv(0.5)
                        if msg is not None:
                            seen.append(int.from_bytes(msg.data, "little"))

                reader = threading.Thread(target=read)
                reader.start()
                for i in range(n):
                    # never more than LEAD frames ahead of the reader: a reader that keeps
                    # taking frames is not one to drop, however slow python-can-remote's
                    # byte-wise client is beside this sender (ten times the backlog bound
                    # behind, the hub drops it at once); the stalled one gets all n queued
                    if i - len(seen) > LEAD:
                        deadline = time.monotonic() + 60.0
                        while i - len(seen) > LEAD // 2:
                            assert reader.is_alive() and time.monotonic() < deadline, "reader"
                            time.sleep(0.001)
                    a.send(can.Message(arbitration_id=0x18FF0000, data=i.to_bytes(4, "little")))
                reader.join()
                assert seen == list(range(n))  # the reader got everything, in order
            finally:
                close_bus(a)
                close_bus(b)
            # the stalled one was cut off: after what its buffers held, the stream ends
            stalled.sock.settimeout(10.0)
            with pytest.raises((EOFError, ConnectionResetError)):
                while True:
                    stalled.read_frame()
        finally:
            stalled.close()
