"""Recovering a truncated MCAP file (a logger killed before ``finish()``).

Reads the file front to back up to its last readable record and rewrites every schema,
channel, message, attachment and metadata record into a new, finalised file (summary,
indexes, footer), in the original order. No recovery tool for truncated MCAP files
installs from PyPI (the official ``mcap recover`` is a Go program); this is the same
idea for the records Python's ``mcap`` can read.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType, Writer

from bus.mcaplog.reader import ReadStatus, iter_records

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
    report = RecoveryReport()
    status = ReadStatus()
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(dst, "wb") as out:
        writer: Writer | None = None

        def started(header: Header | None = None) -> Writer:
            nonlocal writer
            if writer is None:
                writer = Writer(out, chunk_size=chunk_size, compression=compression)
                if header is None:
                    writer.start()
                else:
                    writer.start(profile=header.profile, library=header.library)
            return writer

        for rec in iter_records(src, status):
            if isinstance(rec, Header):
                started(rec)
            elif isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = started().register_schema(
                        rec.name, rec.encoding, bytes(rec.data)
                    )
                    report.schemas += 1
            elif isinstance(rec, Channel):
                if rec.id not in channel_ids:
                    channel_ids[rec.id] = _register_channel(started(), rec, schema_ids)
                    report.channels += 1
            elif isinstance(rec, McapMessage):
                cid = channel_ids.get(rec.channel_id)
                if cid is None:
                    log.warning("%s: message on unknown channel %d", src, rec.channel_id)
                    continue
                started().add_message(
                    cid, rec.log_time, bytes(rec.data), rec.publish_time, rec.sequence
                )
                report.messages += 1
                if report.first_log_time_ns is None:
                    report.first_log_time_ns = rec.log_time
                report.last_log_time_ns = rec.log_time
            elif isinstance(rec, Attachment):
                started().add_attachment(
                    rec.create_time, rec.log_time, rec.name, rec.media_type, bytes(rec.data)
                )
                report.attachments += 1
            elif isinstance(rec, Metadata):
                started().add_metadata(rec.name, dict(rec.metadata))
                report.metadata += 1
        if writer is None:
            nothing = status.error or "no header"
        else:
            nothing = None
            writer.finish()
    if nothing is not None:
        dst.unlink()
        raise ValueError(f"{src}: not a readable MCAP file ({nothing})")
    report.complete = status.complete
    report.error = status.error
    report.bytes_in = status.bytes_total
    report.bytes_out = dst.stat().st_size
    log.info("recovered %d messages from %s into %s", report.messages, src, dst)
    return report


def _register_channel(writer: Writer, channel: Channel, schema_ids: dict[int, int]) -> int:
    schema_id = schema_ids.get(channel.schema_id, 0) if channel.schema_id else 0
    return writer.register_channel(
        channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
    )
