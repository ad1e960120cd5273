"""Fast front-to-back reading of MCAP files: :func:`scan` -> message batches.

What :func:`bus.mcaplog.reader.iter_records` (mcap's own ``StreamReader``) reads, with the
same stopping rule for truncated files and the same checks, but without an object per
message: the file is read into memory once; a chunk followed by its message index (as
the mcap writer leaves it) is cut into message columns with numpy, several megabytes of
chunks at a time, after checking that the indexed message records tile the chunk exactly;
any other chunk is walked record by record. :class:`Contents` collects the rest
(header, schemas, channels, attachments, metadata, :class:`ReadStatus`).
"""

from __future__ import annotations

import io
import logging
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import (
    EndOfFile,
    InvalidMagic,
    McapError,
    RecordLengthLimitExceeded,
    UnsupportedCompressionError,
)
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError

from dbc import files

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


@dataclass
class ReadStatus:
    """How far reading got: ``complete`` once the footer was read, else ``error`` says why."""

    complete: bool = False
    error: str | None = None
    bytes_total: int = 0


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
    yield from _Scanner(path, contents, topics).run()


class _Scanner:
    """One pass of :func:`scan` over a file read whole: indexed chunks wait in
    ``pending`` and are cut up together (up to ``_BULK_BYTES``) or before any other record."""

    def __init__(
        self, path: str | os.PathLike[str], contents: Contents, topics: Iterable[str] | None
    ) -> None:
        self.path = path
        self.contents = contents
        self.wanted = None if topics is None else set(topics)
        self.keep: set[int] = set()
        # a directory, /dev/zero or a FIFO is one line, never an unbounded read
        with open(files.check_regular(path, "MCAP log"), "rb") as f:
            self.buf = f.read()
        self.size = len(self.buf)
        contents.status.bytes_total = self.size
        self.view = memoryview(self.buf)
        self.pending: list[_Indexed] = []  # indexed chunks not cut up yet
        self.pending_bytes = 0
        self.zstd = zstandard.ZstdDecompressor()

    def run(self) -> Iterator[MessageBatch]:
        status = self.contents.status
        try:
            if self.buf[:8] != _MAGIC:
                raise InvalidMagic(tuple(self.buf[:8]))
            pos = 8
            while True:
                opcode, start, end = self._record_at(pos)
                if opcode == Opcode.CHUNK:
                    yield from self._chunk(start, end)
                elif opcode == Opcode.MESSAGE:
                    yield from self._flush()
                    batch = _add_message(self.buf, pos, end, self.contents, self.keep, self.path)
                    if len(batch):
                        yield batch
                elif opcode in _PARSED:
                    yield from self._flush()
                    if self._parsed(opcode, pos, start, end):
                        return
                pos = end
        except READ_ERRORS as e:
            status.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            log.info("%s: readable part ends here (%s)", self.path, status.error)
            try:
                yield from self._flush()  # the whole chunks before it
            except READ_ERRORS as late:
                log.info("%s: a chunk before that is not readable either (%s)", self.path, late)

    def _record_at(self, pos: int) -> tuple[int, int, int]:
        """Opcode, content start and end of the record at ``pos`` (EndOfFile if cut off)."""
        if pos + 9 > self.size:
            raise EndOfFile()
        opcode, length = _RECORD_HEAD.unpack_from(self.buf, pos)
        if length > max(self.size, 1):
            raise RecordLengthLimitExceeded(opcode, length, max(self.size, 1))
        start, end = pos + 9, pos + 9 + length
        if end > self.size:
            raise EndOfFile()
        return int(opcode), start, end

    def _flush(self) -> Iterator[MessageBatch]:
        group, self.pending, self.pending_bytes = self.pending, [], 0
        yield from _cut(group, self.buf, self.contents, self.wanted, self.keep, self.path)

    def _chunk(self, start: int, end: int) -> Iterator[MessageBatch]:
        data = _chunk_data(self.view[start:end], self.zstd)
        ranges = _message_index_ranges(self.buf, end)
        if ranges is not None and data[:1] == b"\x05":
            self.pending.append((data, ranges))
            self.pending_bytes += len(data)
            if self.pending_bytes >= _BULK_BYTES:
                yield from self._flush()
            return
        yield from self._flush()
        batch = _walk_chunk(data, self.contents, self.wanted, self.keep, self.path)
        if len(batch):
            yield batch

    def _parsed(self, opcode: int, pos: int, start: int, end: int) -> bool:
        """Take a non-message record; True at the footer (the file is complete)."""
        record = _PARSED[opcode].read(ReadDataStream(io.BytesIO(self.view[start:end])))
        if isinstance(record, DataEnd):
            crc = zlib.crc32(self.view[:pos])
            if record.data_section_crc not in (0, crc):
                raise CRCValidationError(record.data_section_crc, crc, record)
        _take(record, self.contents, self.wanted, self.keep)
        if not isinstance(record, Footer):
            return False
        self.contents.status.complete = True
        if self.buf[end : end + 8] != _MAGIC:
            raise InvalidMagic(tuple(self.buf[end : end + 8]))
        return True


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
