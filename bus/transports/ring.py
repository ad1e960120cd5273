"""The broker's shared ring: frames between local clients with no process between them.

A round trip through the broker is four wake-ups (sender to broker, broker to echo, and
back); on this project's 2-core VM a wake-up on the other CPU costs 20-30 µs, and the
round trip came out at 92-156 µs, over the transport issue's 100 µs. A client of this
machine (``-i loaderbus`` on the broker's Unix socket, Linux on x86-64) therefore gets a
ring of frames in memory shared with the broker and the other local clients
(docs/transports.md has the figures):

- One order for everyone: a writer takes the ring's mutex (robust and process-shared: a
  writer that dies holding it hands it on), puts its record in the next slot and moves
  the head on; every reader reads the slots in the order of the head. The broker passes
  the ring (a ``memfd``, never a file in a directory) to a client after its WELCOME over
  its Unix socket, so only those who may connect to the broker can map it.
- Two wake-ups a round trip at most: a reader may look for the next frame for a while
  (:meth:`Ring.spin`), then sets its flag and sleeps on the head's low word
  (``FUTEX_WAIT``); a writer wakes the sleepers (``FUTEX_WAKE``) when a flag is set.
  The flag before the sleep, and the futex's own look at the word, lose no wake-up.
- Nobody stalls anyone: a writer never waits for a reader. A reader further behind than
  :data:`SLOTS` frames loses the oldest (it sees it by the slots' sequence numbers and
  counts them), like a CAN controller whose receive buffer overflowed.
- Nothing read from the ring is trusted: a slot is read only when its sequence number is
  the one expected before and after the copy, its length is bounded by the slot, and
  the reader checks the record as the broker checks every frame.
- A writer stopped inside its write holds the lock: nobody waits for it for long
  (:data:`LOCK_TIMEOUT_S`; :meth:`Ring.publish` says False), and the broker then gives
  the ring up for every client (:mod:`bus.transports.broker`).
- Clients the ring cannot reach (across TLS, a broker started with ``--no-ring``, another
  platform) keep the socket: the broker writes their frames into the ring and sends
  them the ring's frames, in the ring's order, so they see the same one order.

x86-64 Linux with glibc only: its stores are seen in the order they were made (a reader
that sees the new head sees the slot written before it), and the futex call number is
fixed.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import mmap
import os
import platform
import struct
import sys
import time
from typing import Any

#: Frames the ring holds: a reader further behind than this loses the oldest.
SLOTS = 1 << 16
#: Bytes a slot takes: its header and one FRAME record (at most 81 bytes).
SLOT_SIZE = 128
#: Readers that can wait on the ring at once (one flag each; the broker's client bound).
WAITERS = 64
HEADER_SIZE = 256
SIZE = HEADER_SIZE + SLOTS * SLOT_SIZE
_HEAD = struct.Struct("<Q")  # at 0: frames published so far
_WORD = 8  # u32 at 8: the head's low 32 bits, the futex word
_BRIDGE = 12  # u8: the broker has clients on the socket (wake it through its eventfd)
_PENDING = 13  # u8: a wake-up of the broker is on its way (one per batch, not per frame)
_MUTEX = 64  # pthread_mutex_t (40 bytes on x86-64 glibc): robust, process-shared
WAITING = 128  # WAITERS bytes: reader i is (about to be) asleep on the futex word
_NOBODY = bytes(WAITERS)
_SLOT = struct.Struct("<QIH")  # sequence number (the head after it), writer, record length
_SLOT_DATA = 16
#: The longest record a slot holds.
MAX_RECORD = SLOT_SIZE - _SLOT_DATA
_RUN = struct.Struct(f"<QIH2x{MAX_RECORD}s")  # one slot, as a run of them is unpacked
_SEQ = struct.Struct("<Q")

#: Seconds a writer waits for the ring's lock before it gives up on that frame (the lock
#: is held for about a microsecond; only a holder stopped inside its write holds it long).
LOCK_TIMEOUT_S = 0.05

#: Whether this platform may use the ring (see the module docstring).
SUPPORTED = sys.platform == "linux" and platform.machine() == "x86_64"

_SYS_FUTEX = 202  # x86-64
_FUTEX_WAIT, _FUTEX_WAKE = 0, 1  # shared (not _PRIVATE): the word is in a shared mapping
_WAKE_ALL = 0x7FFFFFFF
_EOWNERDEAD = 130
_PTHREAD_PROCESS_SHARED = _PTHREAD_MUTEX_ROBUST = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Libc:
    """The C calls the ring makes (ctypes releases the GIL around each)."""

    def __init__(self) -> None:
        libc = ctypes.CDLL(None, use_errno=True)

        def fn(name: str) -> Any:
            f = getattr(libc, name)
            f.restype = ctypes.c_int
            return f

        self.syscall: Any = libc.syscall
        self.mutex_trylock = fn("pthread_mutex_trylock")
        self.mutex_timedlock = fn("pthread_mutex_timedlock")
        self.mutex_unlock = fn("pthread_mutex_unlock")
        self.mutex_consistent = fn("pthread_mutex_consistent")
        self.mutex_init = fn("pthread_mutex_init")
        self.mutexattr_init = fn("pthread_mutexattr_init")
        self.mutexattr_setpshared = fn("pthread_mutexattr_setpshared")
        self.mutexattr_setrobust = fn("pthread_mutexattr_setrobust")
        self.mutexattr_destroy = fn("pthread_mutexattr_destroy")


_libc = _Libc() if SUPPORTED else None


class RingError(OSError):
    """A ring that cannot be used (wrong size, a platform without it)."""


def _check(code: int, what: str) -> None:
    if code:
        raise RingError(code, f"{what}: {os.strerror(code)}")


class Ring:
    """One mapping of the ring. Takes over ``fd`` (the memfd) and ``wake_fd`` (the
    broker's eventfd): :meth:`close` closes them. ``waiter``: this reader's flag
    (0 to :data:`WAITERS` - 1, from the broker), or None for one that never waits."""

    def __init__(self, fd: int, wake_fd: int, waiter: int | None = None) -> None:
        if _libc is None:
            os.close(fd)
            os.close(wake_fd)
            raise RingError("the shared ring needs Linux on x86-64")
        try:
            if os.fstat(fd).st_size != SIZE:
                raise RingError(f"a ring of {os.fstat(fd).st_size} bytes, not {SIZE}")
            if waiter is not None and not 0 <= waiter < WAITERS:
                raise RingError(f"waiter {waiter} is not one of 0-{WAITERS - 1}")
            self._map = mmap.mmap(fd, SIZE)
        except BaseException:
            os.close(fd)
            os.close(wake_fd)
            raise
        self.fd, self.wake_fd = fd, wake_fd
        self._waiting = None if waiter is None else WAITING + waiter
        self._word = ctypes.c_uint32.from_buffer(self._map, _WORD)
        self._futex = ctypes.c_void_p(ctypes.addressof(self._word))
        self._mutex_view = (ctypes.c_char * 40).from_buffer(self._map, _MUTEX)
        self._mutex = ctypes.c_void_p(ctypes.addressof(self._mutex_view))
        self._timeout = _Timespec()
        self._deadline = _Timespec()  # CLOCK_REALTIME, for the lock

    @classmethod
    def create(cls) -> Ring:
        """A new, empty ring (the broker's): its mutex robust (a writer that dies holding
        it hands it on) and shared between processes."""
        assert _libc is not None or not SUPPORTED
        fd = os.memfd_create("loaderbus-ring", os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, SIZE)
            wake = os.eventfd(0, os.EFD_CLOEXEC | os.EFD_NONBLOCK)
        except BaseException:
            os.close(fd)
            raise
        ring = cls(fd, wake)
        assert _libc is not None
        attr = ctypes.create_string_buffer(64)  # pthread_mutexattr_t is 4 bytes here
        _check(_libc.mutexattr_init(attr), "pthread_mutexattr_init")
        try:
            _check(_libc.mutexattr_setpshared(attr, _PTHREAD_PROCESS_SHARED), "setpshared")
            _check(_libc.mutexattr_setrobust(attr, _PTHREAD_MUTEX_ROBUST), "setrobust")
            _check(_libc.mutex_init(ring._mutex, attr), "pthread_mutex_init")
        finally:
            _libc.mutexattr_destroy(attr)
        return ring

    # ------------------------------------------------------------------ writing
    def publish(
        self, record: bytes | bytearray | memoryview, writer: int, timeout_s: float = LOCK_TIMEOUT_S
    ) -> bool:
        """Put one record (at most :data:`MAX_RECORD` bytes) in the next slot, in the one
        order, and wake the readers that sleep (and the broker, while it has clients on
        the socket). False, and nothing written, when the ring's lock could not be had
        within ``timeout_s``: its holder is stopped inside its write (a writer that
        died hands it on), and a writer must never hang for it."""
        n = len(record)
        if n > MAX_RECORD:
            raise ValueError(f"a record of {n} bytes does not fit a slot")
        m = self._map
        libc = _libc
        assert libc is not None
        code = libc.mutex_trylock(self._mutex)  # the common case: free at once
        if code == errno.EBUSY:
            until = time.time() + timeout_s
            deadline = self._deadline
            deadline.tv_sec = int(until)
            deadline.tv_nsec = int((until - deadline.tv_sec) * 1e9)
            code = libc.mutex_timedlock(self._mutex, ctypes.byref(deadline))
        if code == _EOWNERDEAD:  # its holder died: the slot it wrote has no head yet
            libc.mutex_consistent(self._mutex)
        elif code == errno.ETIMEDOUT:
            return False
        elif code:
            raise RingError(code, f"the ring's lock: {os.strerror(code)}")
        try:
            head = _HEAD.unpack_from(m, 0)[0]
            at = HEADER_SIZE + (head % SLOTS) * SLOT_SIZE
            _SLOT.pack_into(m, at, 0, writer & 0xFFFFFFFF, n)  # 0: being written
            m[at + _SLOT_DATA : at + _SLOT_DATA + n] = record
            _SEQ.pack_into(m, at, head + 1)
            _HEAD.pack_into(m, 0, head + 1)
            self._word.value = (head + 1) & 0xFFFFFFFF
        finally:
            libc.mutex_unlock(self._mutex)  # a full barrier: the head before the flags
        if m[WAITING : WAITING + WAITERS] != _NOBODY:
            libc.syscall(_SYS_FUTEX, self._futex, _FUTEX_WAKE, _WAKE_ALL, None, None, 0)
        if m[_BRIDGE] and not m[_PENDING]:
            m[_PENDING] = 1
            with contextlib.suppress(BlockingIOError):  # full: the broker is awake anyway
                os.eventfd_write(self.wake_fd, 1)
        return True

    # ------------------------------------------------------------------ reading
    def head(self) -> int:
        """Frames published so far (a reader starting now starts here)."""
        return int(_HEAD.unpack_from(self._map, 0)[0])

    def take(self, cursor: int, limit: int = 4096) -> tuple[list[tuple[int, bytes]], int, int]:
        """``(records, cursor, lost)``: up to ``limit`` ``(writer, record)`` from
        ``cursor`` (frames read so far), the new cursor, and how many frames were
        overwritten before they could be read (or found damaged).

        The slots are copied a run at a time and unpacked in one call; a frame counts
        only if its slot holds the sequence number expected and no writer can have
        reached its slot while it was copied (judged from the head after the copy)."""
        m = self._map
        head = _HEAD.unpack_from(m, 0)[0]
        lost = 0
        if head - cursor > SLOTS:  # lapped (or a head no writer could have made)
            lost, cursor = head - SLOTS - cursor, head - SLOTS
        out: list[tuple[int, bytes]] = []
        while cursor < head and len(out) < limit:
            first = cursor % SLOTS
            count = min(head - cursor, SLOTS - first, limit - len(out))
            at = HEADER_SIZE + first * SLOT_SIZE
            run = m[at : at + count * SLOT_SIZE]
            # frames numbered up to this were overwritten while the run was copied; a
            # writer may be writing over the next one now (it zeroes the number first)
            gone = _HEAD.unpack_from(m, 0)[0] - SLOTS
            expected = cursor + 1
            odd = None
            for seq, writer, n, body in _RUN.iter_unpack(run):
                if seq != expected:
                    odd = seq
                    break
                if expected <= gone or (expected == gone + 1 and self._touched(expected)):
                    lost += 1
                else:
                    out.append((writer, body[:n]))  # at most a slot's length
                expected += 1
            cursor = expected - 1
            if odd is not None:
                # a writer lapped this reader since it read the head (or, as no writer
                # makes one, a number below: a damaged slot); either way it is gone
                head = _HEAD.unpack_from(m, 0)[0]
                skip = max(1, head - SLOTS - cursor) if odd > cursor + 1 else 1
                lost, cursor = lost + skip, cursor + skip
        return out, cursor, lost

    def _touched(self, number: int) -> bool:
        """Whether frame ``number``'s slot no longer holds it (a writer began on it)."""
        at = HEADER_SIZE + ((number - 1) % SLOTS) * SLOT_SIZE
        return bool(_SEQ.unpack_from(self._map, at)[0] != number)

    def spin(self, cursor: int, spin_s: float) -> bool:
        """Look for a frame past ``cursor`` for up to ``spin_s`` s without sleeping;
        whether one came. A reader whose peer answers within that time is not put to
        sleep and woken again (on a VM a wake-up on an idle CPU costs tens of µs). It
        keeps its CPU meanwhile (a ``sched_yield`` between looks handed it to any busy
        process for a whole time slice: 3-4 ms round trips beside two CPU hogs); when
        to spin is the caller's choice (:class:`bus.transports.lbus.LoaderbusBus`)."""
        m, head, clock = self._map, _HEAD.unpack_from, time.perf_counter
        until = clock() + spin_s
        while clock() < until:
            if head(m, 0)[0] != cursor:
                return True
        return head(m, 0)[0] != cursor

    def wait(self, cursor: int, timeout_s: float) -> None:
        """Sleep until a frame past ``cursor`` is published or ``timeout_s`` passes (at
        once if one already is). Needs a ``waiter`` flag: without one, it only spins."""
        if timeout_s <= 0.0:
            return
        if self._waiting is None:
            self.spin(cursor, timeout_s)
            return
        libc = _libc
        assert libc is not None
        t = self._timeout
        t.tv_sec = int(timeout_s)
        t.tv_nsec = int((timeout_s - t.tv_sec) * 1e9)
        m = self._map
        m[self._waiting] = 1  # seen by a writer after its head, or we see its head
        try:
            if _HEAD.unpack_from(m, 0)[0] != cursor:
                return
            expected = ctypes.c_uint32(cursor & 0xFFFFFFFF)
            r = libc.syscall(
                _SYS_FUTEX, self._futex, _FUTEX_WAIT, expected, ctypes.byref(t), None, 0
            )
            if r != 0 and ctypes.get_errno() not in (errno.EAGAIN, errno.ETIMEDOUT, errno.EINTR):
                raise OSError(ctypes.get_errno(), "futex wait on the ring failed")
        finally:
            m[self._waiting] = 0

    # ------------------------------------------------------------------ the broker's
    @property
    def bridge(self) -> bool:
        """Whether writers wake the broker (set while it has clients on the socket)."""
        return bool(self._map[_BRIDGE])

    @bridge.setter
    def bridge(self, on: bool) -> None:
        self._map[_BRIDGE] = int(on)

    def woken(self) -> None:
        """The broker took its wake-up: the next frame sends another."""
        self._map[_PENDING] = 0

    def close(self) -> None:
        if self._map.closed:
            return
        del self._word, self._mutex_view  # the ctypes views pin the mapping
        self._map.close()
        os.close(self.fd)
        os.close(self.wake_fd)
