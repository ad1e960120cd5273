"""The loaderbus bus's wire format: length-prefixed records over a stream socket.

Every record is a little-endian ``u16`` length (of what follows), a ``u8`` kind and a
body. Nothing is ever allocated from a length before it is checked against
:data:`MAX_RECORD` (the longest record there is: a CAN FD frame), and a frame record is
checked by :func:`record_problem` (the rules of :mod:`bus.frames`) before it is taken::

    FRAME    u32 arbitration id | u8 flags | u8 dlc | f64 timestamp | data (0-64 bytes)
    HELLO    u8 version | utf-8 name of the client (for the broker's log)   client -> broker
    WELCOME  u8 version | u32 client number                                broker -> client
    TOKEN    utf-8 shared secret (first record on a network listener)       client -> broker
    RING     empty: a request for the shared ring                           client -> broker
             u8 version: the ring, its memfd and eventfd attached (SCM_RIGHTS),
             or empty: refused (the client keeps the socket)                broker -> client

Flags: 0x01 extended id, 0x02 remote frame, 0x04 error frame, 0x08 FD, 0x10 bit rate
switch, 0x20 error state indicator.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can

from bus.frames import (
    CLASSIC_MAX_DATA,
    EXTENDED_ID_LIMIT,
    FD_LENGTHS,
    STANDARD_ID_LIMIT,
    fields_problem,
)

VERSION = 1

FRAME, HELLO, WELCOME, TOKEN, RING = 1, 2, 3, 4, 5
KINDS = frozenset((FRAME, HELLO, WELCOME, TOKEN, RING))

_HEAD = struct.Struct("<HB")  # length (of kind + body), kind
_FRAME = struct.Struct("<IBBd")  # id, flags, dlc, timestamp
_NUMBER = struct.Struct("<I")
HEAD_SIZE = _HEAD.size
FRAME_HEAD = _FRAME.size
#: The longest record body there is (an FD frame), and the longest record length.
MAX_BODY = FRAME_HEAD + 64
MAX_RECORD = 1 + 256  # a HELLO may carry a name of up to 255 bytes

_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20


def _flag_tuple(flags: int) -> tuple[bool, bool, bool, bool, bool, bool]:
    return tuple(bool(flags & bit) for bit in (_EXT, _RTR, _ERR, _FD, _BRS, _ESI))  # type: ignore[return-value]


def _shapes() -> frozenset[tuple[int, int, int]]:
    """Every (flags, dlc, data length) a well-formed frame record can have: the rules of
    :func:`bus.frames.fields_problem`, evaluated once for each candidate (a data length
    an FD frame can have; a dlc equal to it or, for a remote frame, up to 8), so that a
    record is checked by one set lookup, a fifth of the time a message check takes."""
    global _SHAPES
    if _SHAPES is None:
        _SHAPES = frozenset(
            (flags, dlc, n)
            for flags in range(64)
            for n in sorted(FD_LENGTHS)
            for dlc in {n, *range(CLASSIC_MAX_DATA + 1)}
            if fields_problem(0, _flag_tuple(flags), dlc, bytes(n), 0.0) is None
        )
    return _SHAPES


_SHAPES: frozenset[tuple[int, int, int]] | None = None  # built at the first record


class ProtocolError(ValueError):
    """A peer sent something that is not a record of this format (the connection ends)."""


def encode_frame(msg: can.Message) -> bytes:
    """A FRAME record of ``msg`` (check it with :func:`bus.frames.frame_problem` first)."""
    flags = (
        (_EXT if msg.is_extended_id else 0)
        | (_RTR if msg.is_remote_frame else 0)
        | (_ERR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )
    data = bytes(msg.data)
    body = _FRAME.pack(msg.arbitration_id, flags, msg.dlc, msg.timestamp) + data
    return _HEAD.pack(len(body) + 1, FRAME) + body


def encode(kind: int, body: bytes) -> bytes:
    if len(body) + 1 > MAX_RECORD:
        raise ValueError(f"record of {len(body)} bytes is too long")
    return _HEAD.pack(len(body) + 1, kind) + body


def hello(name: str) -> bytes:
    return encode(HELLO, bytes([VERSION]) + name.encode("utf-8", "replace")[:255])


def welcome(number: int) -> bytes:
    return encode(WELCOME, bytes([VERSION]) + struct.pack("<I", number & 0xFFFFFFFF))


def client_number(buf: bytes | bytearray, start: int) -> int:
    """The client number of the WELCOME record at ``buf[start:]``."""
    return int(_NUMBER.unpack_from(buf, start + HEAD_SIZE + 1)[0])


def frame_record_problem(record: bytes) -> str | None:
    """Why ``record`` is not exactly one FRAME record of a frame a bus could carry, or
    None (what the shared ring's readers check of every slot)."""
    if len(record) < HEAD_SIZE + FRAME_HEAD:
        return f"a record of {len(record)} bytes"
    length, kind = _HEAD.unpack_from(record)
    if kind != FRAME or length + 2 != len(record) or len(record) > HEAD_SIZE + MAX_BODY:
        return f"a record of kind {kind} and length {length} in {len(record)} bytes"
    return record_problem(record, 0, len(record))


def split(buf: bytes | bytearray, size: int | None = None) -> Iterator[tuple[int, int, int]]:
    """Complete records at the front of ``buf`` (of its first ``size`` bytes):
    ``(kind, start, end)`` of each record (start: its first byte; end: one past it). The
    caller deletes what it used. Raises :class:`ProtocolError` for a length or kind no
    record can have."""
    pos, n = 0, len(buf) if size is None else size
    while n - pos >= HEAD_SIZE:
        length, kind = _HEAD.unpack_from(buf, pos)
        if not 1 <= length <= MAX_RECORD or kind not in KINDS:
            raise ProtocolError(f"record of length {length} and kind {kind}")
        if kind == FRAME and not FRAME_HEAD + 1 <= length <= MAX_BODY + 1:
            raise ProtocolError(f"frame record of length {length}")
        end = pos + 2 + length
        if end > n:
            return
        yield kind, pos, end
        pos = end


def record_problem(buf: bytes | bytearray, start: int, end: int) -> str | None:
    """Why the FRAME record ``buf[start:end]`` holds no frame a bus could carry, or None:
    :func:`bus.frames.fields_problem`'s verdict, the common (good) case without
    building a message."""
    arb, flags, dlc, ts = _FRAME.unpack_from(buf, start + HEAD_SIZE)
    n = end - start - HEAD_SIZE - FRAME_HEAD
    limit = EXTENDED_ID_LIMIT if flags & _EXT else STANDARD_ID_LIMIT
    # ts - ts is 0.0 for every finite timestamp, NaN for NaN and the infinities
    if (flags, dlc, n) in (_SHAPES or _shapes()) and arb < limit and ts - ts == 0.0:
        return None
    if flags >= 64:
        return f"unknown flags {flags:#x}"
    data = bytes(buf[start + HEAD_SIZE + FRAME_HEAD : end])
    return fields_problem(arb, _flag_tuple(flags), dlc, data, ts) or "malformed frame"


def decode_frame(
    buf: bytes | bytearray,
    start: int,
    end: int,
    *,
    timestamp: float | None = None,
    channel: str | None = None,
) -> can.Message:
    """The frame of a FRAME record ``buf[start:end]`` (unchecked: see :func:`record_problem`),
    stamped with the record's timestamp or ``timestamp``, received on ``channel``."""
    arb, flags, dlc, ts = _FRAME.unpack_from(buf, start + HEAD_SIZE)
    return can.Message(
        timestamp=ts if timestamp is None else timestamp,
        arbitration_id=arb,
        is_extended_id=bool(flags & _EXT),
        is_remote_frame=bool(flags & _RTR),
        is_error_frame=bool(flags & _ERR),
        is_fd=bool(flags & _FD),
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=dlc,
        data=buf[start + HEAD_SIZE + FRAME_HEAD : end],
        channel=channel,
        check=False,
    )
