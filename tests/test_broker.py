"""The loaderbus broker and its python-can interface (``-i loaderbus``): one order for
every client, every frame checked, no client able to stall the others, sizes and
connections bounded, reconnection after a restart, nothing left behind by a SIGKILL."""

from __future__ import annotations

import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from helpers.processes import alive, python_env, running, wait_until

from bus.frames import fields_problem
from bus.transports import BusSpec, close_bus, open_bus, wire
from bus.transports import ring as shared
from bus.transports.broker import BrokerError, BrokerProcess, listening, runtime_dir, socket_path
from bus.transports.lbus import LoaderbusBus


@pytest.fixture
def sock(tmp_path: Path) -> Path:
    d = tmp_path / "bus"
    d.mkdir(mode=0o700)
    return d / "test.sock"


@pytest.fixture
def broker(sock: Path) -> Iterator[BrokerProcess]:
    b = BrokerProcess(sock).start()
    try:
        yield b
    finally:
        b.stop()


def spec(path: Path) -> BusSpec:
    return BusSpec("loaderbus", str(path))


def frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x18FF0000 | (i & 0xFF), data=i.to_bytes(4, "little"))


def drain(bus: can.BusABC, n: int, timeout: float = 10.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        msg = bus.recv(0.2)
        if msg is not None:
            got.append(msg)
    return got


# ------------------------------------------------------------------ order and content
def test_every_client_sees_one_order(broker: BrokerProcess, sock: Path) -> None:
    a, b, c = (open_bus(spec(sock)) for _ in range(3))
    try:
        for i in range(200):
            (a if i % 2 else b).send(frame(i))
        got_c = [int.from_bytes(m.data, "little") for m in drain(c, 200)]
        assert sorted(got_c) == list(range(200))
        # a sees b's frames (and not its own), in the order c saw them
        got_a = [int.from_bytes(m.data, "little") for m in drain(a, 100)]
        assert got_a == [i for i in got_c if i % 2 == 0]
        assert a.recv(0.2) is None
    finally:
        for bus in (a, b, c):
            close_bus(bus)


def test_frames_keep_their_content(broker: BrokerProcess, sock: Path) -> None:
    a, b = open_bus(spec(sock)), open_bus(spec(sock))
    try:
        sent = [
            can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""),
            can.Message(arbitration_id=(1 << 29) - 1, data=bytes(range(8))),
            can.Message(arbitration_id=0x100, is_fd=True, bitrate_switch=True, data=bytes(64)),
            can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4),
        ]
        for m in sent:
            a.send(m)
        got = drain(b, len(sent))
        for s, g in zip(sent, got, strict=True):
            assert s.equals(g, timestamp_delta=None, check_channel=False, check_direction=False)
    finally:
        close_bus(a)
        close_bus(b)


def test_own_frames_come_back_only_when_asked(broker: BrokerProcess, sock: Path) -> None:
    bus = LoaderbusBus(str(sock), receive_own_messages=True)
    try:
        bus.send(frame(7))
        got = bus.recv(2.0)
        assert got is not None and bytes(got.data) == frame(7).data and not got.is_rx
    finally:
        bus.shutdown()


def test_a_client_cannot_send_what_no_bus_carries(broker: BrokerProcess, sock: Path) -> None:
    bus = open_bus(spec(sock))
    try:
        with pytest.raises(ValueError, match="out of range"):
            bus.send(can.Message(arbitration_id=1 << 30, data=b"", check=False))
    finally:
        close_bus(bus)


# ------------------------------------------------------------------ attacks
class Raw:
    """A hand-made client that writes whatever it is told."""

    def __init__(self, path: Path, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(10.0)
        self.sock.connect(str(path))
        self.sock.sendall(wire.hello("raw"))

    def closed_by_peer(self, timeout: float = 10.0) -> bool:
        """Whether the broker closes this connection within ``timeout`` s, judged from
        the socket's hang-up without reading: a read would take frames, and a stalled
        client that takes frames before the stall time has passed is no longer stalled
        (on a quick machine the sender was done, and this read, well inside it)."""
        poller = select.poll()
        poller.register(self.sock, select.POLLRDHUP)
        hung_up = select.POLLRDHUP | select.POLLHUP | select.POLLERR
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0.0:
            if any(ev & hung_up for _fd, ev in poller.poll(left * 1000.0)):
                return True
        return False

    def close(self) -> None:
        self.sock.close()


def _frame_record(arb: int, flags: int, dlc: int, data: bytes) -> bytes:
    body = struct.pack("<IBBd", arb, flags, dlc, 0.0) + data
    return struct.pack("<HB", len(body) + 1, wire.FRAME) + body


def test_bad_frames_are_dropped_for_their_sender_alone(broker: BrokerProcess, sock: Path) -> None:
    a, b = open_bus(spec(sock)), open_bus(spec(sock))
    attacker = Raw(sock)
    try:
        for record in (
            _frame_record(1 << 29, 0x01, 0, b""),  # extended id out of range
            _frame_record(0x800, 0x00, 0, b""),  # standard id out of range
            _frame_record(0x100, 0x01, 9, bytes(8)),  # dlc != length
            _frame_record(0x100, 0x05, 0, b""),  # error frame
            _frame_record(0x100, 0x41, 0, b""),  # unknown flag
            _frame_record(0x100, 0x01, 12, bytes(12)),  # 12 bytes on a classic frame
        ):
            attacker.sock.sendall(record)
        attacker.sock.sendall(_frame_record(0x18FF0001, 0x01, 1, b"\x07"))  # one good one
        a.send(frame(2))
        got = drain(b, 2)
        assert sorted((m.arbitration_id, bytes(m.data)) for m in got) == [
            (0x18FF0001, b"\x07"),
            (0x18FF0002, (2).to_bytes(4, "little")),
        ]
        assert b.recv(0.3) is None
        assert not attacker.closed_by_peer(0.3)  # still connected: it may send good frames
    finally:
        attacker.close()
        close_bus(a)
        close_bus(b)


def test_the_record_check_is_the_frame_rules_verdict() -> None:
    """wire.record_problem (the broker's and the clients' check, a table lookup) refuses
    exactly what bus.frames' rules refuse, over every shape a record can have."""
    ids = (0, 0x7FF, 0x800, (1 << 29) - 1, 1 << 29, 0xFFFFFFFF)
    stamps = (0.0, -1.5, 1e300, float("inf"), float("-inf"), float("nan"))
    checked = 0
    for flags in range(256):
        for dlc in (0, 1, 7, 8, 9, 12, 15, 16, 63, 64, 65, 255):
            for n in (0, 1, 7, 8, 9, 12, 13, 16, 48, 64):
                for arb, ts in zip(ids, stamps, strict=True):
                    body = struct.pack("<IBBd", arb, flags, dlc, ts) + bytes(n)
                    record = struct.pack("<HB", len(body) + 1, wire.FRAME) + body
                    problem = wire.record_problem(record, 0, len(record))
                    bits = tuple(bool(flags & b) for b in (1, 2, 4, 8, 16, 32))
                    expected = fields_problem(arb, bits, dlc, bytes(n), ts)  # type: ignore[arg-type]
                    expected = expected if flags < 64 else "unknown flags"
                    assert (problem is None) == (expected is None), (arb, flags, dlc, n, ts)
                    checked += problem is None
    assert checked > 100  # the good shapes are among them


def test_clients_on_the_ring_and_on_the_socket_see_one_order(
    broker: BrokerProcess, sock: Path
) -> None:
    """Local clients share the broker's ring, others (``ring=False``, across TLS) keep the
    socket; frames sent at once from both kinds reach every client in the one order."""
    if not shared.SUPPORTED:
        pytest.skip("the ring needs Linux on x86-64")
    a, r = LoaderbusBus(str(sock)), LoaderbusBus(str(sock))
    s, q = LoaderbusBus(str(sock), ring=False), LoaderbusBus(str(sock), ring=False)
    try:
        assert (a.on_ring, r.on_ring, s.on_ring, q.on_ring) == (True, True, False, False)
        n = 500

        def send(bus: can.BusABC, odd: int) -> None:
            for i in range(n):
                bus.send(frame(2 * i + odd))

        senders = [threading.Thread(target=send, args=(b, odd)) for b, odd in ((a, 0), (s, 1))]
        for t in senders:
            t.start()
        for t in senders:
            t.join(60)
        seen = {
            name: [int.from_bytes(m.data, "little") for m in drain(bus, count)]
            for name, bus, count in (("r", r, 2 * n), ("q", q, 2 * n), ("a", a, n), ("s", s, n))
        }
        assert sorted(seen["r"]) == list(range(2 * n))
        assert seen["q"] == seen["r"]  # one order on the ring and on the socket
        assert seen["a"] == [i for i in seen["r"] if i % 2]  # each sees the other's, in it
        assert seen["s"] == [i for i in seen["r"] if not i % 2]
    finally:
        for bus in (a, r, s, q):
            bus.shutdown()


def test_a_damaged_frame_in_the_ring_reaches_nobody(broker: BrokerProcess, sock: Path) -> None:
    """The ring is memory every local client may write: a record in it that no bus could
    carry is dropped by each reader (and by the broker for the socket's clients), and
    the frames after it still arrive."""
    if not shared.SUPPORTED:
        pytest.skip("the ring needs Linux on x86-64")
    attacker, reader = LoaderbusBus(str(sock)), LoaderbusBus(str(sock))
    socket_reader = LoaderbusBus(str(sock), ring=False)
    try:
        ring = attacker._ring
        assert ring is not None
        ring.publish(_frame_record(1 << 29, 0x01, 0, b""), attacker.number)  # id too big
        ring.publish(b"\x05\x00\x07junk", attacker.number)  # not a record at all
        attacker.send(frame(3))
        for bus in (reader, socket_reader):
            got = drain(bus, 3, timeout=2.0)
            assert [bytes(m.data) for m in got] == [frame(3).data]
        assert reader.bad == 2
    finally:
        for bus in (attacker, reader, socket_reader):
            bus.shutdown()


def test_a_broker_without_the_ring_keeps_every_client_on_the_socket(sock: Path) -> None:
    with BrokerProcess(sock, options=["--no-ring"]):
        a, b = LoaderbusBus(str(sock)), LoaderbusBus(str(sock))
        try:
            assert not a.on_ring and not b.on_ring
            a.send(frame(5))
            got = b.recv(5.0)
            assert got is not None and bytes(got.data) == frame(5).data
        finally:
            a.shutdown()
            b.shutdown()


@pytest.mark.parametrize(
    "garbage",
    [
        struct.pack("<HB", 60000, wire.FRAME),  # a length no record has: nothing allocated
        struct.pack("<HB", 4, 99) + b"xxx",  # an unknown kind
        struct.pack("<HB", 3, wire.FRAME) + b"xx",  # a frame record too short
        b"GET / HTTP/1.1\r\n\r\n",  # not this protocol at all
    ],
    ids=["length", "kind", "short", "http"],
)
def test_a_client_that_breaks_the_format_is_dropped(
    broker: BrokerProcess, sock: Path, garbage: bytes
) -> None:
    a, b = open_bus(spec(sock)), open_bus(spec(sock))
    bad = Raw(sock)
    try:
        bad.sock.sendall(garbage)
        assert bad.closed_by_peer()
        a.send(frame(1))
        assert len(drain(b, 1)) == 1  # the others go on
    finally:
        bad.close()
        close_bus(a)
        close_bus(b)


def test_connections_are_bounded(sock: Path) -> None:
    with BrokerProcess(sock, options=["--max-clients", "2"]):
        a, b = open_bus(spec(sock)), open_bus(spec(sock))
        try:
            with pytest.raises(can.CanInitializationError):
                LoaderbusBus(str(sock))
        finally:
            close_bus(a)
            close_bus(b)
        deadline = time.monotonic() + 10.0  # a place is free again once the broker sees them go
        while True:
            try:
                c = open_bus(spec(sock))
                break
            except can.CanInitializationError:
                assert time.monotonic() < deadline
                time.sleep(0.05)
        close_bus(c)


def test_a_stalled_client_is_dropped_and_stalls_nobody(sock: Path) -> None:
    n = 30_000
    opts = ["--max-backlog", "20000", "--stall-time", "0.5"]
    with BrokerProcess(sock, options=opts):
        stalled = Raw(sock, rcvbuf=4096)  # connects, then never reads
        a, b = open_bus(spec(sock)), open_bus(spec(sock))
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
                a.send(can.Message(arbitration_id=0x18FF0000, data=i.to_bytes(4, "little")))
            reader.join()
            assert seen == list(range(n))  # the reader got everything, in order
            assert stalled.closed_by_peer()
        finally:
            stalled.close()
            close_bus(a)
            close_bus(b)


def test_clients_that_vanish_while_frames_flow_leave_the_broker_serving(sock: Path) -> None:
    """A client may close between the broker's last read of it and its next write to it
    (an ECU that exits mid-session): that write fails, the client is dropped, and the
    broker goes on serving the others."""
    with BrokerProcess(sock) as b:
        sender, keeper = open_bus(spec(sock)), open_bus(spec(sock))
        stop = threading.Event()

        def flood() -> None:
            i = 0
            while not stop.is_set():
                sender.send(frame(i))
                i += 1

        flooder = threading.Thread(target=flood)
        flooder.start()
        try:
            for _ in range(40):
                goners = [Raw(sock) for _ in range(8)]
                for g in goners:
                    g.sock.setsockopt(  # close with a reset: the next write fails at once
                        socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                    )
                    g.sock.recv(1)  # welcomed: the broker writes frames to it
                    g.close()
                assert b.running(), "the broker died"
            stop.set()
            flooder.join()
            sender.send(frame(7))  # the broker still serves whoever stayed
            got = drain(keeper, 10**9, timeout=2.0)
            assert got and got[-1].data == frame(7).data
        finally:
            stop.set()
            flooder.join()
            close_bus(sender)
            close_bus(keeper)


# ------------------------------------------------------------------ the socket and its directory
def test_the_runtime_directory_is_the_users_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    d = runtime_dir()
    assert d == tmp_path / "loaderbus" and (d.stat().st_mode & 0o777) == 0o700
    d.chmod(0o755)
    with pytest.raises(BrokerError, match="other users"):
        runtime_dir()
    d.chmod(0o700)
    assert socket_path("default") == d / "default.sock"
    assert socket_path("/x/y.sock") == Path("/x/y.sock")
    with pytest.raises(ValueError, match="URL"):
        socket_path("ws://127.0.0.1:54701/")
    with pytest.raises(ValueError, match="letters"):
        socket_path("a b")


def test_the_socket_is_for_its_user_only(broker: BrokerProcess, sock: Path) -> None:
    assert (sock.stat().st_mode & 0o077) == 0


def test_a_second_broker_on_a_served_socket_is_refused(broker: BrokerProcess, sock: Path) -> None:
    with pytest.raises(BrokerError, match="already serves"):
        BrokerProcess(sock).start()


def test_a_stale_socket_is_taken_over(sock: Path) -> None:
    with BrokerProcess(sock) as first:
        assert first.process is not None
        first.process.kill()  # leaves its socket file behind
        first.process.wait()
    assert sock.exists() and not listening(sock)
    with BrokerProcess(sock):
        assert listening(sock)


# ------------------------------------------------------------------ restarts and kills
def test_clients_reconnect_when_the_broker_restarts(sock: Path) -> None:
    first = BrokerProcess(sock).start()
    a, b = LoaderbusBus(str(sock)), LoaderbusBus(str(sock))
    second: BrokerProcess | None = None
    try:
        a.send(frame(1))
        assert b.recv(5.0) is not None
        assert first.process is not None
        first.process.kill()  # SIGKILL: no goodbye
        first.process.wait()
        assert b.recv(0.3) is None  # gone: nothing arrives, nothing raises
        a.send(frame(2))  # dropped and counted while the broker is away
        assert a.dropped >= 1
        wait_until(lambda: b.recv(0.05) is None and not b.connected, 10.0, "b to see it gone")
        second = BrokerProcess(sock).start()
        deadline = time.monotonic() + 20.0
        got = None
        while got is None and time.monotonic() < deadline:
            a.send(frame(3))
            got = b.recv(0.2)
        assert got is not None and bytes(got.data) == frame(3).data
        assert [e for e, _ in b.link_events] == ["lost", "restored"]
    finally:
        a.shutdown()
        b.shutdown()
        first.stop()
        if second is not None:
            second.stop()


def test_sigkill_of_loaderbus_hub_leaves_no_broker(sock: Path) -> None:
    # -c: the same flag its clients name the bus with (an alias of --name)
    cmd = [sys.executable, "-m", "loaderbus.cli", "hub", "-c", str(sock)]
    with running(cmd, env=python_env()) as proc:
        wait_until(lambda: listening(sock), 30.0)
        children = _children(proc.pid)
        assert children, "loaderbus hub started no broker"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_until(lambda: not any(alive(pid) for pid in children), 10.0)
    assert not listening(sock)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_recv_keeps_its_timeout_while_a_record_trickles_in(tmp_path: Path) -> None:
    """A record that comes a byte at a time wakes recv often; each wake must not start
    the timeout again (a trickling peer would hold recv(0.3) for as long as it likes)."""
    path = tmp_path / "trickle.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(str(path))
    server.listen(1)
    done = threading.Event()
    record = wire.encode_frame(frame(1))

    def trickle() -> None:
        conn, _ = server.accept()
        with conn:
            conn.recv(300)  # the client's HELLO
            conn.sendall(wire.welcome(1))
            for byte in record:  # one byte every 50 ms: the record takes over a second
                if done.wait(0.05):
                    return
                conn.sendall(bytes([byte]))
            done.wait(10)

    thread = threading.Thread(target=trickle, daemon=True)
    thread.start()
    bus = LoaderbusBus(str(path), reconnect=False, ring=False)  # a stand-in broker: the socket
    try:
        t0 = time.monotonic()
        got = bus.recv(0.3)
        took = time.monotonic() - t0
        assert got is None  # the record was not complete within the timeout
        assert took < 0.3 + 0.5  # and recv returned near it, not when the record completed
        assert bus.recv(5.0) is not None  # the record itself arrives whole
    finally:
        done.set()
        bus.shutdown()
        thread.join(10)
        server.close()


def test_a_reader_on_the_ring_spins_only_while_spinning_pays(
    broker: BrokerProcess, sock: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Spinning saves a wake-up when the answer comes within the spin; it only burns CPU
    when it does not, and beside busy processes it keeps the peer off its CPU. A reader
    stops spinning for a while after SPIN_MISSES empty spins in a row, or after one spin
    that was descheduled (it took far longer than it was to last)."""
    if not shared.SUPPORTED:
        pytest.skip("the ring needs Linux on x86-64")
    from bus.transports import lbus

    class Ring:
        def __init__(self, answer: bool, takes_s: float = 0.0) -> None:
            self.answer, self.takes_s, self.calls = answer, takes_s, 0

        def spin(self, cursor: int, spin_s: float) -> bool:
            self.calls += 1
            clock[0] += self.takes_s
            return self.answer

    clock = [100.0]
    monkeypatch.setattr(lbus.time, "perf_counter", lambda: clock[0])
    bus = LoaderbusBus(str(sock))
    try:
        spin, now = lbus.SPIN_S, time.monotonic()
        nothing = Ring(False)
        for _ in range(lbus.SPIN_MISSES):
            assert not bus._spin(nothing, 0, spin, now)  # type: ignore[arg-type]
        assert nothing.calls == lbus.SPIN_MISSES
        assert not bus._spin(Ring(True), 0, spin, now)  # type: ignore[arg-type]  # off now
        later = now + lbus.SPIN_OFF_S + 0.01
        answered = Ring(True)
        assert bus._spin(answered, 0, spin, later)  # type: ignore[arg-type]  # on again
        assert bus._spin(Ring(False), 0, spin, later) is False  # type: ignore[arg-type]
        assert bus._spin(answered, 0, spin, later)  # type: ignore[arg-type]  # a hit: count anew
        descheduled = Ring(True, takes_s=0.003)  # 3 ms for a 50 us spin
        assert bus._spin(descheduled, 0, spin, later)  # type: ignore[arg-type]
        assert not bus._spin(answered, 0, spin, later)  # type: ignore[arg-type]  # off again
        assert answered.calls == 2
    finally:
        bus.shutdown()


HOLDER = r"""
import ctypes, os, signal, sys
from bus.transports.lbus import LoaderbusBus
bus = LoaderbusBus(sys.argv[1])
assert bus.on_ring
assert ctypes.CDLL(None).pthread_mutex_lock(bus._ring._mutex) == 0
print("holding", flush=True)
os.kill(os.getpid(), signal.SIGSTOP)  # stopped inside its write, the lock held
"""


def test_a_client_stopped_inside_its_write_stalls_nobody(broker: BrokerProcess, sock: Path) -> None:
    """A client stopped (SIGSTOP) while it holds the ring's lock would hold up every
    writer. The first writer to find the lock held leaves the ring and tells the broker,
    which gives the ring up: every client goes on through the broker, in its one order."""
    if not shared.SUPPORTED:
        pytest.skip("the ring needs Linux on x86-64")
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(sock)],
        env=python_env(),
        stdout=subprocess.PIPE,
        text=True,
    )
    a = b = s = None
    try:
        a, b = LoaderbusBus(str(sock)), LoaderbusBus(str(sock))
        s = LoaderbusBus(str(sock), ring=False)
        assert a.on_ring and b.on_ring
        assert holder.stdout is not None and holder.stdout.readline() == "holding\n"
        a.send(frame(1))  # the lock is held: a leaves the ring, the frame goes round it
        for bus in (b, s):
            got = drain(bus, 1, timeout=10.0)
            assert [bytes(m.data) for m in got] == [frame(1).data]
        b.send(frame(2))
        for bus in (a, s):
            got = drain(bus, 1, timeout=10.0)
            assert [bytes(m.data) for m in got] == [frame(2).data]
        assert not a.on_ring and not b.on_ring
        c = LoaderbusBus(str(sock))  # and a newcomer is not given the wedged ring
        try:
            assert not c.on_ring
            c.send(frame(3))
            assert [bytes(m.data) for m in drain(a, 1)] == [frame(3).data]
        finally:
            c.shutdown()
    finally:
        os.kill(holder.pid, signal.SIGCONT)
        holder.kill()
        holder.wait()
        for bus in (a, b, s):
            if bus is not None:
                bus.shutdown()
