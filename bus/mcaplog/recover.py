"""Recovering a truncated or damaged MCAP file (a logger killed before ``finish()``, a
disk that lost a block).

Reads the file front to back, record by record, and rewrites every schema, channel,
message, attachment and metadata record into a new, finalised file (summary, indexes,
footer), in the original order. A damaged record (a chunk whose CRC does not match, a
torn length) is skipped: reading resumes at the next intact chunk (found by its opcode,
a length that fits and a CRC that matches), so everything intact after the damage is
kept; :attr:`RecoveryReport.lost` says what was lost, by log time. No recovery tool for
truncated MCAP files installs from PyPI (the official ``mcap recover`` is a Go
program); this is the same idea for the records Python's ``mcap`` can read.
"""

from __future__ import annotations

import io
import logging
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Footer, Header, McapRecord, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bus.mcaplog.reader import ReadStatus
from bus.mcaplog.scan import READ_ERRORS
from dbc import files

log = logging.getLogger(__name__)


@dataclass
class RecoveryReport:
    """What :func:`recover` read and wrote."""

    messages: int = 0
    schemas: int = 0
    channels: int = 0
    attachments: int = 0
    metadata: int = 0
    complete: bool = False  # the input was already finalised (footer read)
    error: str | None = None  # why reading stopped early
    bytes_in: int = 0
    bytes_out: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    #: Damaged stretches skipped: (last log time before, first log time after; None at
    #: an end of the file, bytes skipped), in file order.
    lost: list[tuple[int | None, int | None, int]] = field(default_factory=list)


def recover(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    chunk_size: int = 1024 * 1024,
    compression: CompressionType = CompressionType.ZSTD,
) -> RecoveryReport:
    """Rewrite every readable record of ``src`` into a finalised MCAP file ``dst``."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError("recover writes a new file: give an output path other than the input")
    status = ReadStatus()
    # written under a temporary name and renamed once finalised: an existing ``dst`` is
    # only replaced by a complete file
    with files.atomic_path(dst) as tmp:
        with open(tmp, "wb") as out:
            rewriter = _Rewriter(out, src, chunk_size, compression)
            for rec in salvage(src, status, rewriter.report):
                rewriter.take(rec)
            finished = rewriter.finish()
        if not finished:
            raise ValueError(f"{src}: not a readable MCAP file ({status.error or 'no header'})")
    report = rewriter.report
    report.complete = status.complete
    report.error = status.error
    report.bytes_in = status.bytes_total
    report.bytes_out = dst.stat().st_size
    log.info("recovered %d messages from %s into %s", report.messages, src, dst)
    return report


_MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # opcode, content length


def _records_at(buf: bytes, pos: int) -> tuple[list[McapRecord], int] | None:
    """The records of the one record at ``pos`` (a chunk's content broken up) and where
    the next starts; None when it is torn or damaged (CRC, length, compression)."""
    if pos + _HEAD.size > len(buf):
        return None
    _, length = _HEAD.unpack_from(buf, pos)
    end = pos + _HEAD.size + length
    if end > len(buf):
        return None
    reader = StreamReader(io.BytesIO(buf[pos:end]), skip_magic=True, validate_crcs=True)
    out: list[McapRecord] = []
    try:
        for rec in reader.records:
            out.append(rec)
    except EndOfFile:
        return out, end  # the whole record read
    except READ_ERRORS:
        return None
    return out, end  # a footer: the reader stopped by itself


def _resync(buf: bytes, pos: int) -> tuple[list[McapRecord], int, int] | None:
    """The first intact chunk after ``pos``: its records, start and end; or None."""
    chunk = bytes([Opcode.CHUNK])
    i = buf.find(chunk, pos + 1)
    while i >= 0:
        found = _records_at(buf, i)
        if found is not None:
            return found[0], i, found[1]
        i = buf.find(chunk, i + 1)
    return None


def salvage(
    src: str | os.PathLike[str], status: ReadStatus, report: RecoveryReport
) -> Iterator[McapRecord]:
    """Every intact record of ``src`` in file order, skipping damaged stretches (noted in
    ``report.lost`` by the log times around them) and a torn end."""
    with open(files.check_regular(src, "MCAP log"), "rb") as f:
        buf = f.read()
    status.bytes_total = len(buf)
    if buf[:8] != _MAGIC:
        status.error = "no MCAP magic at the start"
        return
    pos = len(_MAGIC)
    while pos < len(buf):
        found = _records_at(buf, pos)
        if found is None:
            status.error = status.error or f"damaged or torn record at byte {pos}"
            before = report.last_log_time_ns
            resynced = _resync(buf, pos)
            if resynced is None:  # a torn end (truncation) or damage up to the end
                report.lost.append((before, None, len(buf) - pos))
                return
            records, start, end = resynced
            after = next((r.log_time for r in records if isinstance(r, McapMessage)), None)
            report.lost.append((before, after, start - pos))
            log.warning("%s: skipped %d damaged bytes at byte %d", src, start - pos, pos)
            found = records, end
        records, end = found
        for rec in records:
            yield rec
            if isinstance(rec, Footer):
                status.complete = True
                return
        pos = end


class _Rewriter:
    """Writes the records of a damaged file into a new one, renumbering schemas and
    channels; the writer starts with the first record (the file's header if it has one)."""

    def __init__(
        self, out: BinaryIO, src: Path, chunk_size: int, compression: CompressionType
    ) -> None:
        self.out, self.src = out, src
        self.chunk_size, self.compression = chunk_size, compression
        self.report = RecoveryReport()
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self._writer: Writer | None = None

    def writer(self, header: Header | None = None) -> Writer:
        if self._writer is None:
            self._writer = Writer(
                self.out, chunk_size=self.chunk_size, compression=self.compression
            )
            if header is None:
                self._writer.start()
            else:
                self._writer.start(profile=header.profile, library=header.library)
        return self._writer

    def take(self, rec: object) -> None:
        if isinstance(rec, Header):
            self.writer(rec)
        elif isinstance(rec, Schema):
            self._schema(rec)
        elif isinstance(rec, Channel):
            self._channel(rec)
        elif isinstance(rec, McapMessage):
            self._message(rec)
        elif isinstance(rec, Attachment):
            self.writer().add_attachment(
                rec.create_time, rec.log_time, rec.name, rec.media_type, bytes(rec.data)
            )
            self.report.attachments += 1
        elif isinstance(rec, Metadata):
            self.writer().add_metadata(rec.name, dict(rec.metadata))
            self.report.metadata += 1

    def _schema(self, rec: Schema) -> None:
        if rec.id not in self.schema_ids:
            self.schema_ids[rec.id] = self.writer().register_schema(
                rec.name, rec.encoding, bytes(rec.data)
            )
            self.report.schemas += 1

    def _channel(self, rec: Channel) -> None:
        if rec.id not in self.channel_ids:
            self.channel_ids[rec.id] = _register_channel(self.writer(), rec, self.schema_ids)
            self.report.channels += 1

    def _message(self, rec: McapMessage) -> None:
        cid = self.channel_ids.get(rec.channel_id)
        if cid is None:
            log.warning("%s: message on unknown channel %d", self.src, rec.channel_id)
            return
        self.writer().add_message(
            cid, rec.log_time, bytes(rec.data), rec.publish_time, rec.sequence
        )
        report = self.report
        report.messages += 1
        if report.first_log_time_ns is None:
            report.first_log_time_ns = rec.log_time
        report.last_log_time_ns = rec.log_time

    def finish(self) -> bool:
        """Finalise the new file; False when nothing was readable (no writer started)."""
        if self._writer is None:
            return False
        self._writer.finish()
        return True


def _register_channel(writer: Writer, channel: Channel, schema_ids: dict[int, int]) -> int:
    schema_id = schema_ids.get(channel.schema_id, 0) if channel.schema_id else 0
    return writer.register_channel(
        channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
    )
