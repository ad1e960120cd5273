"""The loaderbus bus's wire format: length-prefixed records over a stream socket.

Every record is a little-endian ``u16`` length (of what follows), a ``u8`` kind and a
body. Nothing is ever allocated from a length before it is checked against
:data:`MAX_RECORD` (the longest record there is: a CAN FD frame), and a frame record is
checked by :func:`bus.frames.frame_problem` rules before it is taken::

    FRAME    u32 arbitration id | u8 flags | u8 dlc | f64 timestamp | data (0-64 bytes)
    HELLO    u8 version | utf-8 name of the client (for the broker's log)   client -> broker
    WELCOME  u8 version | u32 client number                                broker -> client
    TOKEN    utf-8 shared secret (first record on a network listener)       client -> broker

Flags: 0x01 extended id, 0x02 remote frame, 0x04 error frame, 0x08 FD, 0x10 bit rate
switch, 0x20 error state indicator.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

import can

from bus.frames import frame_problem

VERSION = 1

FRAME, HELLO, WELCOME, TOKEN = 1, 2, 3, 4
KINDS = frozenset((FRAME, HELLO, WELCOME, TOKEN))

_HEAD = struct.Struct("<HB")  # length (of kind + body), kind
_FRAME = struct.Struct("<IBBd")  # id, flags, dlc, timestamp
HEAD_SIZE = _HEAD.size
FRAME_HEAD = _FRAME.size
#: The longest record body there is (an FD frame), and the longest record length.
MAX_BODY = FRAME_HEAD + 64
MAX_RECORD = 1 + 256  # a HELLO may carry a name of up to 255 bytes

_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20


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


def split(buf: bytearray) -> Iterator[tuple[int, int, int]]:
    """Complete records at the front of ``buf``: ``(kind, start, end)`` of each record
    (start: its first byte; end: one past it). The caller deletes what it used.
    Raises :class:`ProtocolError` for a length or kind no record can have."""
    pos, n = 0, len(buf)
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


def decode_frame(buf: bytes | bytearray, start: int, end: int) -> can.Message:
    """The frame of a FRAME record ``buf[start:end]`` (unchecked: see :func:`checked`)."""
    arb, flags, dlc, ts = _FRAME.unpack_from(buf, start + HEAD_SIZE)
    return can.Message(
        timestamp=ts,
        arbitration_id=arb,
        is_extended_id=bool(flags & _EXT),
        is_remote_frame=bool(flags & _RTR),
        is_error_frame=bool(flags & _ERR),
        is_fd=bool(flags & _FD),
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=dlc,
        data=bytes(buf[start + HEAD_SIZE + FRAME_HEAD : end]),
        check=False,
    )


def checked(buf: bytes | bytearray, start: int, end: int) -> tuple[can.Message, str | None]:
    """The frame of a FRAME record and why a bus could not carry it (None: it can)."""
    msg = decode_frame(buf, start, end)
    return msg, frame_problem(msg)
