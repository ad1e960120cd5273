"""A variant's session in this process: the bus-less master (``cosim``, the default) or
two runners over an in-process virtual bus (``bus``); its frames decoded as a log."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can

import dbc
from bus.mcaplog.reader import DecodedLog, decode_frames
from bus.mcaplog.writer import McapLogWriter
from dbc import contract
from loaderbus.cosim import run_cosim
from loaderbus.session import FrameRecord, SessionResult, run_session


def _messages(frames: list[FrameRecord]) -> list[can.Message]:
    return [
        can.Message(
            arbitration_id=f.arbitration_id,
            is_extended_id=f.is_extended_id,
            data=f.data,
            timestamp=f.t_s,
        )
        for f in frames
    ]


def decoded(result: SessionResult, config: Mapping[str, Any]) -> DecodedLog:
    """A session's frames decoded with the contract, as its log would be read back."""
    table, series = decode_frames(_messages(result.frames), contract.load_database())
    return DecodedLog(dbc.dbc_text(), dict(config), table, series)


def write_log(result: SessionResult, config: Mapping[str, Any], path: Path) -> None:
    """The session's frames as an MCAP log (as ``loaderbus run`` writes it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = McapLogWriter(path, config=dict(config), background_flush=False)
    try:
        for msg in _messages(result.frames):
            writer.on_message_received(msg)
    finally:
        writer.stop()


def _run(task: Mapping[str, Any], over_bus: bool) -> tuple[DecodedLog, dict[str, float]]:
    cfg = task["config"]
    run = run_session if over_bus else run_cosim
    result = run(
        cfg["plant"],
        cfg["operator"],
        cfg["workplace"],
        cycles=int(task["cycles"]),
        max_sim_time_s=float(task["max_time"]),
    )
    if task.get("log"):
        write_log(result, cfg, Path(task["log"]))
    log = decoded(result, cfg)
    ends = [float(m.t_s[-1]) for m in log.messages.values() if len(m.t_s)]
    session = {
        "sim_time_s": max(ends, default=0.0),  # as for a log read back
        "cycles_completed": float(result.status.cycle_count),
        "ticks": float(result.ticks),
        "frames": float(len(result.frames)),
    }
    return log, session


def run_cosim_task(task: Mapping[str, Any]) -> tuple[DecodedLog, dict[str, float]]:
    """The bus-less co-simulation master (:func:`loaderbus.cosim.run_cosim`)."""
    return _run(task, over_bus=False)


def run_bus_task(task: Mapping[str, Any]) -> tuple[DecodedLog, dict[str, float]]:
    """Over an in-process virtual bus (:func:`loaderbus.session.run_session`)."""
    return _run(task, over_bus=True)
