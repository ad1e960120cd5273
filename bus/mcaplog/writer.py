"""The MCAP bus logger: a ``can.Listener`` writing raw and decoded frames (see schema.py).

Crash safety: chunks are small (32 KiB uncompressed by default) and the open chunk is
flushed to the file every ``flush_every`` frames and at least every ``flush_interval_s``
seconds (a background thread takes care of quiet periods), so a logger killed with
SIGKILL loses at most about the last ``flush_interval_s`` of traffic; ``loaderbus
recover`` turns such a file into a finalised one. :meth:`McapLogWriter.stop` finalises.

Everything derived from the DBC (schemas, channels, decoders) is built once at start;
per frame the writer only encodes: the raw record formatted directly, the decoded one
from the codec's bit layout (both the same bytes as ``json.dumps``, see schema.py), the
record appended to the chunk without mcap's per-message objects (:class:`_Writer`);
about 75 000 frames/s (``bench/logger_throughput.py``). Bad frames (unknown id, wrong
length, bad CRC or counter) still go to the raw channel; decoded channels get only what
the codec accepts.
The codec is fed the frame timestamps (ns), never the clock.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can
from mcap.opcode import Opcode
from mcap.records import Message as McapMessage
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

import dbc
from bus.codec import Parser
from bus.j1939 import is_network_frame
from bus.mcaplog.reader import Contents, database_from_text, read_contents, stored_dbc_text
from bus.mcaplog.schema import (
    CONFIG_ATTACHMENT,
    CONFIG_MEDIA_TYPE,
    DBC_ATTACHMENT,
    DBC_MEDIA_TYPE,
    EVENT_METADATA,
    FORMAT,
    LIBRARY,
    METADATA_NAME,
    PROFILE,
    RAW_SCHEMA_NAME,
    RAW_TOPIC,
    DecodedJson,
    dbc_digest,
    digest,
    frame_to_json,
    message_schema,
    message_topic,
    raw_frame_schema,
    schema_bytes,
    timestamp_ns,
)
from bus.mcaplog.simtime import SimulatedClock
from dbc.contract import frame_key, messages_by_key
from dbc.errors import RunError

log = logging.getLogger(__name__)

DEFAULT_CHUNK_SIZE = 32 * 1024
DEFAULT_FLUSH_EVERY = 1000
DEFAULT_FLUSH_INTERVAL_S = 0.5


@dataclass
class WriterStats:
    """Counts of a logging run."""

    frames: int = 0  # raw frames written
    decoded: int = 0  # decoded records written (frames the codec accepted)
    rejected: int = 0  # frames of a DBC message the codec refused (length, CRC, counter)
    unknown: int = 0  # frames whose id is not in the DBC (J1939 network frames aside)
    network: int = 0  # J1939 network management (claims, requests, TP): kept raw only
    flushes: int = 0
    per_message: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "decoded": self.decoded,
            "rejected": self.rejected,
            "unknown": self.unknown,
            "network": self.network,
            "flushes": self.flushes,
            "per_message": dict(self.per_message),
        }


#: Bytes kept free beside a log (a ``.NAME.reserve`` file) so that it can be finalised
#: even when the disk fills: freed at the first ENOSPC and at stop.
RESERVE_BYTES = 1024 * 1024
#: The errors that mean the disk (or the user's quota) is full.
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
#: What a log's record times can be (:class:`McapLogWriter` ``time_base``).
TIME_BASES = ("frame", "simulated")


class DiskFull(RunError):
    """The disk (or the quota) filled while logging; the log is finalised up to there."""

    prefix = "disk full: "


class _Reserve:
    """A file of ``size`` bytes beside ``path`` that holds room for finalising it."""

    def __init__(self, path: Path, size: int) -> None:
        self.path: Path | None = path.with_name(f".{path.name}.reserve") if size > 0 else None
        if self.path is not None:
            with open(self.path, "wb") as f:
                f.write(bytes(size))  # real blocks (a sparse file would reserve nothing)

    def release(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)
            self.path = None


class McapLogWriter(can.Listener):
    """Log every frame it receives to an MCAP file at ``path``.

    ``db_text`` is the DBC the log is written with and stored in (default: the
    repository's contract); ``config`` the run configuration stored with it (JSON-able).
    ``append=True`` keeps the readable content of an existing file at ``path`` (it is
    rewritten into the new file first; the DBC must be the same). ``clock`` is only used
    for the periodic flush.

    ``time_base``: what the records' log time is: ``"frame"`` (default) the frame's own
    timestamp, as an in-process session stamps it (simulated time) or a bus interface
    does (the wall clock); ``"simulated"`` the simulated time of the frame's lock-step
    tick (:mod:`bus.mcaplog.simtime`: machine-side frames wait for the SIM_TICK after
    them), the frame's own timestamp kept in its raw record.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        db_text: str | None = None,
        config: Mapping[str, Any] | None = None,
        *,
        append: bool = False,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_every: int = DEFAULT_FLUSH_EVERY,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        compression: str = "zstd",
        background_flush: bool = True,
        clock: Callable[[], float] = time.monotonic,
        reserve_bytes: int = RESERVE_BYTES,
        time_base: str = "frame",
    ) -> None:
        if time_base not in TIME_BASES:
            raise ValueError(f"time_base {time_base!r}: one of {', '.join(TIME_BASES)}")
        self.path = Path(path)
        self.db_text = dbc.dbc_text() if db_text is None else db_text
        self.db = database_from_text(self.db_text)
        self.config: dict[str, Any] = dict(config or {})
        self.stats = WriterStats()
        self._parser = Parser(self.db)
        self._sim = SimulatedClock(self.db) if time_base == "simulated" else None
        self._flush_every = max(1, int(flush_every))
        self._flush_interval = float(flush_interval_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._pending = 0
        self._last_flush = clock()
        self._closed = False
        self._sequence = 0

        previous = self._take_previous() if append else None
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in stop()
        #: The error that stopped the log when the disk filled (ENOSPC, EDQUOT), else None.
        self.disk_full: OSError | None = None
        self._reserve = _Reserve(self.path, reserve_bytes)
        self._writer = _Writer(
            self._file,
            chunk_size=int(chunk_size),
            compression=_compression(compression),
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._raw_channel, self._channels = self._register()
        self._decoders = {  # by frame_key: a J1939 frame at any priority
            key: (m.name, DecodedJson(m)) for key, m in messages_by_key(self.db).items()
        }
        if previous is not None:
            self._copy_previous(*previous)
        else:
            self._store_contract()
        self._writer.flush()  # header, schemas, contract: on disk before the first frame
        self._file.flush()
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        if background_flush and self._flush_interval > 0:
            self._thread = threading.Thread(
                target=self._flush_loop, name=f"mcap-flush:{self.path.name}", daemon=True
            )
            self._thread.start()

    # -- set-up --------------------------------------------------------------------------

    def _register(self) -> tuple[int, dict[str, int]]:
        raw_schema = self._writer.register_schema(
            RAW_SCHEMA_NAME, "jsonschema", schema_bytes(raw_frame_schema())
        )
        raw = self._writer.register_channel(RAW_TOPIC, "json", raw_schema)
        channels: dict[str, int] = {}
        for m in self.db.messages:
            sid = self._writer.register_schema(
                m.name, "jsonschema", schema_bytes(message_schema(m))
            )
            channels[m.name] = self._writer.register_channel(message_topic(m.name), "json", sid)
        return raw, channels

    def _store_contract(self) -> None:
        self._writer.add_attachment(
            create_time=0,
            log_time=0,
            name=DBC_ATTACHMENT,
            media_type=DBC_MEDIA_TYPE,
            data=self.db_text.encode("utf-8"),
        )
        config_json = json.dumps(self.config, sort_keys=True, indent=1, default=str)
        self._writer.add_attachment(
            create_time=0,
            log_time=0,
            name=CONFIG_ATTACHMENT,
            media_type=CONFIG_MEDIA_TYPE,
            data=config_json.encode("utf-8"),
        )
        self._writer.add_metadata(
            METADATA_NAME,
            {
                "format": FORMAT,
                "dbc_attachment": DBC_ATTACHMENT,
                "dbc_sha256": dbc_digest(self.db_text),
                "config_attachment": CONFIG_ATTACHMENT,
                "config_sha256": digest(config_json),
                "config": config_json,
            },
        )

    def _take_previous(self) -> tuple[Contents, Path] | None:
        """For append: read the existing file, move it aside (deleted once rewritten)."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return None
        contents = read_contents(self.path)
        old_dbc = stored_dbc_text(contents)
        if old_dbc != self.db_text:
            raise ValueError(f"{self.path}: cannot append, the log was written with another DBC")
        backup = self.path.with_name(self.path.name + ".appending")
        os.replace(self.path, backup)
        return contents, backup

    def _copy_previous(self, contents: Contents, backup: Path) -> None:
        for att in contents.attachments:
            self._writer.add_attachment(
                att.create_time, att.log_time, att.name, att.media_type, bytes(att.data)
            )
        for md in contents.metadata:
            self._writer.add_metadata(md.name, dict(md.metadata))
        if self.config:
            self._writer.add_attachment(
                0, 0, "appended-" + CONFIG_ATTACHMENT, CONFIG_MEDIA_TYPE,
                json.dumps(self.config, sort_keys=True, default=str).encode("utf-8"),
            )  # fmt: skip
        ids = {
            self._raw_channel: RAW_TOPIC,
            **{v: message_topic(k) for k, v in self._channels.items()},
        }
        by_topic = {t: i for i, t in ids.items()}
        foreign: dict[int, int] = {}
        for msg in contents.messages:
            old = contents.channels[msg.channel_id]
            cid = by_topic.get(old.topic)
            if cid is None:
                cid = foreign.get(old.id)
                if cid is None:
                    schema = contents.schemas.get(old.schema_id)
                    sid = 0
                    if schema is not None:
                        sid = self._writer.register_schema(
                            schema.name, schema.encoding, bytes(schema.data)
                        )
                    cid = self._writer.register_channel(
                        old.topic, old.message_encoding, sid, dict(old.metadata)
                    )
                    foreign[old.id] = cid
            self._add(cid, msg)
            if old.topic == RAW_TOPIC:
                self._sequence = max(self._sequence, msg.sequence + 1)
        self._writer.flush()
        self._file.flush()
        backup.unlink()
        log.info("%s: appending after %d existing records", self.path, len(contents.messages))

    def _add(self, channel: int, msg: McapMessage) -> None:
        self._writer.add_message(
            channel, msg.log_time, bytes(msg.data), msg.publish_time, msg.sequence
        )

    # -- per frame -------------------------------------------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        """Log one frame (raw always; decoded when the codec accepts it)."""
        if self._sim is not None:
            self._take_simulated(msg)
            return
        t_ns = timestamp_ns(msg)
        raw = frame_to_json(msg)
        with self._lock:
            if self._closed or self.disk_full is not None:
                return
            try:
                self._take(msg, t_ns, raw)
            except OSError as exc:
                self._note_disk_full(exc)

    def _take_simulated(self, msg: can.Message | None) -> None:
        """A frame (None: the end of the log) through the simulated clock."""
        assert self._sim is not None
        with self._lock:
            if self._closed or self.disk_full is not None:
                return
            stamped = self._sim.flush() if msg is None else self._sim.feed(msg)
            try:
                for m, t_ns in stamped:
                    self._take(m, t_ns, frame_to_json(m))
            except OSError as exc:
                self._note_disk_full(exc)

    def _take(self, msg: can.Message, t_ns: int, raw: bytes) -> None:
        """Write one frame (under the lock)."""
        seq = self._sequence & 0xFFFFFFFF
        self._sequence += 1
        self._writer.add_message(self._raw_channel, t_ns, raw, t_ns, seq)
        self.stats.frames += 1
        decoder = self._decoders.get(frame_key(msg.arbitration_id, msg.is_extended_id))
        if decoder is None:
            if is_network_frame(msg):
                self.stats.network += 1
            else:
                self.stats.unknown += 1
        elif not (msg.is_error_frame or msg.is_remote_frame):
            name = self._parser.update(t_ns, msg)
            if name is None:
                self.stats.rejected += 1
            else:
                data = decoder[1](msg.data)
                self._writer.add_message(self._channels[name], t_ns, data, t_ns, seq)
                self.stats.decoded += 1
                self.stats.per_message[name] = self.stats.per_message.get(name, 0) + 1
        self._pending += 1
        if self._pending >= self._flush_every or (
            self._clock() - self._last_flush >= self._flush_interval
        ):
            self._flush_locked()

    def add_event(self, event: str, t_wall_s: float, detail: str = "") -> None:
        """Note an event on the bus link (``"lost"``, ``"restored"``) at wall-clock time
        ``t_wall_s``; on disk at once (readers: ``DecodedLog.events``)."""
        with self._lock:
            if self._closed:
                return
            record = {"event": str(event), "t_wall_s": repr(float(t_wall_s)), "detail": detail}
            self._writer.add_metadata(EVENT_METADATA, record)
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._pending = 0
        self._last_flush = self._clock()
        self.stats.flushes += 1

    def flush(self) -> None:
        """Write the open chunk to the file now."""
        with self._lock:
            if not self._closed and self._pending:
                self._flush_locked()

    def _flush_loop(self) -> None:
        while not self._stop_event.wait(self._flush_interval / 2):
            with self._lock:
                if (
                    not self._closed
                    and self.disk_full is None
                    and self._pending
                    and self._clock() - self._last_flush >= self._flush_interval
                ):
                    try:
                        self._flush_locked()
                    except OSError as exc:
                        self._note_disk_full(exc)

    def _note_disk_full(self, exc: OSError) -> None:
        """A write failed: a full disk stops logging (the reserve is freed so that the file
        can still be finalised); any other error is raised."""
        if exc.errno not in DISK_FULL_ERRNOS:
            raise exc
        if self.disk_full is None:
            log.error("%s: disk full (%s); logging stopped", self.path, exc.strerror)
        self.disk_full = exc
        self._reserve.release()

    def stop(self) -> None:
        """Finalise the file (summary, indexes, footer) and close it; idempotent."""
        if self._sim is not None:
            self._take_simulated(None)  # the frames still waiting for a SIM_TICK
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._reserve.release()  # the room to finalise in
            try:
                self._writer.finish()
            finally:
                self._file.close()
        self._stop_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        log.info("%s: finalised, %s", self.path, self.stats.as_dict())

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, times


class _Writer(Writer):
    """mcap's ``Writer`` with a lean :meth:`add_message` for the chunked case.

    It does what ``Writer.add_message`` and ``ChunkBuilder.add_message`` do (statistics,
    chunk times, message index, the record bytes, closing a full chunk) without the
    per-message record object and the field-by-field record builder: the same file, byte
    for byte (``tests/test_mcap_fast.py`` compares both), at a fraction of the cost. It
    uses mcap's private state, so it checks for it and falls back to the plain method
    when a different mcap version lays it out differently.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        builder = getattr(self, "_Writer__chunk_builder", None)
        self._lean = (
            builder is not None
            and hasattr(self, "_Writer__statistics")
            and hasattr(self, "_Writer__maybe_finalize_chunk")
            and hasattr(builder, "message_indices")
            and hasattr(getattr(builder, "record_writer", None), "_buffer")
        )

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes,
        publish_time: int,
        sequence: int = 0,
    ) -> None:
        if not self._lean:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats = self._Writer__statistics  # type: ignore[attr-defined]
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        chunk = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id, [])
        out = chunk.record_writer._buffer
        index.records.append((log_time, out.tell()))
        chunk.num_messages += 1
        out.write(
            _MESSAGE_RECORD.pack(
                Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time
            )
        )
        out.write(data)
        self._Writer__maybe_finalize_chunk()  # type: ignore[attr-defined]


def _compression(name: str) -> CompressionType:
    try:
        return {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[name.lower()]
    except KeyError:
        raise ValueError(f"unknown compression {name!r} (zstd, lz4, none)") from None
