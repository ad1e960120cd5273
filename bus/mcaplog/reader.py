"""Reading loaderbus MCAP logs, finalised or truncated.

Two levels:

- :func:`iter_records` / :func:`read_contents`: every readable MCAP record in file order.
  They read the file front to back (the way ``mcap``'s ``NonSeekingReader`` does with
  ``log_time_order=False``), so a file whose writer was killed before ``finish()`` reads
  up to its last complete chunk; :attr:`Contents.complete` tells the two cases apart.
- :func:`load_log` -> :class:`DecodedLog`: the raw frames decoded with the DBC stored
  **in the file**, as numeric arrays per message, with simulated time; and
  :func:`iter_frames`, the raw frames as ``can.Message``.

Speed: :func:`bus.mcaplog.scan.scan` reads the file once into memory, cuts chunks into
message columns with numpy where the message index allows (checked exactly), else walks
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

J1939 transport: a group longer than a frame (a DM1 of two or more DTCs) is logged as the
raw TP.CM_BAM and TP.DT frames of its BAM. Both decoders reassemble them with the network
layer's own receiver (:mod:`bus.mcaplog.transport`: per source address, out of sequence
or more than T1 late dropped and counted in :attr:`DecodedLog.transport`) and hand each
group to the codec among its message's frames, as a live receiver does: the message's
series gets one sample at the group's last TP.DT, its first DTC in the signals, the
whole payload in :meth:`MessageSeries.payload` (``dbc.diagnostics.dm1_faults(s.values(k),
s.payload(k))`` lists every DTC). The frame table keeps the raw frames as they were.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, cast

import can
import cantools
import numpy as np
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage
from mcap.records import Footer, McapRecord
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from bus.codec import Parser, Reassembled, message_codecs
from bus.mcaplog import columns
from bus.mcaplog.scan import READ_ERRORS, Contents, MessageBatch, ReadStatus, scan
from bus.mcaplog.schema import (
    CONFIG_ATTACHMENT,
    DBC_ATTACHMENT,
    EVENT_METADATA,
    METADATA_NAME,
    RAW_TOPIC,
    digest,
    frame_from_json,
    frame_from_record,
    records_from_json,
    signal_is_integer,
)
from bus.mcaplog.transport import Group, TransportStats, reassemble
from bus.ticks import frame_ticks, is_follower, is_master_frame
from dbc import files
from dbc.contract import SIM_TICK, frame_key, frame_keys, message_key, messages_by_key
from dbc.errors import BadInput

log = logging.getLogger(__name__)

#: Re-exported: the fast scan's types live in :mod:`bus.mcaplog.scan`.
__all__ = [
    "READ_ERRORS",
    "Contents",
    "DecodedLog",
    "FrameTable",
    "LogFormatError",
    "MessageBatch",
    "MessageSeries",
    "ReadStatus",
    "TransportStats",
    "database_from_text",
    "decode_columns",
    "decode_frames",
    "iter_frames",
    "iter_records",
    "load_log",
    "read_contents",
    "scan",
    "stored_config",
    "stored_dbc_text",
]


class LogFormatError(BadInput):
    """The file is not a loaderbus log (no DBC stored in it, or not MCAP at all)."""


def iter_records(
    path: str | os.PathLike[str], status: ReadStatus | None = None
) -> Iterator[McapRecord]:
    """Every readable record of an MCAP file in file order (chunks broken up).

    Stops quietly at the first unreadable record (a truncated file); ``status`` (if
    given) records whether the footer was reached and why reading stopped otherwise.
    """
    status = status if status is not None else ReadStatus()
    size = os.path.getsize(files.check_regular(path, "MCAP log"))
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


def _ints(values: list[int] | np.ndarray) -> list[int]:
    return values.tolist() if isinstance(values, np.ndarray) else values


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


def stored_digests(contents: Contents) -> dict[str, str]:
    """The digests the logger stored (``dbc_sha256``, ``config_sha256``; {} for a log
    that predates them)."""
    for record in contents.metadata:
        if record.name == METADATA_NAME:
            return {k: v for k, v in record.metadata.items() if k.endswith("_sha256")}
    return {}


def _checked(contents: Contents, text: str, key: str, what: str) -> str:
    expected = stored_digests(contents).get(key)
    if expected is not None and digest(text) != expected:
        hint = "; --trust-dbc FILE decodes it with another DBC" if key == "dbc_sha256" else ""
        raise LogFormatError(
            f"the {what} stored in the log does not match its digest (the log is damaged or "
            f"was altered){hint}"
        )
    return text


def stored_dbc_text(contents: Contents) -> str:
    """The DBC text stored in a log (its DBC attachment), checked against the digest the
    logger stored beside it; :class:`LogFormatError` when it is damaged."""
    att = contents.attachment(DBC_ATTACHMENT)
    if att is not None:
        try:
            text = bytes(att.data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise LogFormatError(
                f"the DBC stored in the log is not UTF-8 text (byte {exc.start}): the log is "
                "damaged; --trust-dbc FILE decodes it with another DBC"
            ) from None
        return _checked(contents, text, "dbc_sha256", "DBC")
    raise LogFormatError("no DBC stored in the log (not written by loaderbus?)")


def stored_config(contents: Contents) -> dict[str, Any]:
    """The run configuration stored in a log ({} when none was given)."""
    att = contents.attachment(CONFIG_ATTACHMENT)
    if att is None:
        return {}
    try:
        text = bytes(att.data).decode("utf-8")
        value = json.loads(_checked(contents, text, "config_sha256", "configuration"))
    except LogFormatError:
        raise
    except ValueError as exc:  # UnicodeDecodeError is one
        raise LogFormatError(f"the configuration stored in the log is damaged ({exc})") from None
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
    name: list[str]  # DBC message name, "" for an unknown id (TP.CM/TP.DT among them)
    channel: list[str]  # bus channel
    #: the BAMs among the frames: reassembled, dropped, unfinished
    transport: TransportStats = field(default_factory=TransportStats)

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
    #: sample index -> the whole payload, for the samples reassembled from a BAM (a DM1
    #: of two or more DTCs; its signals decode the DBC's first 8 bytes)
    payloads: dict[int, bytes] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_s)

    def values(self, k: int) -> dict[str, float | int]:
        """The signals of sample ``k`` (numbers; enums as raw ints)."""
        return {name: v[k].item() for name, v in self.signals.items()}

    def payload(self, k: int) -> bytes | None:
        """The whole payload of sample ``k`` when it came reassembled from a BAM, longer
        than its DBC frame (as ``bus.codec.Parser.payload``), else None."""
        return self.payloads.get(k)


@dataclass(frozen=True)
class LinkEvent:
    """An event on the logger's bus link: ``"lost"`` or ``"restored"`` at wall time."""

    event: str
    t_wall_s: float
    detail: str = ""


def stored_events(contents: Contents) -> list[LinkEvent]:
    """The link events a logger wrote (:data:`bus.mcaplog.schema.EVENT_METADATA`), in order."""
    out = []
    for md in contents.metadata:
        if md.name != EVENT_METADATA:
            continue
        try:
            out.append(
                LinkEvent(
                    str(md.metadata["event"]),
                    float(md.metadata["t_wall_s"]),
                    str(md.metadata.get("detail", "")),
                )
            )
        except (KeyError, ValueError):
            log.warning("a link event record without event or time: %r", md.metadata)
    return out


@dataclass
class DecodedLog:
    """A loaderbus log decoded with the DBC stored in it."""

    dbc_text: str
    config: dict[str, Any]
    frames: FrameTable
    messages: dict[str, MessageSeries]  # every DBC message (empty arrays when never seen)
    complete: bool = True  # False: a truncated file (read up to its last readable chunk)
    events: list[LinkEvent] = field(default_factory=list)  # the bus link's gaps

    @property
    def transport(self) -> TransportStats:
        """What the reader made of the log's BAMs (:mod:`bus.mcaplog.transport`)."""
        return self.frames.transport


def _sim_times(
    log_time_ns: np.ndarray,
    tick_numbers: np.ndarray,
    is_tick: np.ndarray,
    follower: np.ndarray,
    tick_ns: int,
) -> np.ndarray:
    """Simulated time per frame: its tick by the one rule (:func:`bus.ticks.frame_ticks`)
    times the tick period; without SIM_TICK frames the log time from the first frame."""
    n = len(log_time_ns)
    if n == 0:
        return np.zeros(0)
    if not is_tick.any():
        return (log_time_ns - log_time_ns[0]).astype(np.float64) / 1e9
    ticks = frame_ticks(is_tick, tick_numbers, follower)
    return (ticks * tick_ns).astype(np.float64) / 1e9


def decode_frames(
    frames: list[can.Message],
    db: Database,
    log_time_ns: list[int] | None = None,
) -> tuple[FrameTable, dict[str, MessageSeries]]:
    """Decode raw frames with ``db``: the frame table and the per-message series.

    A frame is decoded when the codec (:class:`bus.codec.Parser`, fed with the log time)
    accepts it: known id, right length, CRC and counter good; a value the codec calls
    unavailable (outside the DBC's range) holds its last good one. The BAMs among the
    frames are reassembled (:mod:`bus.mcaplog.transport`) and each group goes to the
    codec at its last TP.DT, among its message's frames, as a live receiver hands it.
    """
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
    error = np.zeros(n, dtype=bool)
    accepted = np.zeros(n, dtype=bool)
    names: list[str] = []
    channels: list[str] = []
    is_tick = np.zeros(n, dtype=bool)
    tick_number = np.zeros(n, dtype=np.int64)
    operator_side = np.ones(n, dtype=bool)

    by_id = messages_by_key(db)
    codecs = message_codecs(db)
    tick_msg = _find(db, SIM_TICK)
    tick_ns = 0 if tick_msg is None or not tick_msg.cycle_time else tick_msg.cycle_time * 10**6
    parser = Parser(db)
    decoded: dict[str, tuple[list[int], list[dict[str, Any]]]] = {
        m.name: ([], []) for m in db.messages
    }
    payloads: dict[str, dict[int, bytes]] = {m.name: {} for m in db.messages}
    # frames of messages that may also come by BAM: decoded once the BAMs are, in order
    deferred: list[tuple[int, can.Message]] = []

    def take(i: int, f: can.Message) -> str | None:
        name = parser.update(int(times[i]), f)
        if name is None:
            return None
        m = db.get_message_by_name(name)
        values = cast(
            dict[str, Any],
            m.decode(bytes(f.data[: m.length]), decode_choices=False, scaling=True),
        )
        missing = [k for k in values if not parser.available(name, k)]
        if missing:  # J1939: those values are unavailable; their last good ones hold
            before = decoded[name][1][-1] if decoded[name][1] else parser.numbers(name)
            values = {**values, **{k: type(values[k])(before[k]) for k in missing}}
        whole = parser.payload(name)
        if whole is not None:
            payloads[name][len(decoded[name][0])] = whole
        decoded[name][0].append(i)
        decoded[name][1].append(values)
        return name

    for i, f in enumerate(frames):
        payload = bytes(f.data)
        data[i, : len(payload)] = np.frombuffer(payload, dtype=np.uint8)
        arb[i] = f.arbitration_id
        ext[i] = f.is_extended_id
        dlc[i] = f.dlc
        rx[i] = f.is_rx
        error[i] = f.is_error_frame
        channels.append("" if f.channel is None else str(f.channel))
        key = frame_key(f.arbitration_id, f.is_extended_id)
        msg = by_id.get(key)
        names.append("" if msg is None else msg.name)
        if is_master_frame(db, f.arbitration_id, f.is_extended_id):
            operator_side[i] = False
        if f.is_error_frame or f.is_remote_frame or msg is None:
            continue
        if codecs[msg.name].multipacket:
            deferred.append((i, f))
            continue
        name = take(i, f)
        if name is None:
            continue
        accepted[i] = True
        if name == SIM_TICK and tick_ns:
            is_tick[i] = True
            tick_number[i] = int(decoded[name][1][-1]["TickNumber"])

    t_s = _sim_times(times, tick_number, is_tick, operator_side, tick_ns)
    groups, transport = reassemble(db, arb, ext, error, t_s, lambda i: bytes(frames[i].data))
    for i, f in sorted([*deferred, *((g.row, g.frame) for g in groups)], key=itemgetter(0)):
        if take(i, f) is not None and not isinstance(f, Reassembled):
            accepted[i] = True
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
        transport=transport,
    )
    series: dict[str, MessageSeries] = {}
    for m in db.messages:
        rows, values_list = decoded[m.name]
        index = np.array(rows, dtype=np.int64)
        signals: dict[str, np.ndarray] = {}
        for sig in m.signals:
            dtype = np.int64 if signal_is_integer(sig) else np.float64
            signals[sig.name] = np.array([v[sig.name] for v in values_list], dtype=dtype)
        series[m.name] = MessageSeries(
            t_s=t_s[index], log_time_ns=times[index], signals=signals, payloads=payloads[m.name]
        )
    return table, series


def decode_columns(
    cols: columns.RawColumns, db: Database
) -> tuple[FrameTable, dict[str, MessageSeries]]:
    """:func:`decode_frames`, column-wise: same frame table, same series, in bulk.

    Needs :func:`bus.mcaplog.columns.supported` ``(db)``.
    """
    n = len(cols)
    messages = list(db.messages)
    codecs = message_codecs(db)
    index = np.full(n, -1, dtype=np.int64)  # message of each frame, -1: unknown id
    keys = frame_keys(cols.arbitration_id, cols.is_extended_id)  # any J1939 priority
    for j, m in enumerate(messages):
        key, ext = message_key(m)
        index[(keys == key) & (cols.is_extended_id == ext)] = j
    tick_msg = _find(db, SIM_TICK)
    tick_ns = 0 if tick_msg is None or not tick_msg.cycle_time else tick_msg.cycle_time * 10**6
    operator_side = is_follower(db, cols.arbitration_id, cols.is_extended_id)
    names = [*(m.name for m in messages), ""]
    candidate = (index >= 0) & ~cols.is_error_frame & ~cols.is_remote_frame
    faults = columns.max_counter_faults(db)
    accepted = np.zeros(n, dtype=bool)
    is_tick = np.zeros(n, dtype=bool)
    tick_number = np.zeros(n, dtype=np.int64)
    found: dict[str, tuple[np.ndarray, dict[str, np.ndarray], dict[int, bytes]]] = {}
    for j, m in enumerate(messages):
        if codecs[m.name].multipacket:
            continue  # decoded once the BAMs are (below)
        rows = np.flatnonzero(candidate & (index == j))
        decoded = columns.decode_message(
            db, m, cols.data[rows], cols.dlc[rows], cols.length[rows], faults
        )
        taken = rows[decoded.accepted]
        accepted[taken] = True
        found[m.name] = (taken, decoded.signals, {})
        if m.name == SIM_TICK and tick_ns:
            is_tick[taken] = True
            tick_number[taken] = decoded.signals["TickNumber"]
    t_s = _sim_times(cols.log_time_ns, tick_number, is_tick, operator_side, tick_ns)
    length = cols.length
    groups, transport = reassemble(
        db,
        cols.arbitration_id,
        cols.is_extended_id,
        cols.is_error_frame,
        t_s,
        lambda i: bytes(cols.data[i, : length[i]]),
    )
    for j, m in enumerate(messages):
        if codecs[m.name].multipacket:
            rows = np.flatnonzero(candidate & (index == j))
            found[m.name] = _decode_with_groups(db, m, cols, rows, groups, faults, accepted)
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
        transport=transport,
    )
    series: dict[str, MessageSeries] = {}
    for m in messages:
        taken, signals, payloads = found.get(m.name, (np.zeros(0, dtype=np.int64), {}, {}))
        series[m.name] = MessageSeries(
            t_s=t_s[taken], log_time_ns=cols.log_time_ns[taken], signals=signals, payloads=payloads
        )
    return table, series


def _decode_with_groups(
    db: Database,
    m: DbcMessage,
    cols: columns.RawColumns,
    rows: np.ndarray,
    groups: list[Group],
    faults: int,
    accepted: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[int, bytes]]:
    """Decode the frames ``rows`` of multi-packet message ``m`` together with the groups
    reassembled for it, each at its last TP.DT's place, as the codec takes them: a group
    longer than the frame is its first ``length`` bytes (:class:`bus.codec.Parser`).
    Marks the frames taken in ``accepted``; returns the samples' frame rows, signals and
    the whole payloads of the samples that came by BAM."""
    size = m.length
    mine = [g for g in groups if g.frame.arbitration_id == m.frame_id and len(g.frame.data) > size]
    k = len(mine)
    heads = np.zeros((k, cols.data.shape[1]), dtype=np.uint8)
    for r, g in enumerate(mine):
        heads[r, :size] = np.frombuffer(bytes(g.frame.data[:size]), dtype=np.uint8)
    pos = np.concatenate([rows, np.array([g.row for g in mine], dtype=np.int64)])
    order = np.argsort(pos, kind="stable")
    pos = pos[order]
    by_bam = np.concatenate([np.zeros(len(rows), dtype=bool), np.ones(k, dtype=bool)])[order]
    decoded = columns.decode_message(
        db,
        m,
        np.concatenate([cols.data[rows], heads])[order],
        np.concatenate([cols.dlc[rows], np.full(k, size, dtype=np.uint8)])[order],
        np.concatenate([cols.length[rows], np.full(k, size, dtype=np.int64)])[order],
        faults,
    )
    accepted[pos[decoded.accepted & ~by_bam]] = True
    taken = pos[decoded.accepted]
    whole = {g.row: bytes(g.frame.data) for g in mine}
    payloads = {
        s: whole[int(row)]
        for s, (row, bam) in enumerate(
            zip(taken.tolist(), by_bam[decoded.accepted].tolist(), strict=True)
        )
        if bam
    }
    return taken, decoded.signals, payloads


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


def load_log(path: str | os.PathLike[str], trust_dbc: str | None = None) -> DecodedLog:
    """Load and decode a loaderbus MCAP log with the DBC stored in it (see module doc),
    or with ``trust_dbc`` (DBC text the user vouches for: ``--trust-dbc FILE``) instead.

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
    try:
        dbc_text = stored_dbc_text(contents) if trust_dbc is None else trust_dbc
        db = database_from_text(dbc_text)
        config = stored_config(contents)
    except LogFormatError as exc:
        raise LogFormatError(f"{path}: {exc}") from None
    except Exception as exc:  # cantools raises many kinds, none of them ours
        detail = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise LogFormatError(
            f"{path}: the DBC stored in the log does not parse ({detail})"
        ) from None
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
        config=config,
        frames=table,
        messages=series,
        complete=contents.complete,
        events=stored_events(contents),
    )
