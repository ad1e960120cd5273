"""What a loaderbus MCAP file contains: topics, JSON schemas, record names, frame encoding.

Layout of a log (all channels ``json`` encoded, all schemas ``jsonschema``)::

    /can/raw             every frame seen on the bus, valid or not (schema CanFrame)
    /can/<MESSAGE_NAME>  one channel per DBC message: the decoded signals of every
                         frame the codec accepted, physical values, enums as raw ints
    attachment  bus.dbc      the DBC text the log was written with (decodes the log)
    attachment  config.json  the run configuration (plant, operator, workplace, ...)
    metadata    loaderbus    format version, DBC digest, attachment names

Log time and publish time of every record are the frame's timestamp in nanoseconds.
The schemas are derived from the DBC (names, units, ranges, comments, value tables):
nothing here is a second table of ids or scalings.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import math
from collections.abc import Sequence
from typing import Any

import can
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal

from bus.codec import SignalCodec  # the codec holds the bit layout, in one place

#: Topic of the raw frame channel.
RAW_TOPIC = "/can/raw"
#: Schema name of the raw frame channel.
RAW_SCHEMA_NAME = "loaderbus.CanFrame"
#: Prefix of the decoded per-message channels.
MESSAGE_TOPIC_PREFIX = "/can/"
#: Attachment holding the DBC text.
DBC_ATTACHMENT = "bus.dbc"
DBC_MEDIA_TYPE = "text/x-dbc"
#: Attachment holding the run configuration (JSON).
CONFIG_ATTACHMENT = "config.json"
CONFIG_MEDIA_TYPE = "application/json"
#: Metadata record describing the file.
METADATA_NAME = "loaderbus"
#: Metadata records of events on the bus link (``{"event": "lost" | "restored",
#: "t_wall_s": "...", "detail": "..."}``): written by the logger as they happen.
EVENT_METADATA = "loaderbus.event"
#: Version of this layout, stored in the metadata record.
FORMAT = "loaderbus-can/1"
#: MCAP header profile (empty: no ROS profile) and library string.
PROFILE = ""
LIBRARY = "loaderbus.mcaplog"


def message_topic(name: str) -> str:
    """Topic of the decoded channel of DBC message ``name``."""
    return MESSAGE_TOPIC_PREFIX + name


def topic_message(topic: str) -> str | None:
    """DBC message name of a decoded topic, None for the raw channel or foreign topics."""
    if topic == RAW_TOPIC or not topic.startswith(MESSAGE_TOPIC_PREFIX):
        return None
    return topic[len(MESSAGE_TOPIC_PREFIX) :]


def digest(text: str) -> str:
    """SHA-256 (hex) of a stored text's UTF-8 bytes: what a reader checks it against."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def dbc_digest(dbc_text: str) -> str:
    """SHA-256 of the DBC text (hex), stored in the metadata to tell contracts apart."""
    return hashlib.sha256(dbc_text.encode("utf-8")).hexdigest()


def raw_frame_schema() -> dict[str, Any]:
    """JSON schema of one raw CAN frame (field names as python-can's ``can.Message``)."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": RAW_SCHEMA_NAME,
        "description": "One CAN frame as seen on the bus, valid or not.",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "number",
                "description": "Frame timestamp from the bus interface [s]",
                "unit": "s",
            },
            "arbitration_id": {
                "type": "integer",
                "description": "Identifier (29 bit when is_extended_id, else 11 bit)",
                "minimum": 0,
                "maximum": 0x1FFFFFFF,
            },
            "is_extended_id": {"type": "boolean", "description": "29-bit identifier"},
            "dlc": {"type": "integer", "description": "Data length code", "minimum": 0},
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Payload bytes",
            },
            "direction": {
                "type": "string",
                "enum": ["rx", "tx"],
                "description": "Received by the logging interface, or sent by it",
            },
            "channel": {"type": "string", "description": "Bus channel the frame was seen on"},
            "is_remote_frame": {"type": "boolean"},
            "is_error_frame": {"type": "boolean"},
            "is_fd": {"type": "boolean"},
        },
        "required": [
            "timestamp",
            "arbitration_id",
            "is_extended_id",
            "dlc",
            "data",
            "direction",
            "channel",
        ],
    }


def _signal_schema(sig: Signal) -> dict[str, Any]:
    unit = sig.unit or ""
    integer = signal_is_integer(sig)
    text = (sig.comment or sig.name).strip()
    desc = f"{text} [{unit}]" if unit else text
    prop: dict[str, Any] = {"type": "integer" if integer else "number", "unit": unit}
    if sig.choices:
        table = ", ".join(f"{int(k)}={v}" for k, v in sig.choices.items())
        desc = f"{desc} ({table})"
        prop["choices"] = {str(int(k)): str(v) for k, v in sig.choices.items()}
    prop["description"] = desc
    if sig.minimum is not None:
        prop["minimum"] = sig.minimum
    if sig.maximum is not None:
        prop["maximum"] = sig.maximum
    return prop


def signal_is_integer(sig: Signal) -> bool:
    """True when every decoded value of ``sig`` is an integer (enums, unit-scaled ints)."""
    return bool(sig.choices) or (
        not sig.is_float and float(sig.scale).is_integer() and float(sig.offset).is_integer()
    )


def message_schema(msg: DbcMessage) -> dict[str, Any]:
    """JSON schema of the decoded channel of ``msg``: every signal with unit and range."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": msg.name,
        "description": (msg.comment or msg.name).strip(),
        "type": "object",
        "properties": {sig.name: _signal_schema(sig) for sig in msg.signals},
        "required": [sig.name for sig in msg.signals],
        "x-can": {
            "frame_id": msg.frame_id,
            "is_extended_frame": msg.is_extended_frame,
            "length": msg.length,
            "senders": list(msg.senders),
            "cycle_time_ms": msg.cycle_time,
        },
    }


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """Canonical (sorted, compact) JSON of a schema."""
    return json.dumps(schema, sort_keys=True, separators=(",", ":")).encode("utf-8")


def frame_to_json_reference(msg: can.Message) -> bytes:
    """The raw channel record of one frame, by ``json.dumps`` (what :func:`frame_to_json`
    writes faster)."""
    return json.dumps(
        {
            "timestamp": msg.timestamp,
            "arbitration_id": msg.arbitration_id,
            "is_extended_id": msg.is_extended_id,
            "dlc": msg.dlc,
            "data": base64.b64encode(bytes(msg.data)).decode("ascii"),
            "direction": "rx" if msg.is_rx else "tx",
            "channel": "" if msg.channel is None else str(msg.channel),
            "is_remote_frame": msg.is_remote_frame,
            "is_error_frame": msg.is_error_frame,
            "is_fd": msg.is_fd,
        },
        separators=(",", ":"),
    ).encode("utf-8")


_JSON_BOOL = {True: "true", False: "false"}
_FRAME_JSON = (
    '{"timestamp":%s,"arbitration_id":%d,"is_extended_id":%s,"dlc":%d,"data":"%s",'
    '"direction":"%s","channel":%s,"is_remote_frame":%s,"is_error_frame":%s,"is_fd":%s}'
)
_channel_json: dict[Any, str] = {}


def frame_to_json(msg: can.Message) -> bytes:
    """The raw channel record of one frame: the bytes of :func:`frame_to_json_reference`.

    Formatted directly (``float.__repr__`` is what ``json`` writes for a finite float);
    anything unusual (a non-finite or non-float timestamp, non-bool flags, a non-int id)
    goes through ``json.dumps``.
    """
    ts = msg.timestamp
    flags = (msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd)
    if (
        type(ts) is not float
        or not math.isfinite(ts)
        or type(msg.arbitration_id) is not int
        or type(msg.dlc) is not int
        or any(type(f) is not bool for f in flags)
    ):
        return frame_to_json_reference(msg)
    channel = _channel_json.get(msg.channel)
    if channel is None:
        channel = json.dumps("" if msg.channel is None else str(msg.channel))
        if len(_channel_json) < 64 and (msg.channel is None or type(msg.channel) is str):
            _channel_json[msg.channel] = channel
    return (
        _FRAME_JSON
        % (
            float.__repr__(ts),
            msg.arbitration_id,
            _JSON_BOOL[flags[0]],
            msg.dlc,
            binascii.b2a_base64(msg.data, newline=False).decode("ascii"),
            "rx" if msg.is_rx else "tx",
            channel,
            _JSON_BOOL[flags[1]],
            _JSON_BOOL[flags[2]],
            _JSON_BOOL[flags[3]],
        )
    ).encode("utf-8")


class DecodedJson:
    """The decoded channel record of a frame of ``msg``: what ``json.dumps`` (compact) of
    ``msg.decode(data, decode_choices=False)`` gives, without cantools per frame.

    The raw bits come from the codec's layout (:class:`bus.codec.SignalCodec`), the
    physical value is cantools' own ``raw * scale + offset`` with its scale and offset
    objects (so ints stay ints). Messages the codec layout does not cover (float or
    multiplexed signals) and non-finite values go through cantools and ``json.dumps``.
    """

    def __init__(self, msg: DbcMessage) -> None:
        self.msg = msg
        self._layout: list[tuple[SignalCodec, Any, Any]] | None
        try:
            self._layout = [
                (
                    SignalCodec.from_signal(sig, msg.length),
                    sig.conversion.scale,
                    sig.conversion.offset,
                )
                for sig in msg.signals
            ]
        except (ValueError, AttributeError):
            self._layout = None
        self._big = any(sc.big_endian for sc, _, _ in self._layout or ())
        self._template = "{" + ",".join(f"{json.dumps(s.name)}:%r" for s in msg.signals) + "}"

    def reference(self, data: bytes | bytearray) -> bytes:
        """``json.dumps`` of cantools' decoding (the definition of the record)."""
        values = self.msg.decode(bytes(data), decode_choices=False)
        return json.dumps(values, separators=(",", ":")).encode("utf-8")

    def __call__(self, data: bytes | bytearray) -> bytes:
        layout = self._layout
        if layout is None or len(data) != self.msg.length:
            return self.reference(data)
        le = int.from_bytes(data, "little")
        be = int.from_bytes(data, "big") if self._big else 0
        values = []
        for sc, scale, offset in layout:
            raw = ((be if sc.big_endian else le) >> sc.shift) & sc.mask
            if sc.signed and raw >> (sc.length - 1):
                raw -= 1 << sc.length
            values.append(raw * scale + offset)
        try:
            finite = math.isfinite(sum(values))
        except OverflowError:
            finite = False
        if not finite:
            return self.reference(data)
        return (self._template % tuple(values)).encode("utf-8")


def frame_from_json(data: bytes | memoryview) -> can.Message:
    """Inverse of :func:`frame_to_json`."""
    return frame_from_record(json.loads(bytes(data)))


def frame_from_record(rec: dict[str, Any]) -> can.Message:
    """The frame of a parsed raw channel record (see :func:`frame_from_json`)."""
    channel = rec.get("channel") or None
    return can.Message(
        timestamp=float(rec["timestamp"]),
        arbitration_id=int(rec["arbitration_id"]),
        is_extended_id=bool(rec["is_extended_id"]),
        dlc=int(rec["dlc"]),
        data=binascii.a2b_base64(rec["data"]),
        is_rx=rec.get("direction", "rx") == "rx",
        channel=channel,
        is_remote_frame=bool(rec.get("is_remote_frame", False)),
        is_error_frame=bool(rec.get("is_error_frame", False)),
        is_fd=bool(rec.get("is_fd", False)),
        check=False,
    )


def records_from_json(raw: Sequence[bytes]) -> list[Any]:
    """The JSON values of many records, parsed by one ``json.loads`` over all of them.

    If that fails (a bad record), they are parsed one by one, so that the error raised is
    the bad record's own, as with ``json.loads`` per record.
    """
    if not raw:
        return []
    try:
        ends = [b"[" + bytes(raw[0]), *raw[1:]]  # one join, no copy of the whole text
        ends[-1] = bytes(ends[-1]) + b"]"
        parsed = json.loads(b",".join(ends))
    except ValueError:
        parsed = None
    if not isinstance(parsed, list) or len(parsed) != len(raw):
        parsed = [json.loads(bytes(r)) for r in raw]
    return parsed


def timestamp_ns(msg: can.Message) -> int:
    """A frame's timestamp in integer nanoseconds (MCAP log time)."""
    return max(0, round(msg.timestamp * 1e9))
