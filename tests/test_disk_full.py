"""A full disk is "disk full", never "bus lost", and the log is still finalised: the
logger keeps a small reserve beside the file and frees it to finish."""

from __future__ import annotations

import errno
import threading
from pathlib import Path
from typing import Any

import can
import pytest
from test_mcap_log import session_frames

from bus.mcaplog.reader import load_log
from bus.mcaplog.writer import DiskFull, McapLogWriter
from loaderbus.command import error_line
from loaderbus.commands import log as log_command


class _Bus:
    """Hands out frames, then nothing."""

    def __init__(self, frames: list[can.Message]) -> None:
        self.frames = list(frames)
        self.channel_info = "test"

    def recv(self, timeout: float = 0.0) -> can.Message | None:
        return self.frames.pop(0) if self.frames else None


def _fill_disk_after(writer: McapLogWriter, flushes: int) -> None:
    """The disk fills after ``flushes`` successful flushes of the open chunk."""
    real = writer._writer.flush
    count = {"n": 0}

    def flush() -> Any:
        count["n"] += 1
        if count["n"] > flushes:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real()

    writer._writer.flush = flush  # type: ignore[method-assign]


def test_a_full_disk_stops_the_log_as_disk_full_and_the_file_is_finalised(
    tmp_path: Path,
) -> None:
    path = tmp_path / "bus.mcap"
    writer = McapLogWriter(path, flush_every=50, background_flush=False)
    reserve = path.with_name(".bus.mcap.reserve")
    assert reserve.stat().st_size > 0  # room held for finalising
    _fill_disk_after(writer, flushes=3)
    frames = session_frames(40)
    with pytest.raises(DiskFull) as err:
        log_command._pump(_Bus(frames), [writer], threading.Event(), None, writer)
    line = error_line(err.value)
    assert line.startswith("disk full: ") and "bus lost" not in line
    assert not reserve.exists()  # freed to finish in
    writer.stop()
    decoded = load_log(path)
    assert decoded.complete  # finalised: summary and footer
    assert 0 < len(decoded.frames) < len(frames)


def test_other_write_errors_are_not_taken_for_a_full_disk(tmp_path: Path) -> None:
    writer = McapLogWriter(tmp_path / "bus.mcap", flush_every=1, background_flush=False)

    def broken() -> None:
        raise OSError(errno.EIO, "Input/output error")

    writer._writer.flush = broken  # type: ignore[method-assign]
    try:
        with pytest.raises(OSError, match="Input/output"):
            writer.on_message_received(session_frames(1)[0])
        assert writer.disk_full is None
    finally:
        writer._writer.flush = lambda: None  # type: ignore[method-assign]
        writer.stop()
