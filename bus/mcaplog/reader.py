"""Reading loaderbus MCAP logs, finalised or truncated.

Two levels:

- :func:`iter_records` / :func:`read_contents`: every readable MCAP record in file order.
  They read the file front to back (the way ``mcap``'s ``NonSeekingReader`` does with
  ``log_time_order=False``), so a file whose writer was killed before ``finish()`` reads
  up to its last complete chunk; :attr:`Contents.complete` tells the two cases apart.
- :func:`load_log` -> :class:`DecodedLog`: the raw frames decoded with the DBC stored
  **in the file**, as numeric arrays per message, with simulated time; and
  :func:`iter_frames`, the raw frames as ``can.Message``.

Speed: :func:`scan` reads the file once into memory and cuts chunks into message
columns with numpy where the chunk's message index allows (checked exactly), else walks
records; ``load_log`` parses all raw records with one ``json.loads`` (their common tail
once) and decodes each DBC message's frames at once (:mod:`bus.mcaplog.columns`): about
250 000 frames/s against 45 000 for the per-frame path (:func:`iter_records` +
:func:`decode_frames`, kept as the reference the tests compare with), see
``bench/logger_throughput.py`` and ``bench/view_convert.py``.

Simulated time of a frame (``t_s``, see docs/DESIGN.md): a machine-side frame belongs to
the ``SIM_TICK`` that follows it, an operator-side frame (sent by the sender of
``SIM_TICK_ACK``) to the ``SIM_TICK`` before it; a ``SIM_TICK`` is at ``TickNumber * T``.
Machine-side frames after the last tick get the next tick's time, operator-side frames
before the first tick the first tick's time. A log without ``SIM_TICK`` frames uses the
log time relative to its first frame.
"""

from __future__ import annotations

import io
import json
import logging
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import can
import cantools
import numpy as np
import zstandard
from cantools.database.can import Database
from mcap.data_stream import ReadDataStream
from mcap.exceptions import (
    EndOfFile,
    InvalidMagic,
    McapError,
    RecordLengthLimitExceeded,
    UnsupportedCompressionError,
)
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    Schema,
)
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, StreamReader

from bus.contract import SIM_TICK, SIM_TICK_ACK
from bus.mcaplog import columns
from bus.mcaplog.schema import (
    CONFIG_ATTACHMENT,
    DBC_ATTACHMENT,
    RAW_TOPIC,
    frame_from_json,
    frame_from_record,
    records_from_json,
    signal_is_integer,
)

log = logging.getLogger(__name__)

#: Errors that mean "the rest of the file is not readable" (truncation, torn record).
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError,
    EOFError,
    ValueError,
    struct.error,
    zstandard.ZstdError,
    UnicodeDecodeError,
)


class LogFormatError(ValueError):
    """The file is not a loaderbus log (no DBC stored in it, or not MCAP at all)."""


@dataclass
class ReadStatus:
    """How far reading got: ``complete`` once the footer was read, else ``error`` says why."""

    complete: bool = False
    error: str | None = None
    bytes_total: int = 0


def iter_records(
    path: str | os.PathLike[str], status: ReadStatus | None = None
) -> Iterator[McapRecord]:
    """Every readable record of an MCAP file in file order (chunks broken up).

    Stops quietly at the first unreadable record (a truncated file); ``status`` (if
    given) records whether the footer was reached and why reading stopped otherwise.
    """
    status = status if status is not None else ReadStatus()
    size = os.path.getsize(path)
    status.bytes_total = size
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1))
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                status.complete = True
                return
            except READ_ERRORS as e:
                status.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                log.info("%s: readable part ends here (%s)", path, status.error)
                return
            if isinstance(record, Footer):
                status.complete = True
            yield record


@dataclass
class Contents:
    """Everything readable in an MCAP file, schemas and channels deduplicated by id."""

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[McapMessage] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    status: ReadStatus = field(default_factory=ReadStatus)

    @property
    def complete(self) -> bool:
        return self.status.complete

    def topic(self, message: McapMessage) -> str:
        return self.channels[message.channel_id].topic

    def attachment(self, name: str) -> Attachment | None:
        """The first attachment called ``name``."""
        return next((a for a in self.attachments if a.name == name), None)


_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
#: Records read with mcap's own classes (few per file); the rest but messages are skipped.
_PARSED: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.ATTACHMENT: Attachment,
    Opcode.METADATA: Metadata,
    Opcode.DATA_END: DataEnd,
}


@dataclass
class MessageBatch:
    """The messages of one chunk (or of several; or one top-level message record), as
    columns: lists, or integer arrays where cut out with numpy."""

    channel_id: list[int] | np.ndarray = field(default_factory=list)
    sequence: list[int] | np.ndarray = field(default_factory=list)
    log_time: list[int] | np.ndarray = field(default_factory=list)
    publish_time: list[int] | np.ndarray = field(default_factory=list)
    payloads: list[bytes] | None = None  # None: cut from `buffer` when asked for
    #: where cut out with numpy: the decompressed chunks and each payload's [begin, stop)
    buffer: bytes = b""
    begin: np.ndarray | None = None
    stop: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.log_time)

    @property
    def data(self) -> list[bytes]:
        """Each message's payload."""
        if self.payloads is None:
            assert self.begin is not None and self.stop is not None
            buffer = self.buffer
            self.payloads = [
                buffer[a:b] for a, b in zip(self.begin.tolist(), self.stop.tolist(), strict=True)
            ]
        return self.payloads


def _ints(values: list[int] | np.ndarray) -> list[int]:
    return values.tolist() if isinstance(values, np.ndarray) else values


#: A chunk's decompressed records and where its message index pairs are in the file.
_Indexed = tuple[bytes, list[tuple[int, int]]]
#: Decompressed chunk bytes gathered before their messages are cut out in one go.
_BULK_BYTES = 8 << 20
#: Byte positions of a message record's head (opcode .. publish time) from its start.
_HEAD_COLUMNS = np.arange(31)
_U64_COLUMNS = np.arange(8)
#: Message index record head: opcode, length, channel id, byte length of its pairs.
_INDEX_HEAD = struct.Struct("<BQHI")


def scan(
    path: str | os.PathLike[str], contents: Contents, topics: Iterable[str] | None = None
) -> Iterator[MessageBatch]:
    """Read ``path`` front to back like :func:`iter_records`, fast: message batches.

    Fills ``contents`` (header, schemas, channels, attachments, metadata, status) as it
    goes and yields the messages on the channels of ``topics`` (default: every channel),
    in file order, as :class:`MessageBatch` es, without making an object per message.
    Same stopping rule as :func:`iter_records`: at the first unreadable record (a
    truncated file; a chunk counts only when whole and its CRC is right), and the same
    checks (chunk CRCs, data section CRC, record size limit, magic at both ends).

    Chunks followed by their message index records (as the mcap writer leaves them) are
    cut into messages with numpy, several megabytes at a time, after checking that the
    indexed message records tile the chunk exactly; any other chunk is walked record by
    record.
    """
    status = contents.status
    wanted = None if topics is None else set(topics)
    keep: set[int] = set()
    with open(path, "rb") as f:
        buf = f.read()
    size = len(buf)
    status.bytes_total = size
    view = memoryview(buf)
    pending: list[_Indexed] = []  # indexed chunks not cut up yet
    pending_bytes = 0
    zstd = zstandard.ZstdDecompressor()
    pos = 0
    try:
        if buf[:8] != _MAGIC:
            raise InvalidMagic(tuple(buf[:8]))
        pos = 8
        while True:
            if pos + 9 > size:
                raise EndOfFile()
            opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
            if length > max(size, 1):
                raise RecordLengthLimitExceeded(opcode, length, max(size, 1))
            start, end = pos + 9, pos + 9 + length
            if end > size:
                raise EndOfFile()
            if opcode == Opcode.CHUNK:
                data = _chunk_data(view[start:end], zstd)
                ranges = _message_index_ranges(buf, end)
                if ranges is not None and data[:1] == b"\x05":
                    pending.append((data, ranges))
                    pending_bytes += len(data)
                    if pending_bytes >= _BULK_BYTES:
                        group, pending, pending_bytes = pending, [], 0
                        yield from _cut(group, buf, contents, wanted, keep, path)
                else:
                    group, pending, pending_bytes = pending, [], 0
                    yield from _cut(group, buf, contents, wanted, keep, path)
                    batch = _walk_chunk(data, contents, wanted, keep, path)
                    if len(batch):
                        yield batch
            elif opcode == Opcode.MESSAGE or opcode in _PARSED:
                group, pending, pending_bytes = pending, [], 0
                yield from _cut(group, buf, contents, wanted, keep, path)
                if opcode == Opcode.MESSAGE:
                    batch = _add_message(buf, pos, end, contents, keep, path)
                    if len(batch):
                        yield batch
                else:
                    record = _PARSED[opcode].read(ReadDataStream(io.BytesIO(view[start:end])))
                    if isinstance(record, DataEnd):
                        crc = zlib.crc32(view[:pos])
                        if record.data_section_crc not in (0, crc):
                            raise CRCValidationError(record.data_section_crc, crc, record)
                    _take(record, contents, wanted, keep)
                    if isinstance(record, Footer):
                        status.complete = True
                        if buf[end : end + 8] != _MAGIC:
                            raise InvalidMagic(tuple(buf[end : end + 8]))
                        return
            pos = end
    except READ_ERRORS as e:
        status.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        log.info("%s: readable part ends here (%s)", path, status.error)
        try:
            yield from _cut(pending, buf, contents, wanted, keep, path)  # whole chunks before
        except READ_ERRORS as late:
            log.info("%s: a chunk before that is not readable either (%s)", path, late)


def _take(record: Any, contents: Contents, wanted: set[str] | None, keep: set[int]) -> None:
    """Note a non-message record in ``contents`` (first schema/channel of an id wins)."""
    if isinstance(record, Channel):
        if record.id not in contents.channels:
            contents.channels[record.id] = record
            if wanted is None or record.topic in wanted:
                keep.add(record.id)
    elif isinstance(record, Schema):
        contents.schemas.setdefault(record.id, record)
    elif isinstance(record, Attachment):
        contents.attachments.append(record)
    elif isinstance(record, Metadata):
        contents.metadata.append(record)
    elif isinstance(record, Header):
        contents.header = record


def _chunk_data(chunk: memoryview, zstd: zstandard.ZstdDecompressor) -> bytes:
    """The decompressed records of a chunk record's content, CRC checked.

    ``zstd`` is reused for every chunk of a file (making one per chunk costs as much as
    decompressing it).
    """
    _start, _end, usize, ucrc, clen = _CHUNK_HEAD.unpack_from(chunk, 0)
    compression = bytes(chunk[32 : 32 + clen]).decode("utf-8")
    (dlen,) = struct.unpack_from("<Q", chunk, 32 + clen)
    packed = chunk[40 + clen : 40 + clen + dlen]
    if len(packed) != dlen:
        raise EndOfFile()
    if compression == "zstd":
        data = zstd.decompress(packed, max_output_size=usize)
    elif compression == "lz4":
        try:
            import lz4.frame  # type: ignore[import-untyped]
        except ImportError:
            raise UnsupportedCompressionError("lz4") from None
        data = lz4.frame.decompress(packed)
    elif compression == "":
        data = bytes(packed)
    else:
        raise UnsupportedCompressionError(compression)
    if ucrc != 0:
        crc = zlib.crc32(data)
        if crc != ucrc:
            raise McapError(f"crc validation failed in Chunk, expected: {ucrc}, calculated: {crc}")
    return bytes(data)


def _message_index_ranges(buf: bytes, pos: int) -> list[tuple[int, int]] | None:
    """Where the (log time, offset) pairs of the message index records at ``buf[pos:]``
    are: (byte position, number of pairs) per record.

    None when no complete message index record follows (then the chunk is walked).
    """
    found: list[tuple[int, int]] = []
    size = len(buf)
    unpack = _INDEX_HEAD.unpack_from
    while pos + 15 <= size and buf[pos] == Opcode.MESSAGE_INDEX:
        _opcode, length, _channel, entries = unpack(buf, pos)
        end = pos + 9 + length
        if end > size or entries % 16 or 6 + entries > length:
            break
        found.append((pos + 15, entries // 16))
        pos = end
    return found or None


def _index_offsets(buf: bytes, ranges: list[tuple[int, int]]) -> np.ndarray:
    """The message offsets (int64) of message index pairs at ``ranges`` of ``buf``."""
    where = np.array(ranges, dtype=np.int64).reshape(-1, 2)
    counts = where[:, 1]
    total = int(counts.sum())
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    # byte position of the offset (second u64) of pair k of range r: pos_r + 16 k + 8
    k = np.arange(total) - np.repeat(first, counts)
    at = np.repeat(where[:, 0], counts) + 16 * k + 8
    raw = np.frombuffer(buf, dtype=np.uint8)[at[:, None] + _U64_COLUMNS]
    return raw.view("<u8")[:, 0].astype(np.int64)


def _cut(
    pending: list[_Indexed],
    buf: bytes,
    contents: Contents,
    wanted: set[str] | None,
    keep: set[int],
    path: str | os.PathLike[str],
) -> Iterator[MessageBatch]:
    """The messages of indexed chunks, cut out together (chunk by chunk if that fails)."""
    if not pending:
        return
    batch = _cut_indexed(pending, buf, contents, keep, path)
    if batch is not None:
        if len(batch):
            yield batch
        return
    for one in pending:
        batch = _cut_indexed([one], buf, contents, keep, path)
        if batch is None:
            batch = _walk_chunk(one[0], contents, wanted, keep, path)
        if len(batch):
            yield batch


def _u(head: np.ndarray, lo: int, hi: int, dtype: str) -> np.ndarray:
    """A little-endian integer field of every row of a message head matrix."""
    return np.ascontiguousarray(head[:, lo:hi]).view(dtype)[:, 0]


def _cut_indexed(
    chunks: list[_Indexed],
    buf: bytes,
    contents: Contents,
    keep: set[int],
    path: str | os.PathLike[str],
) -> MessageBatch | None:
    """Messages of chunks made of message records only, their offsets from the index.

    None unless the indexed records (opcode, length) tile the chunks' bytes exactly, so
    that the result is what walking them would give.
    """
    data = chunks[0][0] if len(chunks) == 1 else b"".join(c[0] for c in chunks)
    ranges = [r for _, rs in chunks for r in rs]
    per_chunk = [sum(n for _, n in rs) for _, rs in chunks]
    bases = np.cumsum([0] + [len(c) for c, _ in chunks[:-1]])
    # offsets of every chunk moved by the chunk's place in `data`; chunks do not overlap,
    # so one sort gives file order (a wrong offset fails the tiling check below)
    starts = np.sort(_index_offsets(buf, ranges) + np.repeat(bases, per_chunk))
    size = len(data)
    if len(starts) == 0 or starts[0] != 0 or int(starts[-1]) + 31 > size:
        return None
    head = np.frombuffer(data, dtype=np.uint8)[starts[:, None] + _HEAD_COLUMNS]
    ends = starts + 9 + _u(head, 1, 9, "<u8").astype(np.int64)
    if (head[:, 0] != Opcode.MESSAGE).any() or ends[-1] != size:
        return None
    if (starts[1:] != ends[:-1]).any():
        return None
    channel = _u(head, 9, 11, "<u2")
    take = np.isin(channel, np.fromiter(keep, dtype=np.int64, count=len(keep)))
    known = np.fromiter(contents.channels, dtype=np.int64, count=len(contents.channels))
    for c in channel[~take & ~np.isin(channel, known)].tolist():
        log.warning("%s: message on unknown channel %d", path, c)
    rows = np.flatnonzero(take)
    head = head[rows]
    return MessageBatch(
        channel_id=channel[rows],
        sequence=_u(head, 11, 15, "<u4"),
        log_time=_u(head, 15, 23, "<u8"),
        publish_time=_u(head, 23, 31, "<u8"),
        buffer=data,
        begin=starts[rows] + 31,
        stop=ends[rows],
    )


def _walk_chunk(
    data: bytes,
    contents: Contents,
    wanted: set[str] | None,
    keep: set[int],
    path: str | os.PathLike[str],
) -> MessageBatch:
    """Take a chunk's records one by one (its schemas and channels at the end, once the
    whole chunk parsed, as mcap's breakup_chunk)."""
    records: list[Any] = []  # schemas and channels of this chunk, taken at the end
    chunk_keep = keep
    known: set[int] = set(contents.channels)
    pos, size = 0, len(data)
    view = memoryview(data)
    head, message_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    ids: list[int] = []
    seqs: list[int] = []
    logs: list[int] = []
    pubs: list[int] = []
    payloads: list[bytes] = []
    while pos < size:
        opcode, length = head(data, pos)
        end = pos + 9 + length
        if end > size:
            raise EndOfFile()
        if opcode == Opcode.MESSAGE:
            channel, sequence, log_time, publish_time = message_head(data, pos + 9)
            if channel in chunk_keep:
                ids.append(channel)
                seqs.append(sequence)
                logs.append(log_time)
                pubs.append(publish_time)
                payloads.append(data[pos + 31 : end])
            elif channel not in known:
                log.warning("%s: message on unknown channel %d", path, channel)
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            record = _PARSED[opcode].read(ReadDataStream(io.BytesIO(view[pos + 9 : end])))
            records.append(record)
            if isinstance(record, Channel) and record.id not in known:
                known.add(record.id)
                if wanted is None or record.topic in wanted:
                    chunk_keep = chunk_keep | {record.id}
        pos = end
    for record in records:
        _take(record, contents, wanted, keep)
    return MessageBatch(ids, seqs, logs, pubs, payloads)


def _add_message(
    data: bytes,
    pos: int,
    end: int,
    contents: Contents,
    keep: set[int],
    path: str | os.PathLike[str],
) -> MessageBatch:
    """The top-level message record at ``data[pos:end]`` if its channel is wanted."""
    channel, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, pos + 9)
    if channel not in keep:
        if channel not in contents.channels:
            log.warning("%s: message on unknown channel %d", path, channel)
        return MessageBatch()
    return MessageBatch([channel], [sequence], [log_time], [publish_time], [data[pos + 31 : end]])


def read_contents(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Contents:
    """All readable records of ``path``; messages only of ``topics`` when given."""
    out = Contents()
    for batch in scan(path, out, topics):
        out.messages.extend(
            McapMessage(channel_id=c, sequence=s, log_time=t, publish_time=p, data=d)
            for c, s, t, p, d in zip(
                _ints(batch.channel_id),
                _ints(batch.sequence),
                _ints(batch.log_time),
                _ints(batch.publish_time),
                batch.data,
                strict=True,
            )
        )
    return out


def iter_frames(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """The raw frames of a loaderbus log as ``can.Message``, in file (bus) order.

    Chunk by chunk; works on truncated files (ends at the last readable chunk).
    """
    for batch in scan(path, Contents(), [RAW_TOPIC]):
        for record in records_from_json(batch.data):
            yield frame_from_record(record)


def stored_dbc_text(contents: Contents) -> str:
    """The DBC text stored in a log (its DBC attachment)."""
    att = contents.attachment(DBC_ATTACHMENT)
    if att is not None:
        return bytes(att.data).decode("utf-8")
    raise LogFormatError("no DBC stored in the log (not written by loaderbus?)")


def stored_config(contents: Contents) -> dict[str, Any]:
    """The run configuration stored in a log ({} when none was given)."""
    att = contents.attachment(CONFIG_ATTACHMENT)
    if att is None:
        return {}
    value = json.loads(bytes(att.data).decode("utf-8"))
    return value if isinstance(value, dict) else {"value": value}


def database_from_text(dbc_text: str) -> Database:
    """A strict cantools database from DBC text."""
    db = cantools.database.load_string(dbc_text, database_format="dbc", strict=True)
    assert isinstance(db, Database)
    return db


@dataclass
class FrameTable:
    """Every raw frame of a log, in file (bus) order, one array entry per frame."""

    log_time_ns: np.ndarray  # int64, frame timestamp
    t_s: np.ndarray  # float64, simulated time (see the module docstring)
    arbitration_id: np.ndarray  # uint32
    is_extended_id: np.ndarray  # bool
    dlc: np.ndarray  # uint8
    data: np.ndarray  # uint8, shape (n, max length), zero padded
    is_rx: np.ndarray  # bool
    accepted: np.ndarray  # bool: the codec accepted it (decoded into `messages`)
    name: list[str]  # DBC message name, "" for an unknown id
    channel: list[str]  # bus channel

    def __len__(self) -> int:
        return len(self.log_time_ns)

    def frame(self, i: int) -> can.Message:
        """Frame ``i`` as a ``can.Message`` (timestamp = log time)."""
        n = int(self.dlc[i]) if int(self.dlc[i]) <= self.data.shape[1] else self.data.shape[1]
        return can.Message(
            timestamp=int(self.log_time_ns[i]) / 1e9,
            arbitration_id=int(self.arbitration_id[i]),
            is_extended_id=bool(self.is_extended_id[i]),
            dlc=int(self.dlc[i]),
            data=bytes(self.data[i, :n]),
            is_rx=bool(self.is_rx[i]),
            channel=self.channel[i] or None,
            check=False,
        )


@dataclass
class MessageSeries:
    """The decoded frames of one DBC message: time and one array per signal."""

    t_s: np.ndarray  # simulated time, s
    log_time_ns: np.ndarray  # int64
    signals: dict[str, np.ndarray]  # numeric; enums as raw ints

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class DecodedLog:
    """A loaderbus log decoded with the DBC stored in it."""

    dbc_text: str
    config: dict[str, Any]
    frames: FrameTable
    messages: dict[str, MessageSeries]  # every DBC message (empty arrays when never seen)
    complete: bool = True  # False: a truncated file (read up to its last readable chunk)


def _sim_times(
    log_time_ns: np.ndarray,
    tick_time_ns: np.ndarray,
    is_tick: np.ndarray,
    operator_side: np.ndarray,
    tick_ns: int,
) -> np.ndarray:
    """Simulated time per frame by the DESIGN.md rule (see the module docstring)."""
    n = len(log_time_ns)
    if n == 0:
        return np.zeros(0)
    ticks = np.flatnonzero(is_tick)
    if len(ticks) == 0:
        return (log_time_ns - log_time_ns[0]).astype(np.float64) / 1e9
    tick_t = tick_time_ns[ticks]
    idx = np.arange(n)
    # index into `ticks` of the last tick at or before i, and the first at or after i
    before = np.searchsorted(ticks, idx, side="right") - 1
    after = np.searchsorted(ticks, idx, side="left")
    t_before = np.where(before >= 0, tick_t[np.clip(before, 0, None)], tick_t[0])
    t_after = np.where(
        after < len(ticks), tick_t[np.clip(after, None, len(ticks) - 1)], tick_t[-1] + tick_ns
    )
    t_ns = np.where(operator_side, t_before, t_after)
    return t_ns.astype(np.float64) / 1e9


def decode_frames(
    frames: list[can.Message],
    db: Database,
    log_time_ns: list[int] | None = None,
) -> tuple[FrameTable, dict[str, MessageSeries]]:
    """Decode raw frames with ``db``: the frame table and the per-message series.

    A frame is decoded when the codec (:class:`bus.codec.Parser`, fed with the log time)
    accepts it: known id, right length, CRC and counter good.
    """
    from bus.codec import Parser  # the codec decides validity, in one place

    n = len(frames)
    times = (
        np.array(log_time_ns, dtype=np.int64)
        if log_time_ns is not None
        else np.array([round(f.timestamp * 1e9) for f in frames], dtype=np.int64)
    )
    width = max([8, *(len(f.data) for f in frames)])
    data = np.zeros((n, width), dtype=np.uint8)
    arb = np.zeros(n, dtype=np.uint32)
    ext = np.zeros(n, dtype=bool)
    dlc = np.zeros(n, dtype=np.uint8)
    rx = np.zeros(n, dtype=bool)
    accepted = np.zeros(n, dtype=bool)
    names: list[str] = []
    channels: list[str] = []
    is_tick = np.zeros(n, dtype=bool)
    tick_time = np.zeros(n, dtype=np.int64)
    operator_side = np.ones(n, dtype=bool)

    by_id = {(m.frame_id, m.is_extended_frame): m for m in db.messages}
    tick_msg = _find(db, SIM_TICK)
    tick_ns = 0 if tick_msg is None or not tick_msg.cycle_time else tick_msg.cycle_time * 10**6
    ack_msg = _find(db, SIM_TICK_ACK)
    follower = set(ack_msg.senders) if ack_msg is not None else set()
    parser = Parser(db)
    decoded: dict[str, tuple[list[int], list[dict[str, Any]]]] = {
        m.name: ([], []) for m in db.messages
    }
    for i, f in enumerate(frames):
        payload = bytes(f.data)
        data[i, : len(payload)] = np.frombuffer(payload, dtype=np.uint8)
        arb[i] = f.arbitration_id
        ext[i] = f.is_extended_id
        dlc[i] = f.dlc
        rx[i] = f.is_rx
        channels.append("" if f.channel is None else str(f.channel))
        msg = by_id.get((f.arbitration_id, f.is_extended_id))
        names.append("" if msg is None else msg.name)
        if msg is not None and not (set(msg.senders) & follower):
            operator_side[i] = False
        if f.is_error_frame or f.is_remote_frame or msg is None:
            continue
        name = parser.update(int(times[i]), f)
        if name is None:
            continue
        accepted[i] = True
        values = cast(
            dict[str, Any], db.get_message_by_name(name).decode(payload, decode_choices=False)
        )
        decoded[name][0].append(i)
        decoded[name][1].append(values)
        if name == SIM_TICK and tick_ns:
            is_tick[i] = True
            tick_time[i] = int(values["TickNumber"]) * tick_ns

    t_s = _sim_times(times, tick_time, is_tick, operator_side, tick_ns)
    table = FrameTable(
        log_time_ns=times,
        t_s=t_s,
        arbitration_id=arb,
        is_extended_id=ext,
        dlc=dlc,
        data=data,
        is_rx=rx,
        accepted=accepted,
        name=names,
        channel=channels,
    )
    series: dict[str, MessageSeries] = {}
    for m in db.messages:
        rows, values_list = decoded[m.name]
        index = np.array(rows, dtype=np.int64)
        signals: dict[str, np.ndarray] = {}
        for sig in m.signals:
            dtype = np.int64 if signal_is_integer(sig) else np.float64
            signals[sig.name] = np.array([v[sig.name] for v in values_list], dtype=dtype)
        series[m.name] = MessageSeries(t_s=t_s[index], log_time_ns=times[index], signals=signals)
    return table, series


def decode_columns(
    cols: columns.RawColumns, db: Database
) -> tuple[FrameTable, dict[str, MessageSeries]]:
    """:func:`decode_frames`, column-wise: same frame table, same series, in bulk.

    Needs :func:`bus.mcaplog.columns.supported` ``(db)``.
    """
    n = len(cols)
    messages = list(db.messages)
    index = np.full(n, -1, dtype=np.int64)  # message of each frame, -1: unknown id
    for j, m in enumerate(messages):  # a later message of the same id wins, as in a dict
        index[
            (cols.arbitration_id == m.frame_id) & (cols.is_extended_id == m.is_extended_frame)
        ] = j
    tick_msg = _find(db, SIM_TICK)
    tick_ns = 0 if tick_msg is None or not tick_msg.cycle_time else tick_msg.cycle_time * 10**6
    ack_msg = _find(db, SIM_TICK_ACK)
    follower = set(ack_msg.senders) if ack_msg is not None else set()
    # one entry more at the end: index -1 (unknown id) is operator side and nameless
    operator_side = np.array([bool(set(m.senders) & follower) for m in messages] + [True])[index]
    names = [*(m.name for m in messages), ""]
    candidate = (index >= 0) & ~cols.is_error_frame & ~cols.is_remote_frame
    faults = columns.max_counter_faults(db)
    accepted = np.zeros(n, dtype=bool)
    is_tick = np.zeros(n, dtype=bool)
    tick_time = np.zeros(n, dtype=np.int64)
    found: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]] = {}
    for j, m in enumerate(messages):
        rows = np.flatnonzero(candidate & (index == j))
        decoded = columns.decode_message(
            db, m, cols.data[rows], cols.dlc[rows], cols.length[rows], faults
        )
        taken = rows[decoded.accepted]
        accepted[taken] = True
        found[m.name] = (taken, decoded.signals)
        if m.name == SIM_TICK and tick_ns:
            is_tick[taken] = True
            tick_time[taken] = decoded.signals["TickNumber"] * tick_ns
    t_s = _sim_times(cols.log_time_ns, tick_time, is_tick, operator_side, tick_ns)
    table = FrameTable(
        log_time_ns=cols.log_time_ns,
        t_s=t_s,
        arbitration_id=cols.arbitration_id,
        is_extended_id=cols.is_extended_id,
        dlc=cols.dlc,
        data=cols.data,
        is_rx=cols.is_rx,
        accepted=accepted,
        name=[names[j] for j in index.tolist()],
        channel=cols.channel,
    )
    series: dict[str, MessageSeries] = {}
    for m in messages:
        taken, signals = found.get(m.name, (np.zeros(0, dtype=np.int64), {}))
        series[m.name] = MessageSeries(
            t_s=t_s[taken], log_time_ns=cols.log_time_ns[taken], signals=signals
        )
    return table, series


def _payload_list(block: columns.Payloads) -> list[bytes]:
    if isinstance(block, list):
        return block
    buffer, begin, stop = block
    return [buffer[a:b] for a, b in zip(begin.tolist(), stop.tolist(), strict=True)]


def _find(db: Database, name: str) -> Any:
    try:
        return db.get_message_by_name(name)
    except KeyError:
        return None


def load_log(path: str | os.PathLike[str]) -> DecodedLog:
    """Load and decode a loaderbus MCAP log with the DBC stored in it (see module doc).

    The raw channel is read into columns once and decoded in bulk
    (:func:`decode_columns`); a DBC the bulk decoder does not cover (messages over 8
    bytes, float or multiplexed signals) is decoded frame by frame (:func:`decode_frames`).
    """
    path = Path(path)
    contents = Contents()
    log_times: list[np.ndarray] = []
    blocks: list[columns.Payloads] = []
    for batch in scan(path, contents, [RAW_TOPIC]):
        log_times.append(np.asarray(batch.log_time, dtype=np.uint64))
        if batch.begin is not None and batch.stop is not None and batch.payloads is None:
            blocks.append((batch.buffer, batch.begin, batch.stop))
        else:
            blocks.append(batch.data)
    if contents.header is None:
        raise LogFormatError(f"{path}: not an MCAP file ({contents.status.error})")
    dbc_text = stored_dbc_text(contents)
    db = database_from_text(dbc_text)
    times = np.concatenate([np.zeros(0, dtype=np.uint64), *log_times]).astype(np.int64)
    if columns.supported(db):
        table, series = decode_columns(columns.columns_from_payloads(blocks, times), db)
    else:
        frames = [frame_from_json(d) for b in blocks for d in _payload_list(b)]
        table, series = decode_frames(frames, db, times.tolist())
    if not contents.complete:
        log.warning(
            "%s is truncated: read %d frames up to the last complete chunk", path, len(times)
        )
    return DecodedLog(
        dbc_text=dbc_text,
        config=stored_config(contents),
        frames=table,
        messages=series,
        complete=contents.complete,
    )
