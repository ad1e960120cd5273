"""What makes a CAN frame well-formed, decided in one place.

Every component that accepts frames from outside the process (the hub, transports,
readers of files) asks :func:`frame_problem` before it passes a frame on. A frame that
a real CAN controller could not have put on the wire is refused:

=================  ======================================================
id                 an ``int``, below 2**29 (extended) or 2**11 (standard)
data               ``bytes``-like, at most 8 bytes (64 with CAN FD, and then
                   one of the FD lengths 0-8, 12, 16, 20, 24, 32, 48, 64)
dlc                equal to the data length (remote frames: at most 8, no data)
flags              no error frames; BRS/ESI only on FD frames; FD frames
                   are never remote frames
timestamp          finite
=================  ======================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import can

#: Largest identifier + 1, by frame format.
EXTENDED_ID_LIMIT = 1 << 29
STANDARD_ID_LIMIT = 1 << 11
#: Data lengths a CAN FD frame can have.
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Most data bytes of a classic / FD frame.
CLASSIC_MAX_DATA = 8
FD_MAX_DATA = 64


def frame_problem(msg: Any) -> str | None:
    """Why ``msg`` (a :class:`can.Message`) is not a frame a CAN bus can carry, or None.

    The reason is one short phrase for logs and counters (``"id 0x100000000 out of
    range"``). Never raises, whatever ``msg`` holds.
    """
    try:
        return _id_problem(msg) or _payload_problem(msg) or _timestamp_problem(msg)
    except Exception as exc:  # a malformed object: refuse it, never crash the caller
        return f"malformed frame ({type(exc).__name__})"


@dataclass(slots=True)
class _Fields:
    """The attributes :func:`frame_problem` reads, for callers that hold plain fields."""

    arbitration_id: int
    is_extended_id: bool
    is_remote_frame: bool
    is_error_frame: bool
    is_fd: bool
    bitrate_switch: bool
    error_state_indicator: bool
    dlc: int
    data: bytes | memoryview
    timestamp: float


def fields_problem(
    arbitration_id: int,
    flags: tuple[bool, bool, bool, bool, bool, bool],
    dlc: int,
    data: bytes | memoryview,
    timestamp: float,
) -> str | None:
    """:func:`frame_problem` for a frame held as fields (``flags``: extended, remote,
    error, FD, bit rate switch, error state indicator), without making a message."""
    return frame_problem(_Fields(arbitration_id, *flags, dlc, data, timestamp))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _id_problem(msg: Any) -> str | None:
    arb = msg.arbitration_id
    if not _is_int(arb):
        return f"id of type {type(arb).__name__}"
    limit = EXTENDED_ID_LIMIT if msg.is_extended_id else STANDARD_ID_LIMIT
    if not 0 <= arb < limit:
        kind = "extended" if msg.is_extended_id else "standard"
        return f"{kind} id {arb:#x} out of range"
    if msg.is_error_frame:
        return "error frame"
    return None


def _payload_problem(msg: Any) -> str | None:
    data, dlc = msg.data, msg.dlc
    if not isinstance(data, bytes | bytearray | memoryview):
        return f"data of type {type(data).__name__}"
    if not _is_int(dlc):
        return f"dlc of type {type(dlc).__name__}"
    n = len(data)
    if msg.is_fd:
        if msg.is_remote_frame:
            return "remote frame flagged FD"
        if n not in FD_LENGTHS:
            return f"FD data length {n}"
    elif msg.bitrate_switch or msg.error_state_indicator:
        return "BRS/ESI flag on a classic frame"
    elif n > CLASSIC_MAX_DATA:
        return f"data length {n} > {CLASSIC_MAX_DATA}"
    if not msg.is_remote_frame:
        return None if dlc == n else f"dlc {dlc} != data length {n}"
    if n:
        return "remote frame with data"
    return None if 0 <= dlc <= CLASSIC_MAX_DATA else f"dlc {dlc} out of range"


def _timestamp_problem(msg: Any) -> str | None:
    ts = msg.timestamp
    if isinstance(ts, bool) or not isinstance(ts, int | float) or not math.isfinite(ts):
        return "timestamp not a finite number"
    return None


def copy_frame(msg: Any, data: bytes | bytearray | None = None, **changes: Any) -> can.Message:
    """A new ``can.Message`` with every CAN field of ``msg`` (a frame or a log's record),
    ``data`` instead of its payload (dlc following), and ``changes`` (timestamp, channel,
    is_rx, ...); unchecked, like a frame off the wire."""
    payload = bytes(msg.data) if data is None else bytes(data)
    fields: dict[str, Any] = {
        "timestamp": getattr(msg, "timestamp", 0.0),
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id,
        "is_remote_frame": getattr(msg, "is_remote_frame", False),
        "is_error_frame": getattr(msg, "is_error_frame", False),
        "is_fd": getattr(msg, "is_fd", False),
        "bitrate_switch": getattr(msg, "bitrate_switch", False),
        "error_state_indicator": getattr(msg, "error_state_indicator", False),
        "dlc": msg.dlc if data is None else len(payload),
        "data": payload,
        "channel": getattr(msg, "channel", None),
        "is_rx": getattr(msg, "is_rx", True),
    }
    fields.update(changes)
    return can.Message(check=False, **fields)
