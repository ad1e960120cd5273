"""Bulk log reading: the column-wise decoder and the fast MCAP scan against the reference.

The reference is the per-frame path: mcap's own ``StreamReader`` (``iter_records``), every
raw record through ``frame_from_json`` and the codec's ``Parser`` (``decode_frames``).
``load_log`` must give exactly the same frame table and series (values and dtypes), on a
real session log, on logs with corrupted frames, and on truncated files.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from helpers.lockstep import model_session_frames
from mcap.records import Attachment, Channel
from mcap.records import Message as McapMessage
from test_mcap_log import write_log

from bus import e2e
from bus.codec import Parser
from bus.mcaplog import columns
from bus.mcaplog.reader import (
    Contents,
    DecodedLog,
    FrameTable,
    MessageSeries,
    ReadStatus,
    database_from_text,
    decode_frames,
    iter_frames,
    iter_records,
    load_log,
    read_contents,
    stored_dbc_text,
)
from bus.mcaplog.schema import RAW_TOPIC, frame_from_json
from dbc import contract

SIM_S = 12.0


@pytest.fixture(scope="module")
def session() -> list[can.Message]:
    """The frames of a real lock-step session (plant and operator models)."""
    return model_session_frames(SIM_S)


def reference(path: Path) -> tuple[FrameTable, dict[str, MessageSeries], bool]:
    """The per-frame path: mcap's StreamReader, frame_from_json, the codec's Parser."""
    raw: set[int] = set()
    frames: list[can.Message] = []
    times: list[int] = []
    status = ReadStatus()
    contents = Contents()
    for rec in iter_records(path, status):
        if isinstance(rec, Channel) and rec.topic == RAW_TOPIC:
            raw.add(rec.id)
        elif isinstance(rec, McapMessage) and rec.channel_id in raw:
            frames.append(frame_from_json(rec.data))
            times.append(rec.log_time)
        elif isinstance(rec, Attachment):
            contents.attachments.append(rec)
    db = database_from_text(stored_dbc_text(contents))
    table, series = decode_frames(frames, db, times)
    return table, series, status.complete


def assert_same(got: DecodedLog, want: tuple[FrameTable, dict[str, MessageSeries], bool]) -> None:
    table, series, complete = want
    assert got.complete == complete
    for name in ("log_time_ns", "t_s", "arbitration_id", "is_extended_id", "dlc", "data"):
        a, b = getattr(got.frames, name), getattr(table, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    for name in ("is_rx", "accepted"):
        np.testing.assert_array_equal(getattr(got.frames, name), getattr(table, name))
    assert got.frames.name == table.name
    assert got.frames.channel == table.channel
    assert got.messages.keys() == series.keys()
    for msg, s in series.items():
        g = got.messages[msg]
        np.testing.assert_array_equal(g.t_s, s.t_s, err_msg=msg)
        np.testing.assert_array_equal(g.log_time_ns, s.log_time_ns, err_msg=msg)
        assert g.signals.keys() == s.signals.keys(), msg
        for sig, values in s.signals.items():
            assert g.signals[sig].dtype == values.dtype, (msg, sig)
            np.testing.assert_array_equal(g.signals[sig], values, err_msg=f"{msg}.{sig}")


def test_a_real_session_log_decodes_as_frame_by_frame(tmp_path: Path, session: list) -> None:
    path = tmp_path / "session.mcap"
    write_log(path, session)
    got = load_log(path)
    assert_same(got, reference(path))
    known = np.array([n != "" for n in got.frames.name])
    assert known.sum() > 0.99 * len(known)  # all but the address claims are DBC frames
    assert got.frames.accepted[known].all()  # a clean session: every frame taken
    pose_t = got.messages["VEHICLE_POSE"].t_s  # one pose per tick, on the tick's time
    np.testing.assert_allclose(np.diff(pose_t), contract.tick_period_s(), rtol=1e-9)
    assert pose_t[0] == 0.0 and pose_t[-1] == pytest.approx(SIM_S)


def _protect(data_id: int, data: bytearray, counter: int) -> None:
    data[1] = (data[1] & 0xF0) | counter
    data[0] = e2e.crc8_profile1(data_id, data)


def corrupt(frames: list[can.Message], seed: int) -> list[can.Message]:  # noqa: C901 - a branch per kind
    """A copy of ``frames`` with every kind of bad frame the codec knows, at random.

    Bad CRC (single and in bursts that drive the fault level to its maximum), counter
    jumps, repeats and the invalid counter 15 with a right CRC, wrong DLC, short and long
    payloads, unknown ids, error and remote frames, out-of-range values with a right CRC.
    """
    db = contract.load_database()
    by_id = {(m.frame_id, m.is_extended_frame): m for m in db.messages}
    rng = np.random.default_rng(seed)
    out: list[can.Message] = []
    for f in frames:
        msg = by_id.get((f.arbitration_id, f.is_extended_id))
        if msg is None:  # J1939 network management: kept as it is
            out.append(f)
            continue
        data_id = contract.e2e_data_id(msg)
        data = bytearray(f.data)
        kind = rng.integers(0, 40)
        g = can.Message(
            timestamp=f.timestamp,
            arbitration_id=f.arbitration_id,
            is_extended_id=f.is_extended_id,
            data=data,
            dlc=len(data),
            is_rx=bool(rng.integers(0, 2)),
            channel=f.channel,
        )
        if data_id and kind == 0:  # bad CRC
            data[0] ^= 1 << int(rng.integers(0, 8))
        elif data_id and kind == 1:  # a burst of bad CRCs: the fault level saturates
            for _ in range(int(rng.integers(4, 8))):
                bad = bytearray(data)
                bad[int(rng.integers(1, 8))] ^= 0x10
                out.append(can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id,
                                       data=bad, dlc=8))  # fmt: skip
        elif data_id and kind == 2:  # counter jump, CRC right
            _protect(data_id, data, (data[1] + int(rng.integers(2, 14))) % 15)
        elif data_id and kind == 3:  # invalid counter 15, CRC right
            _protect(data_id, data, 15)
        elif data_id and kind == 4:  # repeated frame (same counter twice)
            out.append(can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id,
                                   data=bytes(data), dlc=8))  # fmt: skip
        elif kind == 5:  # DLC says something else than the payload
            g.dlc = int(rng.integers(0, 8))
        elif kind == 6:  # short payload, DLC agrees
            g.data = data[: int(rng.integers(0, 8))]
            g.dlc = len(g.data)
        elif kind == 7:  # unknown id
            g.arbitration_id = int(rng.integers(0x100, 0x700))
            g.is_extended_id = False
        elif kind == 8:
            g.is_error_frame = True
        elif kind == 9:
            g.is_remote_frame = True
        elif kind == 10:  # all data bits set: many signals beyond their DBC maximum
            for i in range(2 if data_id else 0, 8):
                data[i] = 0xFF
            if data_id:
                _protect(data_id, data, data[1] & 0x0F)
        elif kind == 11:  # a long (CAN FD sized) payload
            g.data = bytes(data) + b"\x00" * 4
            g.dlc = len(g.data)
        out.append(g)
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_corrupted_logs_decode_as_frame_by_frame(
    tmp_path: Path, session: list[can.Message], seed: int
) -> None:
    bad = corrupt(session, seed)
    parser = Parser()
    for f in bad:
        parser.update(round(f.timestamp * 1e9), f)
    total = parser.stats.total
    for kind in ("bad_crc", "bad_counter", "bad_length", "out_of_range", "unknown_id", "ignored"):
        assert total[kind] > 0, kind  # every kind of bad frame is in the log
    saturated = [n for n in parser.names if parser.stats.messages[n]["bad_crc"] >= 5]
    assert saturated  # bursts drove some fault level to the maximum
    path = tmp_path / "bad.mcap"
    write_log(path, bad)
    got = load_log(path)
    assert_same(got, reference(path))
    assert got.frames.accepted.sum() == total["accepted"]
    assert 0 < total["accepted"] < len(bad)


def test_the_fault_level_holds_back_a_counter_jump(tmp_path: Path) -> None:
    """At a high fault level a counter jump is refused; at level 0 it is taken (codec)."""
    from bus.codec import Packer

    tick = contract.load_database().get_message_by_name(contract.SIM_TICK)
    data_id = contract.e2e_data_id(tick)
    assert data_id
    template = Packer().pack(contract.SIM_TICK, {"TickNumber": 7, "SimTime": 0.14})
    frames: list[can.Message] = []

    def add(counter: int, crc_ok: bool = True) -> None:
        data = bytearray(template.data)
        e2e.protect(data_id, data, counter)
        if not crc_ok:
            data[0] ^= 0xFF
        stamp = 1.0 + 0.01 * len(frames)
        frames.append(can.Message(timestamp=stamp, arbitration_id=tick.frame_id, data=data))

    for counter in (0, 1, 2, 9, 10):  # 9: a jump at level 0 (-> 1), taken
        add(counter)
    for _ in range(4):  # four bad CRCs: level 4
        add(11, crc_ok=False)
    add(2)  # a jump at level 4 -> 5: refused
    for counter in (3, 4, 5):  # good ones: 4, 3, 2 -> taken again
        add(counter)
    path = tmp_path / "jump.mcap"
    write_log(path, frames)
    got = load_log(path)
    assert_same(got, reference(path))
    assert got.frames.accepted.tolist() == [True] * 5 + [False] * 5 + [True] * 3


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_fast_scan_reads_what_mcaps_reader_reads(
    tmp_path: Path, session: list[can.Message], compression: str
) -> None:
    """Cut anywhere (inside chunks, on chunk boundaries, in the summary): same records."""
    full = tmp_path / "full.mcap"
    write_log(full, session[:3000], chunk_size=4 * 1024, compression=compression)
    data = full.read_bytes()
    cuts = sorted({*np.linspace(0, len(data), 23).astype(int).tolist(), len(data) - 1})
    for cut in cuts:
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        status = ReadStatus()
        want = [r for r in iter_records(part, status) if isinstance(r, McapMessage)]
        got = read_contents(part)
        assert got.complete == status.complete, cut
        assert [(m.channel_id, m.sequence, m.log_time, m.publish_time) for m in got.messages] == [
            (m.channel_id, m.sequence, m.log_time, m.publish_time) for m in want
        ], cut
        assert [bytes(m.data) for m in got.messages] == [bytes(m.data) for m in want], cut
        assert (got.status.error is None) == (status.error is None), cut
        raw = [m for m in want if got.channels[m.channel_id].topic == RAW_TOPIC]
        assert [f.data for f in iter_frames(part)] == [frame_from_json(m.data).data for m in raw]
    assert read_contents(full).complete


def test_a_damaged_chunk_ends_the_readable_part_as_in_mcaps_reader(
    tmp_path: Path, session: list[can.Message]
) -> None:
    full = tmp_path / "full.mcap"
    write_log(full, session[:2000], chunk_size=4 * 1024, compression="none")
    data = bytearray(full.read_bytes())
    inside = data.index(b'"arbitration_id"', len(data) // 2)  # uncompressed: chunk text
    data[inside + 3] ^= 0x01  # a payload byte inside some chunk: its CRC fails
    part = tmp_path / "damaged.mcap"
    part.write_bytes(bytes(data))
    status = ReadStatus()
    want = [r for r in iter_records(part, status) if isinstance(r, McapMessage)]
    got = read_contents(part)
    assert not got.complete and not status.complete
    assert len(got.messages) == len(want) > 0
    assert "crc" in (got.status.error or "").lower()


def test_crc_columns_equal_the_codec_crc() -> None:
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, size=(500, 8), dtype=np.uint8)
    for data_id in (0x123, 0xFF10, 0x0001):
        want = [e2e.crc8_profile1(data_id, bytes(row)) for row in data]
        assert columns.crc8_columns(data_id, data).tolist() == want
    zeros = np.zeros((2, 8), dtype=np.uint8)
    zeros[1, 1] = 1  # the published E2E Profile 1 vector: counter 0 -> 0xCC, 1 -> 0x91
    assert columns.crc8_columns(0x123, zeros).tolist() == [0xCC, 0x91]


LAYOUT_DBC = """VERSION ""
BU_: A
BO_ 256 MIXED: 8 A
 SG_ IntelSigned : 3|13@1- (0.5,-3) [-1000|1000] "u" A
 SG_ MotorolaSigned : 23|12@0- (0.25,0) [-512|511.75] "v" A
 SG_ MotorolaUnsigned : 39|9@0+ (2,10) [10|800] "w" A
 SG_ IntelEnum : 48|3@1+ (1,0) [0|7] "" A
 SG_ IntelHigh : 51|13@1+ (0.001,-4) [-4|4.191] "x" A
BO_ 257 SHORT: 3 A
 SG_ Wide : 0|17@1- (1,-100) [-50000|50000] "" A
 SG_ Top : 23|7@0+ (1,0) [0|127] "" A
VAL_ 256 IntelEnum 0 "Zero" 3 "Three" ;
"""


def test_bit_extraction_equals_cantools_for_any_layout() -> None:
    """Intel and Motorola, signed and unsigned, scaled, short frames: as cantools decodes."""
    db = cantools.database.load_string(LAYOUT_DBC, database_format="dbc")
    rng = np.random.default_rng(11)
    for msg in db.messages:
        n = 400
        data = np.zeros((n, 8), dtype=np.uint8)
        data[:, : msg.length] = rng.integers(0, 256, size=(n, msg.length), dtype=np.uint8)
        length = np.full(n, msg.length, dtype=np.int64)
        got = columns.decode_message(db, msg, data, length.astype(np.uint8), length, 5)
        want = [msg.decode(bytes(row[: msg.length]), decode_choices=False) for row in data]
        assert got.accepted.all()  # a value out of range never refuses the frame
        some_out = False
        for sig in msg.signals:
            expected: list[Any] = []
            last: Any = None
            for values in want:
                v: Any = values[sig.name]
                if sig.minimum - 1e-9 <= v <= sig.maximum + 1e-9:
                    last = v
                else:  # unavailable: the last good value holds (physical 0 before one)
                    some_out = True
                    v = last if last is not None else got.signals[sig.name][0]
                expected.append(v)
            if last is not None and expected[0] == want[0][sig.name]:
                assert got.signals[sig.name].tolist() == expected, sig.name
            else:  # the first frame's value was out of range: compare from the first good
                first = next(
                    i
                    for i, w in enumerate(want)
                    if sig.minimum - 1e-9 <= w[sig.name] <= sig.maximum + 1e-9
                )
                assert got.signals[sig.name].tolist()[first:] == expected[first:], sig.name
        assert some_out  # the layouts do produce out-of-range values


def test_frames_of_the_wrong_length_are_refused_before_decoding() -> None:
    db = cantools.database.load_string(LAYOUT_DBC, database_format="dbc")
    msg = db.get_message_by_name("SHORT")
    data = np.zeros((4, 8), dtype=np.uint8)
    data[:, 0] = 5  # Wide raw 5: -95
    dlc = np.array([3, 3, 2, 8], dtype=np.uint8)
    length = np.array([3, 4, 3, 8], dtype=np.int64)
    got = columns.decode_message(db, msg, data, dlc, length, 5)
    assert got.accepted.tolist() == [True, False, False, False]
    assert got.signals["Wide"].tolist() == [-95]


def test_the_lean_writer_writes_the_same_file_as_the_reference_path(
    tmp_path: Path, session: list[can.Message], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Lean add_message, formatted raw JSON, codec-layout decoding: same bytes as mcap's
    Writer.add_message, json.dumps and cantools' decode."""
    from mcap.writer import Writer

    from bus.mcaplog import schema, writer

    frames = corrupt(session[:4000], seed=5)  # bad frames too: rejected, unknown, remote

    def write(path: Path) -> bytes:
        write_log(path, frames, chunk_size=8 * 1024, background_flush=False, clock=lambda: 0.0)
        return path.read_bytes()

    fast = write(tmp_path / "fast.mcap")
    monkeypatch.setattr(writer._Writer, "add_message", Writer.add_message)
    monkeypatch.setattr(writer, "frame_to_json", schema.frame_to_json_reference)
    monkeypatch.setattr(schema.DecodedJson, "__call__", schema.DecodedJson.reference)
    slow = write(tmp_path / "slow.mcap")
    assert len(fast) > 100_000
    assert fast == slow


def _odd_frames() -> list[can.Message]:
    rng = np.random.default_rng(3)
    out = []
    stamps: list[Any] = [0.0, 1e-7, 1_800_000_000.123456, 12, float("nan"), float("inf"), -0.5]
    channels: list[Any] = [None, "", "vcan0", 'we"ird\\name', "ümlaut", 3]
    for i in range(60):
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 9)), dtype=np.uint8))
        out.append(
            can.Message(
                timestamp=stamps[i % len(stamps)],
                arbitration_id=int(rng.integers(0, 0x1FFFFFFF)),
                is_extended_id=bool(i % 2),
                data=data,
                dlc=len(data),
                is_rx=bool(i % 3),
                channel=channels[i % len(channels)],
                is_remote_frame=i % 7 == 0,
                is_error_frame=i % 11 == 0,
                is_fd=i % 13 == 0,
                check=False,
            )
        )
    return out


def test_raw_records_are_what_json_dumps_writes() -> None:
    from bus.mcaplog.schema import frame_to_json, frame_to_json_reference

    for f in _odd_frames():
        assert frame_to_json(f) == frame_to_json_reference(f), f


@pytest.mark.parametrize("dbc_text", ["project", LAYOUT_DBC])
def test_decoded_records_are_what_cantools_and_json_dumps_write(dbc_text: str) -> None:
    from bus.mcaplog.schema import DecodedJson

    db = (
        contract.load_database()
        if dbc_text == "project"
        else cantools.database.load_string(dbc_text, database_format="dbc")
    )
    rng = np.random.default_rng(5)
    for msg in db.messages:
        encode = DecodedJson(msg)
        for _ in range(200):
            data = bytes(rng.integers(0, 256, size=msg.length, dtype=np.uint8))
            assert encode(data) == encode.reference(data), (msg.name, data.hex())


@pytest.mark.parametrize("layout", ["unchunked", "no-message-index", "channel-mid-chunk"])
def test_the_fast_scan_reads_other_mcap_layouts_as_mcaps_reader(
    tmp_path: Path, layout: str
) -> None:
    """Top-level messages, chunks without message index, a channel defined mid-chunk."""
    from mcap.writer import IndexType, Writer

    path = tmp_path / f"{layout}.mcap"
    with open(path, "wb") as f:
        w = Writer(
            f,
            chunk_size=2048,
            use_chunking=layout != "unchunked",
            index_types=IndexType.NONE if layout == "no-message-index" else IndexType.ALL,
        )
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        first = w.register_channel(RAW_TOPIC, "json", sid)
        for i in range(400):
            if i == 250:  # a second raw channel and a foreign one, registered mid-stream
                second = w.register_channel(RAW_TOPIC, "json", sid)
                other = w.register_channel("/other", "json", sid)
            channel = first if i < 250 else (second, other)[i % 2]
            w.add_message(channel, 10 * i, b'{"i":%d}' % i, 10 * i + 1, i)
        w.finish()
    data = path.read_bytes()
    for cut in sorted({*np.linspace(8, len(data), 17).astype(int).tolist()}):
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        status = ReadStatus()
        records = list(iter_records(part, status))
        topics = {r.id: r.topic for r in records if isinstance(r, Channel)}
        want = [
            (m.channel_id, m.sequence, m.log_time, m.publish_time, bytes(m.data))
            for m in records
            if isinstance(m, McapMessage) and topics[m.channel_id] == RAW_TOPIC
        ]
        got = read_contents(part, topics=[RAW_TOPIC])
        assert got.complete == status.complete, cut
        assert [
            (m.channel_id, m.sequence, m.log_time, m.publish_time, bytes(m.data))
            for m in got.messages
        ] == want, cut
    assert len(read_contents(path, topics=[RAW_TOPIC]).messages) == 250 + 75


def _dup_direction(rec: bytes, i: int) -> bytes:
    return rec[:-1] + b',"direction":"tx"}'  # a repeated key: the last one counts


def _spaced(rec: bytes, i: int) -> bytes:
    return json.dumps(json.loads(rec), indent=1).encode()


def _reordered(rec: bytes, i: int) -> bytes:
    return json.dumps(dict(reversed(json.loads(rec).items()))).encode()


def _brace_channel(rec: bytes, i: int) -> bytes:
    value = json.loads(rec)
    value["channel"] = "x" if i % 3 else "bus{1}"
    return json.dumps(value, separators=(",", ":")).encode()


def _bracket_timestamp(rec: bytes, i: int) -> bytes:
    value = json.loads(rec)
    if i % 5 == 0:
        value["extra"] = [1, {"a": "}"}]
    return json.dumps(value, separators=(",", ":")).encode()


@pytest.mark.parametrize(
    "rewrite", [_dup_direction, _spaced, _reordered, _brace_channel, _bracket_timestamp]
)
def test_raw_records_in_other_layouts_decode_as_frame_by_frame(
    tmp_path: Path, session: list[can.Message], rewrite: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Valid JSON records not in the writer's layout (as another writer may leave them)."""
    from bus.mcaplog import schema, writer

    count = [0]

    def foreign(msg: can.Message) -> bytes:
        count[0] += 1
        return rewrite(schema.frame_to_json(msg), count[0])

    monkeypatch.setattr(writer, "frame_to_json", foreign)
    path = tmp_path / "foreign.mcap"
    write_log(path, corrupt(session[:3000], seed=9))
    got = load_log(path)
    assert_same(got, reference(path))
    if rewrite is _dup_direction:
        assert not got.frames.is_rx.any()
