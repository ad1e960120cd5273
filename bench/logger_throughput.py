"""MCAP logger throughput: frames/s written (raw + decoded), read back and recovered.

The frames are a real lock-step session (plant and operator in one process,
``loaderbus.session.run_session``), so the mix of messages, the E2E checks and the decoding
are those of a run. Prints frames/s and bytes/frame; asserts nothing.

    .venv/bin/python bench/logger_throughput.py [--sim-s 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import can

from bus.mcaplog.reader import (
    Contents,
    database_from_text,
    decode_frames,
    iter_frames,
    iter_records,
    load_log,
    stored_dbc_text,
)
from bus.mcaplog.recover import recover
from bus.mcaplog.writer import McapLogWriter
from loaderbus import scenario
from loaderbus.session import run_session


class _Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


def session_frames(sim_s: float) -> list[can.Message]:
    cfg = scenario.defaults()
    collect = _Collect()
    run_session(
        cfg.plant, cfg.operator, cfg.workplace, cycles=1000, max_sim_time_s=sim_s,
        listeners=[collect],
    )  # fmt: skip
    return collect.frames


def per_frame_load(path: Path) -> None:
    """The reference path load_log is checked against: mcap's StreamReader, one JSON
    record and one Parser.update at a time."""
    from mcap.records import Attachment, Channel
    from mcap.records import Message as McapMessage

    from bus.mcaplog.schema import RAW_TOPIC, frame_from_json

    raw: set[int] = set()
    contents = Contents()
    frames, times = [], []
    for rec in iter_records(path):
        if isinstance(rec, Channel) and rec.topic == RAW_TOPIC:
            raw.add(rec.id)
        elif isinstance(rec, McapMessage) and rec.channel_id in raw:
            frames.append(frame_from_json(rec.data))
            times.append(rec.log_time)
        elif isinstance(rec, Attachment):
            contents.attachments.append(rec)
    decode_frames(frames, database_from_text(stored_dbc_text(contents)), times)


def best_of(repeat: int, fn: object) -> float:
    assert callable(fn)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sim-s", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--repeat", type=int, default=3, help="best of N")
    args = parser.parse_args(argv)

    frames = session_frames(args.sim_s)
    n = len(frames)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"

        def write() -> None:
            with McapLogWriter(path, config={"bench": True}) as w:
                for f in frames:
                    w.on_message_received(f)

        t_write = best_of(args.repeat, write)
        size = path.stat().st_size
        arrived = [
            can.Message(
                timestamp=1.7e9 + i * 3e-4,  # stamped on arrival, as on the broker
                arbitration_id=f.arbitration_id,
                is_extended_id=f.is_extended_id,
                data=f.data,
                dlc=f.dlc,
            )
            for i, f in enumerate(frames)
        ]
        simulated = Path(tmp) / "simulated.mcap"

        def write_simulated() -> None:
            with McapLogWriter(simulated, config={"bench": True}, time_base="simulated") as w:
                for f in arrived:
                    w.on_message_received(f)

        t_write_sim = best_of(args.repeat, write_simulated)
        t_load = best_of(args.repeat, lambda: load_log(path))
        t_iter = best_of(args.repeat, lambda: sum(1 for _ in iter_frames(path)))
        t_reference = best_of(1, lambda: per_frame_load(path))
        fixed = Path(tmp) / "fixed.mcap"
        cut = Path(tmp) / "cut.mcap"
        cut.write_bytes(path.read_bytes()[: size * 9 // 10])
        t_recover = best_of(args.repeat, lambda: recover(cut, fixed))

    print(f"session: {n} frames over {args.sim_s:.0f} simulated s ({n / args.sim_s:.0f} frames/s)")
    print(f"write (raw + decoded, zstd, 32 KiB chunks): {n / t_write:10.0f} frames/s")
    print(f"  the same, stamped with simulated time:    {n / t_write_sim:10.0f} frames/s")
    print(f"file size: {size / n:.1f} B/frame ({size / 1024:.0f} KiB)")
    print(f"load_log (decode with the stored DBC):      {n / t_load:10.0f} frames/s")
    print(f"  per-frame reference path:                 {n / t_reference:10.0f} frames/s")
    print(f"iter_frames (raw frames only):              {n / t_iter:10.0f} frames/s")
    print(f"recover (90 % of the file, all channels):   {n * 0.9 / t_recover:10.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
