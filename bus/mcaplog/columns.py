"""Column-wise (vectorised) decoding of logged frames: the bulk twin of the codec.

:func:`bus.mcaplog.reader.load_log` reads the raw channel of a log into arrays once
(:class:`RawColumns`: id, length, payload bytes, log time, ...) and decodes every DBC
message's frames at once here: the bits of each signal are masks and shifts on the
payload read as one 64-bit word, the E2E CRC is the codec's 256-entry table applied byte
column by byte column, and the alive-counter check and fault hysteresis follow the codec
(:class:`bus.codec.Parser`) exactly, so :func:`decode_message` accepts the same frames
and yields the same values as feeding them one by one to a ``Parser`` and decoding the
accepted ones with cantools (``tests/test_mcap_fast.py`` holds both paths side by side).

Everything about a message comes from the cantools database stored in the log, through
the codec's precomputed layouts (:class:`bus.codec.SignalCodec`): no second table.
Messages longer than 8 bytes, IEEE float and multiplexed signals are not handled here
(:func:`supported` says so; the reader then takes the per-frame path).
"""

from __future__ import annotations

import binascii
import json
from collections.abc import Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any

import can
import numpy as np
from cantools.database.can import Database, Signal
from cantools.database.can import Message as DbcMessage

from bus import e2e
from bus.codec import MessageCodec, Parser, SignalCodec, message_codecs
from bus.mcaplog.schema import records_from_json, signal_is_integer

#: The codec's CRC table as an array, for column-wise lookups.
_CRC_TABLE = np.array(e2e.CRC8_TABLE, dtype=np.uint8)


@dataclass
class RawColumns:
    """The raw frames of a log as columns, in file (bus) order."""

    log_time_ns: np.ndarray  # int64
    arbitration_id: np.ndarray  # uint32
    is_extended_id: np.ndarray  # bool
    dlc: np.ndarray  # uint8
    data: np.ndarray  # uint8 (n, width >= 8), zero padded
    length: np.ndarray  # int64: payload bytes actually present
    is_rx: np.ndarray  # bool
    is_remote_frame: np.ndarray  # bool
    is_error_frame: np.ndarray  # bool
    channel: list[str]  # "" when none

    def __len__(self) -> int:
        return len(self.log_time_ns)


def _payload_matrix(payloads: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """The payloads as a zero-padded (n, max(8, longest)) uint8 matrix, and their lengths."""
    n = len(payloads)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)
    width = max(8, int(lengths.max(initial=0)))
    flat = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    if n and bool((lengths == width).all()):
        return flat.reshape(n, width).copy(), lengths
    data = np.zeros((n, width), dtype=np.uint8)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1])) if n else lengths
    for j in range(width):
        rows = np.flatnonzero(lengths > j)
        data[rows, j] = flat[starts[rows] + j]
    return data, lengths


def columns_from_frames(
    frames: Sequence[can.Message], log_time_ns: Sequence[int] | np.ndarray | None = None
) -> RawColumns:
    """Columns of ``can.Message`` frames (log time: ``log_time_ns`` or the timestamps)."""
    times = (
        np.asarray(log_time_ns, dtype=np.int64)
        if log_time_ns is not None
        else np.array([round(f.timestamp * 1e9) for f in frames], dtype=np.int64)
    )
    data, lengths = _payload_matrix([bytes(f.data) for f in frames])
    n = len(frames)
    return RawColumns(
        log_time_ns=times,
        arbitration_id=np.fromiter((f.arbitration_id for f in frames), np.uint32, n),
        is_extended_id=np.fromiter((f.is_extended_id for f in frames), bool, n),
        dlc=np.fromiter((f.dlc for f in frames), np.uint8, n),
        data=data,
        length=lengths,
        is_rx=np.fromiter((f.is_rx for f in frames), bool, n),
        is_remote_frame=np.fromiter((f.is_remote_frame for f in frames), bool, n),
        is_error_frame=np.fromiter((f.is_error_frame for f in frames), bool, n),
        channel=["" if f.channel is None else str(f.channel) for f in frames],
    )


def columns_from_json(raw: Sequence[bytes], log_time_ns: np.ndarray) -> RawColumns:
    """Columns of raw channel records (see :func:`bus.mcaplog.schema.frame_to_json`).

    Same field rules as :func:`bus.mcaplog.schema.frame_from_json`; one ``json.loads``
    over all records.
    """
    return _columns(_fields(records_from_json(raw)), log_time_ns)


def _columns(fields: dict[str, Sequence[Any]], log_time_ns: np.ndarray) -> RawColumns:
    """The columns of the record fields (see :func:`_fields`)."""
    remote = _flags(fields["is_remote_frame"])
    payloads = list(map(binascii.a2b_base64, fields["data"]))
    for i in np.flatnonzero(remote).tolist():
        payloads[i] = b""  # as can.Message: a remote frame carries no data
    data, lengths = _payload_matrix(payloads)
    return RawColumns(
        log_time_ns=np.asarray(log_time_ns, dtype=np.int64),
        arbitration_id=np.array(fields["arbitration_id"], dtype=np.uint32),
        is_extended_id=_flags(fields["is_extended_id"]),
        dlc=np.array(fields["dlc"], dtype=np.uint8),
        data=data,
        length=lengths,
        is_rx=np.array([d == "rx" for d in fields["direction"]], dtype=bool),
        is_remote_frame=remote,
        is_error_frame=_flags(fields["is_error_frame"]),
        channel=[str(c) if c else "" for c in fields["channel"]],
    )


#: Fields read from every record, with their defaults (None: required; the timestamp is
#: not used, the MCAP log time is, but a record without one is refused as per frame).
_FIELDS: dict[str, Any] = {
    "timestamp": None,
    "arbitration_id": None,
    "is_extended_id": None,
    "dlc": None,
    "data": None,
    "direction": "rx",
    "channel": None,
    "is_remote_frame": False,
    "is_error_frame": False,
}


def _fields(recs: list[dict[str, Any]]) -> dict[str, Sequence[Any]]:
    """:data:`_FIELDS` of every record, field by field (a missing required field raises
    KeyError, as per frame)."""
    out: dict[str, Sequence[Any]] = {}
    for key, default in _FIELDS.items():
        try:
            out[key] = list(map(itemgetter(key), recs))
        except KeyError:
            if default is None and key != "channel":
                raise
            out[key] = [r.get(key, default) for r in recs]
    return out


#: How the writer's raw records begin, and where their tail (direction, channel, flags)
#: begins; within a log the tail is nearly always the same for every record.
_HEAD = b'{"timestamp":'
_TAIL = b',"direction":'
#: Payloads: (buffer, begin, stop) as cut out of chunks with numpy, or a list of bytes.
Payloads = tuple[bytes, np.ndarray, np.ndarray] | list[bytes]


def columns_from_payloads(blocks: Sequence[Payloads], log_time_ns: np.ndarray) -> RawColumns:
    """:func:`columns_from_json` of raw records given where they are (see :data:`Payloads`).

    Faster for the writer's records: the tail they all share (direction, channel, flags)
    is parsed once and cut off every record before the one ``json.loads``, so that parses
    half the text. Exact: a record is cut only when it starts like the writer's and ends
    with the tail; the joined text must hold exactly one brace pair per record and no
    bracket but the list's (so no record can run into the next one), else (or when the
    parse fails) every record is parsed whole by :func:`columns_from_json`.
    """
    cut = _cut_tails(blocks)
    if cut is not None:
        pieces, is_cut, tail = cut
        fields = _fields_of_cut(pieces, is_cut, tail)
        if fields is not None:
            return _columns(fields, log_time_ns)
    raw: list[bytes] = []
    for block in blocks:
        if isinstance(block, list):
            raw.extend(block)
        else:
            buffer, begin, stop = block
            raw.extend(buffer[a:b] for a, b in zip(begin.tolist(), stop.tolist(), strict=True))
    return columns_from_json(raw, log_time_ns)


def _first_tail(blocks: Sequence[Payloads]) -> bytes | None:
    for block in blocks:
        if isinstance(block, list):
            if block:
                first = block[0]
                break
        elif len(block[1]):
            buffer, begin, stop = block
            first = buffer[int(begin[0]) : int(stop[0])]
            break
    else:
        return None
    at = first.rfind(_TAIL)
    if not first.startswith(_HEAD) or at < 0 or not first.endswith(b"}"):
        return None
    return bytes(first[at:])


def _cut_tails(
    blocks: Sequence[Payloads],
) -> tuple[list[bytes], np.ndarray, dict[str, Any]] | None:
    """Each record without its closing brace, and without the common tail where it has
    it: (pieces, which were cut, the tail's fields). None: no common tail, or a record
    that does not end with a brace."""
    tail = _first_tail(blocks)
    if tail is None:
        return None
    try:
        tail_fields = json.loads(b"{" + tail[1:])
    except ValueError:
        return None
    if not isinstance(tail_fields, dict):
        return None
    k, h = len(tail), len(_HEAD)
    pieces: list[bytes] = []
    masks: list[np.ndarray] = []
    for block in blocks:
        if isinstance(block, list):
            mask = np.array([r.startswith(_HEAD) and r.endswith(tail) for r in block], bool)
            if not all(r.endswith(b"}") for r in block):
                return None
            pieces.extend(
                r[:-k] if m else r[:-1] for r, m in zip(block, mask.tolist(), strict=True)
            )
            masks.append(mask)
            continue
        buffer, begin, stop = block
        if len(begin) == 0:
            continue
        arr = np.frombuffer(buffer, dtype=np.uint8)
        if ((stop - begin) < 1).any() or (arr[stop - 1] != ord("}")).any():
            return None
        has = buffer.startswith
        flags: list[bool] = []
        for a, b in zip(begin.tolist(), stop.tolist(), strict=True):
            if b - a >= h + k and has(tail, b - k) and has(_HEAD, a):
                pieces.append(buffer[a : b - k])
                flags.append(True)
            else:
                pieces.append(buffer[a : b - 1])
                flags.append(False)
        masks.append(np.array(flags, dtype=bool))
    if not pieces:
        return None
    return pieces, np.concatenate(masks), tail_fields


def _fields_of_cut(
    pieces: list[bytes], is_cut: np.ndarray, tail: dict[str, Any]
) -> dict[str, Sequence[Any]] | None:
    """:func:`_fields` of the records the pieces were cut from (None: not safely)."""
    n = len(pieces)
    text = b"},".join([b"[" + pieces[0], *pieces[1:]]) + b"}]"
    if text.count(b"{") != n or text.count(b"}") != n:
        return None
    if text.count(b"[") != 1 or text.count(b"]") != 1:
        return None
    try:
        recs = json.loads(text)
    except ValueError:
        return None
    if not isinstance(recs, list) or len(recs) != n or set(map(type, recs)) != {dict}:
        return None
    every = bool(is_cut.all())
    out: dict[str, Sequence[Any]] = {}
    for key, default in _FIELDS.items():
        if key in tail and every:
            out[key] = [tail[key]] * n
        elif key in tail:
            value = tail[key]
            out[key] = [
                value
                if cut
                else (r[key] if default is None and key != "channel" else r.get(key, default))
                for r, cut in zip(recs, is_cut.tolist(), strict=True)
            ]
        else:
            try:
                out[key] = list(map(itemgetter(key), recs))
            except KeyError:
                if default is None and key != "channel":
                    raise
                out[key] = [r.get(key, default) for r in recs]
    return out


def _flags(values: Sequence[Any]) -> np.ndarray:
    """``bool(value)`` of every value."""
    if set(map(type, values)) <= {bool}:
        return np.array(values, dtype=bool)
    return np.array([bool(v) for v in values], dtype=bool)


def supported(db: Database) -> bool:
    """Whether every message of ``db`` can be decoded column-wise (else: per frame)."""
    try:
        for m in db.messages:
            if m.length > 8:
                return False
            for sig in m.signals:
                SignalCodec.from_signal(sig, m.length)
    except ValueError:
        return False
    return True


def crc8_columns(data_id: int, data: np.ndarray) -> np.ndarray:
    """The E2E Profile 1 CRC of every row of ``data`` (n, frame length), as uint8."""
    table = _CRC_TABLE
    crc = np.full(len(data), table[data_id & 0xFF], dtype=np.uint8)
    crc = table[crc ^ np.uint8((data_id >> 8) & 0xFF)]
    for j in range(1, data.shape[1]):
        crc = table[crc ^ data[:, j]]
    return crc


def fault_levels(steps: np.ndarray, maximum: int) -> np.ndarray:
    """The codec's CRC/counter fault level after each frame: +1/-1 steps held in [0, max].

    Vectorised while no fault occurred (the level stays 0); from the first fault on a
    plain walk (faults are rare, so the walk is short in practice).
    """
    levels = np.zeros(len(steps), dtype=np.int64)
    bad = np.flatnonzero(steps > 0)
    if len(bad) == 0:
        return levels
    level = 0
    first = int(bad[0])
    out = levels[first:]
    for i, step in enumerate(steps[first:].tolist()):
        level = min(max(level + step, 0), maximum)
        out[i] = level
    return levels


def _words(rows: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Each row's first ``length`` bytes as one little- and one big-endian uint64."""
    block = np.ascontiguousarray(rows[:, :8])
    le = block.view("<u8")[:, 0].astype(np.uint64)
    be = block.view(">u8")[:, 0].astype(np.uint64) >> np.uint64(8 * (8 - length))
    return le, be


def raw_values(sc: SignalCodec, le: np.ndarray, be: np.ndarray) -> np.ndarray:
    """The raw (integer) values of signal ``sc`` in frames read as ``le``/``be`` uint64
    words: the codec's one bit rule (:meth:`bus.codec.SignalCodec.raw_of`) on columns."""
    return np.asarray(sc.raw_of(le, be)).view(np.int64)


def physical_values(sig: Signal, sc: SignalCodec, raw: np.ndarray) -> np.ndarray:
    """cantools' ``raw * scale + offset`` (no value table names) as the log's dtype.

    Integer signals (:func:`bus.mcaplog.schema.signal_is_integer`) are int64, the others
    float64, computed with the same IEEE operations as cantools does per value.
    """
    if signal_is_integer(sig):
        if sc.integer:
            return raw * int(sc.scale) + int(sc.offset)
        return (raw.astype(np.float64) * sc.scale + sc.offset).astype(np.int64)
    return raw.astype(np.float64) * sc.scale + sc.offset


@dataclass
class MessageFrames:
    """The decoding of one message's frames: which were accepted, and their values."""

    accepted: np.ndarray  # bool, one per frame given
    signals: dict[str, np.ndarray]  # one entry per accepted frame, every signal of the DBC


def decode_message(
    db: Database,
    msg: DbcMessage,
    data: np.ndarray,
    dlc: np.ndarray,
    length: np.ndarray,
    max_counter_faults: int,
) -> MessageFrames:
    """Decide and decode every frame of ``msg`` of ``db`` (in bus order), as the codec would.

    ``data`` (n, >= 8) are the payloads, ``dlc`` and ``length`` the frames' DLC and byte
    count. A frame is accepted when DLC and byte count are the message's length, for a
    protected message its CRC and counter are good (with the codec's fault hysteresis:
    at ``max_counter_faults`` outstanding faults nothing is taken). A signal whose raw
    value is outside its DBC [min, max] (J1939's "not available", "error") keeps its last
    good value, as the codec's Parser does: the frame is still accepted.
    """
    codec: MessageCodec = message_codecs(db)[msg.name]
    n = len(data)
    size = codec.length
    ok = (dlc.astype(np.int64) == size) & (length == size)
    rows = np.flatnonzero(ok)
    payload = data[rows, :size]
    le, be = _words(data[rows], size)
    take = np.ones(len(rows), dtype=bool)
    if codec.data_id is not None:
        crc_ok = payload[:, 0] == crc8_columns(codec.data_id, payload)
        counter = (payload[:, 1] & 0x0F).astype(np.int64)
        counted = crc_ok & (counter != e2e.COUNTER_INVALID)
        steps = np.ones(len(rows), dtype=np.int64)  # bad CRC or counter 15: one fault more
        seen = np.flatnonzero(counted)
        expected = (counter[seen[:-1]] + 1) % e2e.COUNTER_MODULO
        jumped = np.zeros(len(seen), dtype=bool)
        jumped[1:] = counter[seen[1:]] != expected
        steps[seen] = np.where(jumped, 1, -1)
        take = counted & (fault_levels(steps, max_counter_faults) < max_counter_faults)
    accepted = np.zeros(n, dtype=bool)
    accepted[rows[take]] = True
    le, be = le[take], be[take]
    signals = {
        sig.name: physical_values(sig, sc, _last_good(sc, raw_values(sc, le, be)))
        for sig in msg.signals
        for sc in (SignalCodec.from_signal(sig, size),)
    }
    return MessageFrames(accepted=accepted, signals=signals)


def _last_good(sc: SignalCodec, raw: np.ndarray) -> np.ndarray:
    """``raw`` with every value outside [raw_lo, raw_hi] replaced by the last one inside
    (``raw_zero`` before the first): the Parser's per-parameter rule on a column."""
    bad = (raw < sc.raw_lo) | (raw > sc.raw_hi)
    if not bad.any():
        return raw
    index = np.where(bad, -1, np.arange(len(raw)))
    index = np.maximum.accumulate(index)
    return np.where(index >= 0, raw[np.maximum(index, 0)], sc.raw_zero)


def max_counter_faults(db: Database) -> int:
    """The fault level at which the codec's ``Parser`` (with its defaults) stops taking."""
    return Parser(db).max_counter_faults
