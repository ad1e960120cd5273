"""Crash safety: truncated logs read up to their last chunk; recover finalises them."""

from __future__ import annotations

import os
import signal
import struct
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
from helpers.processes import run, running
from mcap.reader import make_reader
from test_mcap_log import session_frames, write_log

from bus.mcaplog.reader import LogFormatError, iter_frames, load_log
from bus.mcaplog.recover import recover
from bus.mcaplog.schema import DBC_ATTACHMENT, RAW_TOPIC
from bus.mcaplog.writer import McapLogWriter
from bus.transports import close_bus, open_bus
from bus.transports.hub import Hub
from loaderbus.commands.recover import lost_lines


@pytest.fixture(scope="module")
def full_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("recover") / "full.mcap"
    write_log(path, session_frames(400), chunk_size=8 * 1024)
    return path


def _same_prefix(part: Path, full: Path) -> int:
    """Assert that the frames of ``part`` are the first frames of ``full``; their count."""
    a, b = load_log(part).frames, load_log(full).frames
    n = len(a)
    assert n <= len(b)
    np.testing.assert_array_equal(a.log_time_ns, b.log_time_ns[:n])
    np.testing.assert_array_equal(a.data, b.data[:n])
    np.testing.assert_array_equal(a.arbitration_id, b.arbitration_id[:n])
    return n


@pytest.mark.parametrize("fraction", [0.02, 0.2, 0.5, 0.77, 0.93, 0.999])
def test_a_truncated_log_reads_up_to_its_last_chunk(
    tmp_path: Path, full_log: Path, fraction: float
) -> None:
    data = full_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017 - mcap's own reader fails
        list(make_reader(f).iter_messages())
    if fraction < 0.05:  # cut inside the stored DBC: not decodable, still recoverable
        with pytest.raises(LogFormatError, match="no DBC"):
            load_log(cut)
        assert recover(cut, tmp_path / "fixed.mcap").messages == 0
        return
    decoded = load_log(cut)
    assert not decoded.complete
    n = _same_prefix(cut, full_log)
    assert n > 0
    assert sum(1 for _ in iter_frames(cut)) == n

    fixed = tmp_path / "fixed.mcap"
    report = recover(cut, fixed)
    assert not report.complete and report.error
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == report.messages
        assert sum(1 for _ in reader.iter_messages()) == report.messages
        assert any(a.name == DBC_ATTACHMENT for a in reader.iter_attachments())
    fixed_log = load_log(fixed)
    assert fixed_log.complete
    assert len(fixed_log.frames) == n
    raw_topic_count = sum(1 for _ in iter_frames(fixed))
    assert raw_topic_count == n


def test_recovering_a_complete_log_keeps_everything(tmp_path: Path, full_log: Path) -> None:
    fixed = tmp_path / "same.mcap"
    report = recover(full_log, fixed)
    assert report.complete and report.error is None
    with open(full_log, "rb") as f:
        original = make_reader(f).get_summary()
    assert original is not None and original.statistics is not None
    assert report.messages == original.statistics.message_count
    a, b = load_log(full_log), load_log(fixed)
    np.testing.assert_array_equal(a.frames.data, b.frames.data)
    assert a.config == b.config and a.dbc_text == b.dbc_text


def test_recover_refuses_what_is_not_mcap(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not a readable MCAP"):
        recover(junk, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def test_an_open_log_is_readable_after_each_flush(tmp_path: Path) -> None:
    """The file of a live writer holds every frame up to its last flush (by count, by time)."""
    now = [0.0]
    frames = session_frames(200, bad=False)
    path = tmp_path / "live.mcap"
    writer = McapLogWriter(
        path,
        chunk_size=10**7,
        flush_every=500,
        flush_interval_s=1.0,
        background_flush=False,
        clock=lambda: now[0],
    )
    try:
        for f in frames[:1234]:
            writer(f)
        snapshot = tmp_path / "snap.mcap"
        snapshot.write_bytes(path.read_bytes())
        assert len(load_log(snapshot).frames) == 1000  # flushed at 500 and 1000 frames
        for f in frames[1234:1240]:
            writer(f)
        now[0] = 1.5  # a second and a half later: the next frame flushes by time
        writer(frames[1240])
        snapshot.write_bytes(path.read_bytes())
        assert len(load_log(snapshot).frames) == 1241
    finally:
        writer.stop()
    assert load_log(path).complete


def test_the_background_flush_covers_quiet_periods(tmp_path: Path) -> None:
    path = tmp_path / "quiet.mcap"
    writer = McapLogWriter(path, flush_every=10**6, flush_interval_s=0.05)
    try:
        for f in session_frames(3, bad=False):
            writer(f)
        sent = writer.stats.frames
        deadline = time.monotonic() + 10.0
        seen = 0
        while seen < sent and time.monotonic() < deadline:
            time.sleep(0.02)
            snapshot = tmp_path / "snap.mcap"
            snapshot.write_bytes(path.read_bytes())
            seen = len(load_log(snapshot).frames)
        assert seen == sent
    finally:
        writer.stop()


def _index_frame(i: int) -> can.Message:
    """Frame i of the kill test: an id the DBC does not know, the index in the data."""
    return can.Message(arbitration_id=0x1ABCDE00, data=struct.pack("<Q", i))


def test_sigkilled_logger_loses_at_most_about_a_second(tmp_path: Path, hub: Hub) -> None:
    out = tmp_path / "killed.mcap"
    ready = tmp_path / "ready"
    cmd = [sys.executable, "-m", "loaderbus.cli", "log", "-o", str(out), "--ready-file", str(ready)]
    cmd += ["-i", "remote", "-c", hub.channel]
    bus = open_bus(hub.spec)
    sent_at: list[float] = []
    try:
        with running(cmd) as proc:
            deadline = time.monotonic() + 60
            while not ready.exists():
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                assert time.monotonic() < deadline, "logger never became ready"
                time.sleep(0.02)
            start = time.monotonic()
            while time.monotonic() - start < 3.0:
                bus.send(_index_frame(len(sent_at)))
                sent_at.append(time.monotonic())
                time.sleep(0.002)
            killed_at = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            assert proc.returncode == -signal.SIGKILL
    finally:
        close_bus(bus)
    fixed = tmp_path / "fixed.mcap"
    result = run(
        [sys.executable, "-m", "loaderbus.cli", "recover", str(out), "-o", str(fixed)], timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "recovered" in result.stdout
    got = [struct.unpack("<Q", bytes(m.data))[0] for m in iter_frames(fixed)]
    assert got == list(range(len(got))), "recovered frames are not a gap-free prefix"
    must_have = sum(1 for t in sent_at if t < killed_at - 1.0)
    assert must_have > 500
    assert len(got) >= must_have, f"lost {len(sent_at) - len(got)} of {len(sent_at)} frames"
    with open(fixed, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert topics == {RAW_TOPIC}


def test_damage_in_the_middle_keeps_every_intact_chunk_after_it(
    tmp_path: Path, full_log: Path
) -> None:
    data = bytearray(full_log.read_bytes())
    # a chunk in the middle of the file: flip bytes inside its compressed records
    starts = [i for i in range(8, len(data) - 9) if data[i] == 0x06]
    chunk_starts = []
    for i in starts:
        (length,) = struct.unpack_from("<Q", data, i + 1)
        if 40 < length < len(data) - i:
            chunk_starts.append(i)
    middle = chunk_starts[len(chunk_starts) // 2]
    for k in range(60, 70):
        data[middle + k] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    report = recover(broken, tmp_path / "fixed.mcap")
    full = load_log(full_log)
    fixed = load_log(tmp_path / "fixed.mcap")
    assert len(report.lost) == 1
    before, after, skipped = report.lost[0]
    assert before is not None and after is not None and before < after and skipped > 0
    # everything outside the lost stretch is kept, bit for bit: the full log less one
    # contiguous run of frames, the run within the reported log-time range
    n, m = len(full.frames), len(fixed.frames)
    assert 0.8 * n < m < n
    a = int(np.argmax(fixed.frames.log_time_ns != full.frames.log_time_ns[:m]))
    b = a + (n - m)
    np.testing.assert_array_equal(fixed.frames.data[:a], full.frames.data[:a])
    np.testing.assert_array_equal(fixed.frames.data[a:], full.frames.data[b:])
    lost_times = full.frames.log_time_ns[a:b]
    assert before <= lost_times.min() and lost_times.max() <= after
    assert "lost" in lost_lines(report)[0]
