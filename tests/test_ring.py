"""The broker's shared ring (bus.transports.ring): one order for every writer, in several
processes and threads; a reader that falls behind loses the oldest frames and counts
them; a damaged slot is skipped, never trusted; a reader waits for the next frame."""

from __future__ import annotations

import mmap
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
from helpers.processes import python_env, wait_until

from bus.transports import ring as shared

pytestmark = pytest.mark.skipif(not shared.SUPPORTED, reason="the ring needs Linux on x86-64")

ROUNDS = 12_000  # five writers: 60 000 frames, within the ring

WRITER = r"""
import os, struct, sys
from bus.transports.ring import Ring
fd, wake, me, n = (int(a) for a in sys.argv[1:])
ring = Ring(fd, wake)
print("ready", flush=True)
sys.stdin.readline()  # all start at once
for i in range(n):
    ring.publish(struct.pack("<II", me, i), me)
ring.close()
"""


@pytest.fixture
def ring() -> Iterator[shared.Ring]:
    r = shared.Ring.create()
    try:
        yield r
    finally:
        r.close()


def everything(ring: shared.Ring, cursor: int = 0) -> tuple[list[tuple[int, bytes]], int]:
    out: list[tuple[int, bytes]] = []
    lost = 0
    while True:
        records, cursor, n = ring.take(cursor)
        lost += n
        if not records:
            return out, lost
        out += records


def test_writers_in_several_processes_and_threads_share_one_order(ring: shared.Ring) -> None:
    """Three processes and two threads of this one (each thread through its own mapping)
    write at once; no slot is taken twice, none is lost, each writer's frames keep their
    order."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, str(ring.fd), str(ring.wake_fd), str(me), str(ROUNDS)],
            pass_fds=(ring.fd, ring.wake_fd),
            env=python_env(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for me in (1, 2, 3)
    ]
    mine = [shared.Ring(os.dup(ring.fd), os.dup(ring.wake_fd)) for _ in (4, 5)]
    go = threading.Event()

    def write(r: shared.Ring, me: int) -> None:
        go.wait(60)
        for i in range(ROUNDS):
            r.publish(struct.pack("<II", me, i), me)

    threads = [
        threading.Thread(target=write, args=(r, me)) for r, me in zip(mine, (4, 5), strict=True)
    ]
    interval = sys.getswitchinterval()
    try:
        for p in procs:
            assert p.stdout is not None and p.stdout.readline() == "ready\n"
        for t in threads:
            t.start()
        sys.setswitchinterval(1e-6)  # the threads change places as often as they can
        for p in procs:
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        go.set()
        for t in threads:
            t.join(120)
        for p in procs:
            assert p.wait(120) == 0
    finally:
        sys.setswitchinterval(interval)
        go.set()
        for p in procs:
            p.kill()
            p.wait()
        for r in mine:
            r.close()
    records, lost = everything(ring)
    assert lost == 0 and ring.head() == 5 * ROUNDS == len(records)
    by_writer: dict[int, list[int]] = {}
    for writer, record in records:
        me, i = struct.unpack("<II", record)
        assert me == writer
        by_writer.setdefault(me, []).append(i)
    assert by_writer == {me: list(range(ROUNDS)) for me in (1, 2, 3, 4, 5)}


def test_a_reader_further_behind_than_the_ring_loses_the_oldest(ring: shared.Ring) -> None:
    extra = 10
    for i in range(shared.SLOTS + extra):
        ring.publish(struct.pack("<I", i), 1)
    records, lost = everything(ring)
    assert lost == extra
    assert [struct.unpack("<I", r)[0] for _, r in records] == list(
        range(extra, shared.SLOTS + extra)
    )


def test_a_damaged_slot_is_skipped_and_its_length_never_trusted(ring: shared.Ring) -> None:
    for i in range(3):
        ring.publish(struct.pack("<I", i), 1)
    raw = mmap.mmap(ring.fd, shared.SIZE)
    try:
        slot = shared.HEADER_SIZE + 1 * shared.SLOT_SIZE  # the second frame's slot
        struct.pack_into("<Q", raw, slot, 999)  # a sequence number no writer made
        third = shared.HEADER_SIZE + 2 * shared.SLOT_SIZE
        struct.pack_into("<H", raw, third + 12, 65535)  # a length no slot holds
    finally:
        raw.close()
    records, lost = everything(ring)
    assert lost == 1
    assert records[0] == (1, struct.pack("<I", 0))
    assert len(records[1][1]) == shared.MAX_RECORD  # at most one slot's worth, not 65535


def test_a_record_longer_than_a_slot_is_refused(ring: shared.Ring) -> None:
    with pytest.raises(ValueError, match="does not fit"):
        ring.publish(bytes(shared.MAX_RECORD + 1), 1)
    assert ring.head() == 0


def test_a_reader_sleeps_until_the_next_frame_and_no_longer(ring: shared.Ring) -> None:
    reader = shared.Ring(os.dup(ring.fd), os.dup(ring.wake_fd), waiter=3)
    try:
        t0 = time.monotonic()
        reader.wait(0, 0.05)
        assert time.monotonic() - t0 >= 0.04  # nothing came: it slept its timeout
        asleep, woke = threading.Event(), threading.Event()

        def waiter() -> None:
            asleep.set()
            reader.wait(0, 30.0)
            woke.set()

        t = threading.Thread(target=waiter)
        t.start()
        try:
            assert asleep.wait(10.0)
            flag = shared.WAITING + 3
            raw = mmap.mmap(ring.fd, shared.SIZE)
            try:  # it says it sleeps (so that writers wake it), then sleeps
                wait_until(lambda: raw[flag] == 1, 10.0, "the reader's flag", poll=0.001)
            finally:
                raw.close()
            ring.publish(b"x", 1)
            assert woke.wait(10.0)  # woken by the frame, long before its 30 s
        finally:
            t.join(30)
        t0 = time.monotonic()
        reader.wait(0, 30.0)  # a frame past the cursor already: at once
        assert time.monotonic() - t0 < 5.0
    finally:
        reader.close()


def test_a_writer_that_dies_holding_the_lock_stops_nobody(ring: shared.Ring) -> None:
    """The ring's mutex is robust: a writer killed inside its few microseconds under the
    lock (here: one that exits holding it) hands it to the next writer."""
    code = (
        "import os, sys\n"
        "from bus.transports import ring\n"
        "r = ring.Ring(int(sys.argv[1]), int(sys.argv[2]))\n"
        "import ctypes\n"
        "assert ctypes.CDLL(None).pthread_mutex_lock(r._mutex) == 0\n"
        "os._exit(0)\n"
    )
    subprocess.run(
        [sys.executable, "-c", code, str(ring.fd), str(ring.wake_fd)],
        pass_fds=(ring.fd, ring.wake_fd),
        env=python_env(),
        check=True,
        timeout=60,
    )
    done = threading.Event()

    def publish() -> None:
        ring.publish(b"after", 2)
        done.set()

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    assert done.wait(10.0), "the lock of a dead writer was never handed on"
    records, lost = everything(ring)
    assert records == [(2, b"after")] and lost == 0


def test_a_ring_of_another_size_is_refused() -> None:
    fd = os.memfd_create("not-a-ring")
    os.ftruncate(fd, 4096)
    with pytest.raises(shared.RingError, match="4096 bytes"):
        shared.Ring(fd, os.eventfd(0))
    with pytest.raises(OSError):
        os.fstat(fd)  # taken over: closed with the refusal


def test_a_slot_a_writer_has_begun_on_is_not_read(ring: shared.Ring) -> None:
    """A reader a whole ring behind, whose oldest slot a writer has just begun to write
    over (it zeroes the slot's number first, and moves the head only when done), counts
    that frame as lost instead of reading half of it."""
    for i in range(shared.SLOTS):
        ring.publish(struct.pack("<I", i), 1)
    raw = mmap.mmap(ring.fd, shared.SIZE)
    try:
        struct.pack_into("<Q", raw, shared.HEADER_SIZE, 0)  # frame 1's slot, being written
        raw[shared.HEADER_SIZE + 16 : shared.HEADER_SIZE + 20] = b"half"
    finally:
        raw.close()
    records, cursor, lost = ring.take(0, 10)
    assert lost == 1 and cursor == 11
    assert [struct.unpack("<I", r)[0] for _, r in records] == list(range(1, 11))


def test_a_writer_stopped_holding_the_lock_makes_no_other_writer_hang(ring: shared.Ring) -> None:
    """A writer stopped inside its write (SIGSTOP) holds the lock until it runs again; the
    others give up on their frame after LOCK_TIMEOUT_S instead of hanging, and write
    again once it has let go."""
    code = (
        "import ctypes, os, signal, sys\n"
        "from bus.transports import ring\n"
        "r = ring.Ring(int(sys.argv[1]), int(sys.argv[2]))\n"
        "assert ctypes.CDLL(None).pthread_mutex_lock(r._mutex) == 0\n"
        "print('holding', flush=True)\n"
        "os.kill(os.getpid(), signal.SIGSTOP)\n"
        "ctypes.CDLL(None).pthread_mutex_unlock(r._mutex)\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(ring.fd), str(ring.wake_fd)],
        pass_fds=(ring.fd, ring.wake_fd),
        env=python_env(),
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "holding\n"
        t0 = time.monotonic()
        assert not ring.publish(b"while stopped", 2)  # given up, not hung
        assert time.monotonic() - t0 < 5.0
        assert ring.head() == 0
        os.kill(holder.pid, signal.SIGCONT)
        assert holder.wait(60) == 0
        assert ring.publish(b"after", 2)
        records, _lost = everything(ring)
        assert records == [(2, b"after")]
    finally:
        if holder.poll() is None:
            os.kill(holder.pid, signal.SIGCONT)
            holder.kill()
            holder.wait()
