"""Replaying a logged session: onto a bus, and open-loop into a fresh plant.

:func:`select_frames` picks logged frames by sending node (the senders in the DBC stored
in the log) or by message; :func:`replay` sends them onto any bus with the original
timing (scaled by ``speed``) or back to back.

:func:`verify` is the open-loop check: it feeds the logged operator-side frames into a
fresh plant ECU (``plant_ecu.ecu.PlantApplication`` on the runtime's
:class:`~bus.ecu.EcuRunner`, lock-step master, in-process ``virtual`` bus, frozen clock)
built from the configuration stored in the log, and compares every machine-state frame
it sends with the logged one, bit for bit, tick by tick. It reports the first divergence
(tick, message, signal, logged and replayed values). ``SIM_TICK`` frames are compared by
tick number only: a plant waiting for a late operator resends ``SIM_TICK`` at start-up,
which advances its alive counter without changing anything else.
"""

from __future__ import annotations

import copy
import itertools
import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import can
from cantools.database.can import Database

from bus.codec import CHECKSUM, COUNTER, message_codecs
from bus.ecu import Application, EcuRunner, Mode, Role
from bus.mcaplog.reader import (
    LogFormatError,
    database_from_text,
    read_contents,
    stored_config,
    stored_dbc_text,
)
from bus.mcaplog.schema import RAW_TOPIC, frame_from_json
from bus.ticks import TickAssigner, is_master_frame, tick_number_of, unanswered_ticks
from dbc import contract, parameters
from dbc.errors import BadInput
from dbc.workplace import Workplace, load_values
from plant_ecu.ecu import PlantApplication
from plant_ecu.params import load_machine

log = logging.getLogger(__name__)

_verify_runs = itertools.count()


@dataclass
class LoggedFrames:
    """The raw frames of a log with the DBC and configuration stored in it."""

    frames: list[can.Message]
    db: Database
    dbc_text: str
    config: dict[str, Any]
    complete: bool

    def message_name(self, msg: can.Message) -> str | None:
        m = contract.message_of_frame(self.db, msg.arbitration_id, msg.is_extended_id)
        return None if m is None else str(m.name)


def load_frames(path: str | Path, trust_dbc: str | None = None) -> LoggedFrames:
    """Read a loaderbus log's raw frames (works on truncated files too), with the DBC
    stored in it (checked against its digest) or ``trust_dbc`` instead."""
    contents = read_contents(path, topics=[RAW_TOPIC])
    if contents.header is None:
        raise LogFormatError(f"{path}: not an MCAP file ({contents.status.error})")
    try:
        dbc_text = stored_dbc_text(contents) if trust_dbc is None else trust_dbc
        config = stored_config(contents)
    except LogFormatError as exc:
        raise LogFormatError(f"{path}: {exc}") from None
    return LoggedFrames(
        frames=[frame_from_json(m.data) for m in contents.messages],
        db=database_from_text(dbc_text),
        dbc_text=dbc_text,
        config=config,
        complete=contents.complete,
    )


def select_frames(
    logged: LoggedFrames, nodes: Iterable[str] = (), messages: Iterable[str] = ()
) -> list[can.Message]:
    """The frames sent by one of ``nodes`` or of one of ``messages`` (no filter: all).

    Node and message names are checked against the DBC stored in the log.
    """
    nodes, messages = list(nodes), list(messages)
    db = logged.db
    known_nodes = {n.name for n in db.nodes}
    known_messages = {m.name for m in db.messages}
    bad = [n for n in nodes if n not in known_nodes]
    if bad:
        raise ValueError(f"unknown node(s) {bad}; the log's DBC has {sorted(known_nodes)}")
    bad = [m for m in messages if m not in known_messages]
    if bad:
        raise ValueError(f"unknown message(s) {bad}; the log's DBC has {sorted(known_messages)}")
    if not nodes and not messages:
        return list(logged.frames)
    wanted = set(messages) | {m.name for m in db.messages if any(s in nodes for s in m.senders)}
    return [f for f in logged.frames if logged.message_name(f) in wanted]


@dataclass
class ReplayStats:
    frames: int = 0
    duration_s: float = 0.0  # wall-clock
    max_lateness_s: float = 0.0  # worst send time behind schedule


class _Stop(Protocol):
    def is_set(self) -> bool: ...


def replay(
    bus: can.BusABC,
    frames: Sequence[can.Message],
    *,
    speed: float = 1.0,
    timing: bool = True,
    stop: _Stop | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> ReplayStats:
    """Send ``frames`` onto ``bus``: with their logged spacing divided by ``speed``
    (``timing``), else back to back. ``clock``/``sleep`` are injectable for tests."""
    if speed <= 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    stats = ReplayStats()
    if not frames:
        return stats
    t0_log = frames[0].timestamp
    start = clock()
    for f in frames:
        if stop is not None and stop.is_set():
            break
        if timing:
            due = start + (f.timestamp - t0_log) / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            else:
                stats.max_lateness_s = max(stats.max_lateness_s, -wait)
        bus.send(
            can.Message(
                timestamp=f.timestamp,
                arbitration_id=f.arbitration_id,
                is_extended_id=f.is_extended_id,
                is_remote_frame=f.is_remote_frame,
                is_error_frame=f.is_error_frame,
                is_fd=f.is_fd,
                dlc=f.dlc,
                data=bytes(f.data),
                check=False,
            )
        )
        stats.frames += 1
    stats.duration_s = clock() - start
    return stats


# -- open-loop verification -------------------------------------------------------------


@dataclass
class TickFrames:
    """What the log holds for one tick: the plant's output before ``SIM_TICK(k)`` and the
    operator side's answer after it."""

    tick: int
    machine: list[can.Message] = field(default_factory=list)  # state frames, bus order
    operator: list[can.Message] = field(default_factory=list)  # incl. SIM_TICK_ACK(k)


def split_ticks(logged: LoggedFrames) -> list[TickFrames]:
    """Group a lock-step log by tick with the one rule of :mod:`bus.ticks`; machine-side
    frames after the last tick have no tick yet and are left out, the SIM_TICK frames
    themselves too (a start-up resend of a tick adds nothing)."""
    assigner: TickAssigner[can.Message] = TickAssigner(logged.db)
    ticks: dict[int, TickFrames] = {}
    for f in logged.frames:
        for msg, k in assigner.feed(f, f):
            group = ticks.setdefault(k, TickFrames(k))
            name = logged.message_name(msg)
            if name == contract.SIM_TICK:
                continue
            if is_master_frame(logged.db, msg.arbitration_id, msg.is_extended_id):
                if name is not None:  # the replayed plant does its own network management
                    group.machine.append(msg)
            else:
                group.operator.append(msg)
    return list(ticks.values())


@dataclass
class Divergence:
    """The first difference between a logged and a replayed machine frame."""

    tick: int
    message: str
    signal: str | None  # None: frames differ in id/length/count, not in a signal
    logged: Any
    replayed: Any

    def __str__(self) -> str:
        what = self.message if self.signal is None else f"{self.message}.{self.signal}"
        return f"tick {self.tick}: {what}: logged {self.logged!r}, replayed {self.replayed!r}"


@dataclass
class VerifyResult:
    ticks: int  # ticks compared
    frames: int  # machine frames compared
    divergence: Divergence | None
    complete: bool  # the log was finalised (not truncated)
    #: The first tick the follower did not answer (the plant ticked on without its peer
    #: after it, so later ticks are not compared), None when it answered every one.
    unanswered_from: int | None = None
    #: Ticks in the log (``ticks`` of them compared when nothing diverged).
    logged_ticks: int = 0
    #: Where the plant's configuration came from: ``"the log"``, ``"the command line"``
    #: or ``"the built-in defaults"`` (a log written without one).
    config_source: str = "the log"

    @property
    def ok(self) -> bool:
        return self.divergence is None and self.ticks > 0


#: Builds the plant application from the log's configuration and DBC database.
PlantFactory = Callable[[Mapping[str, Any], Database], Application]


def with_defaults(
    stored: Mapping[str, Any], defaults: Mapping[str, Any], prefix: str = ""
) -> tuple[dict[str, Any], list[str]]:
    """``stored`` completed with every parameter of ``defaults`` it lacks.

    Returns the completed copy and the dotted names (``prefix`` + ``section.key``) that
    were filled in: a log written before a parameter existed replays with today's
    default for it. Parameters ``stored`` has are kept as they are.
    """
    out = copy.deepcopy(dict(stored))
    filled: list[str] = []
    for path, value in parameters.flatten(defaults):
        node: Any = out
        for part in path[:-1]:
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, dict):
                break
        else:
            if path[-1] not in node:
                node[path[-1]] = copy.deepcopy(value)
                filled.append(prefix + ".".join(path))
    return out, filled


def has_plant_config(stored: Mapping[str, Any]) -> bool:
    """Whether a log's configuration holds the plant's (``loaderbus run`` stores it; a
    logger started by hand without ``--config`` does not)."""
    return "plant" in stored and "workplace" in stored


def default_config() -> dict[str, Any]:
    """The configuration the ECUs start with when given no files: the packaged machine
    and workplace (what ``plant-ecu`` without ``--machine``/``--workplace`` runs)."""
    return {"plant": load_machine(), "workplace": load_values()}


def completed_config(stored: Mapping[str, Any]) -> dict[str, Any]:
    """The log's plant and workplace configuration with missing parameters filled in.

    Logs a single warning naming every filled parameter.
    """
    if not has_plant_config(stored):
        raise ValueError(
            "the log holds no plant/workplace configuration (written without --config?)"
        )
    plant, missing = with_defaults(stored["plant"], load_machine(), "plant.")
    site, missing_site = with_defaults(stored["workplace"], load_values(), "workplace.")
    missing += missing_site
    if missing:
        log.warning(
            "the log's configuration predates %d parameter(s), replayed with today's defaults: %s",
            len(missing),
            ", ".join(missing),
        )
    return {**stored, "plant": plant, "workplace": site}


def plant_from_config(config: Mapping[str, Any], db: Database) -> Application:
    """A fresh plant ECU application from a log's stored configuration (parameters the
    log predates take today's defaults, see :func:`completed_config`)."""
    full = completed_config(config)
    return PlantApplication(
        full["plant"],
        Workplace.from_values(full["workplace"]),
        tick_period_s=contract.tick_period_s(db),
    )


class NotLockstepError(BadInput):
    """The log was not recorded in lock-step, so it cannot be replayed tick by tick."""


#: A log whose ticks kept within this factor of the wall clock was recorded in real time.
REALTIME_PACE = 1.05
#: Simulated seconds needed before the pace of a log says anything.
PACE_MIN_SPAN_S = 1.0


def lockstep_ticks(logged: LoggedFrames, ticks: Sequence[TickFrames]) -> int:
    """How many of ``ticks`` (numbered from 0) ran in lock-step; raise
    :class:`NotLockstepError` (``not a lock-step log: ...``) for a real-time log.

    In lock-step every ``SIM_TICK(k + 1)`` follows ``SIM_TICK_ACK(k)``. A plant that
    ticked on after its peer left (an operator done with its cycles, stopped or lost)
    leaves ticks unanswered from some tick u on: the ticks up to u ran in lock-step
    (tick u's machine frames answer the operator's frames of tick u - 1) and are the
    ones to compare. The schedule stored by ``loaderbus run`` (``config["run"]
    ["schedule"]``) says whether the log is lock-step at all when present; otherwise the
    log itself: the lock-step part must run ahead of the wall clock (unless the frames
    are stamped with simulated time, as in-process sessions do) and span at least
    :data:`PACE_MIN_SPAN_S`, since in real time the plant ticks on the wall clock whether
    or not the operator answered.
    """
    run = logged.config.get("run")
    schedule = run.get("schedule") if isinstance(run, Mapping) else None
    if schedule is not None and schedule != "lockstep":
        raise NotLockstepError(f"not a lock-step log: recorded with schedule {schedule!r}")
    unanswered = unanswered_ticks(_tick_events(logged))
    n = len(ticks)
    if unanswered:
        n = min(n, unanswered[0] + 1)
    if schedule is not None:
        return n
    span_s = (n - 1) * contract.tick_period_s(logged.db)
    if unanswered and span_s < PACE_MIN_SPAN_S:
        raise NotLockstepError(
            f"not a lock-step log: {len(unanswered)} of {len(ticks) - 1} SIM_TICKs were not "
            f"answered by SIM_TICK_ACK before the next one (first: tick {unanswered[0]}); "
            "recorded in real time?"
        )
    pace = _wall_clock_pace(ticks[:n])
    if pace is not None and pace[0] < REALTIME_PACE:
        rate, sim_s, wall_s = pace
        raise NotLockstepError(
            f"not a lock-step log: its SIM_TICKs follow the wall clock ({sim_s:.2f} s "
            f"simulated in {wall_s:.2f} s, {rate:.2f}x real time); recorded in real time?"
        )
    return n


def _tick_events(logged: LoggedFrames) -> list[tuple[bool, int]]:
    """``(is_ack, number)`` of the log's readable SIM_TICK and SIM_TICK_ACK frames."""
    db = logged.db
    codecs = message_codecs(db)
    events: list[tuple[bool, int]] = []
    for f in logged.frames:
        name = logged.message_name(f)
        if name in (contract.SIM_TICK, contract.SIM_TICK_ACK):
            number = tick_number_of(codecs[name], bytes(f.data))
            if number is not None:
                events.append((name == contract.SIM_TICK_ACK, number))
    return events


def _wall_clock_pace(ticks: Sequence[TickFrames]) -> tuple[float, float, float] | None:
    """(simulated / wall seconds, simulated s, wall s) between the first and last tick,
    from the timestamps of the frames before each ``SIM_TICK``; None when the log is too
    short or its timestamps are simulated time."""
    stamped = [(t.tick, t.machine[-1].timestamp) for t in ticks if t.machine]
    if len(stamped) < 2:
        return None
    (k0, w0), (k1, w1) = stamped[0], stamped[-1]
    period = contract.tick_period_s()
    sim_s = (k1 - k0) * period
    if sim_s < PACE_MIN_SPAN_S:
        return None
    if all(abs(w - k * period) < 1e-6 for k, w in stamped):
        return None  # stamped with simulated time: an in-process lock-step session
    wall_s = w1 - w0
    return (sim_s / wall_s if wall_s > 0 else float("inf"), sim_s, wall_s)


def _decode(message: Any, data: bytes | bytearray) -> dict[str, Any]:
    """Raw-int enums, physical values; raises on a malformed frame."""
    return cast(dict[str, Any], message.decode(bytes(data), decode_choices=False))


def _frozen_clock() -> int:
    return 0


def _describe(db: Database, msg: can.Message) -> str:
    m = contract.message_of_frame(db, msg.arbitration_id, msg.is_extended_id)
    return f"0x{msg.arbitration_id:X}" if m is None else str(m.name)


def _first_difference(
    db: Database, tick: int, logged: list[can.Message], replayed: list[can.Message]
) -> Divergence | None:
    for a, b in zip(logged, replayed, strict=False):
        key = contract.frame_key(a.arbitration_id, a.is_extended_id)
        if key != contract.frame_key(b.arbitration_id, b.is_extended_id):
            return Divergence(tick, _describe(db, a), None, _describe(db, a), _describe(db, b))
        if bytes(a.data) == bytes(b.data):
            continue
        name = _describe(db, a)
        msg = contract.message_of_frame(db, a.arbitration_id, a.is_extended_id)
        try:
            assert msg is not None
            va = _decode(msg, a.data)
            vb = _decode(msg, b.data)
        except Exception:
            return Divergence(tick, name, None, bytes(a.data).hex(), bytes(b.data).hex())
        # data signals first: a changed value also changes the frame's CRC
        names = [s.name for s in msg.signals]
        names.sort(key=lambda n: n in (CHECKSUM, COUNTER))
        for sig in names:
            if va[sig] != vb[sig]:
                return Divergence(tick, name, sig, va[sig], vb[sig])
        return Divergence(tick, name, None, bytes(a.data).hex(), bytes(b.data).hex())
    if len(logged) != len(replayed):
        longer = logged if len(logged) > len(replayed) else replayed
        extra = _describe(db, longer[min(len(logged), len(replayed))])
        return Divergence(
            tick,
            extra,
            None,
            f"{len(logged)} frames",
            f"{len(replayed)} frames",
        )
    return None


def _plant_config(
    stored: Mapping[str, Any], given: Mapping[str, Any] | None
) -> tuple[str, dict[str, Any]]:
    """(where it came from, the configuration) the verifying plant is built from."""
    if given is not None:
        return "the command line", {**stored, **given}
    if has_plant_config(stored):
        return "the log", dict(stored)
    return "the built-in defaults", {**stored, **default_config()}


def verify(
    source: str | Path | LoggedFrames,
    *,
    plant: PlantFactory = plant_from_config,
    max_ticks: int | None = None,
    config: Mapping[str, Any] | None = None,
) -> VerifyResult:
    """Replay the logged operator frames into a fresh plant in lock-step; compare states.

    ``plant`` builds the plant application from the configuration (default: the real
    plant ECU): ``config`` when given (the plant's files named on the command line),
    else the log's, else (a log written without one) the built-in defaults.
    ``max_ticks`` limits the comparison to the first ticks; ticks after the first one
    the follower did not answer are not compared (:func:`lockstep_ticks`).
    """
    logged = source if isinstance(source, LoggedFrames) else load_frames(source)
    db = logged.db
    ticks = split_ticks(logged)
    logged_ticks = len(ticks)
    if max_ticks is not None:
        ticks = ticks[:max_ticks]
    if not ticks:
        raise ValueError("the log holds no SIM_TICK frames: not a lock-step session")
    if ticks[0].tick != 0:
        raise ValueError(f"the log starts at tick {ticks[0].tick}, not 0: cannot replay")
    n = lockstep_ticks(logged, ticks)
    unanswered_from = n - 1 if n < len(ticks) else None
    ticks = ticks[:n]
    source_name, plant_config = _plant_config(logged.config, config)
    app = plant(plant_config, db)
    compared_ticks, frames, diff = _replay_ticks(db, app, ticks, f"{id(logged)}")
    return VerifyResult(
        compared_ticks,
        frames,
        diff,
        logged.complete,
        unanswered_from=unanswered_from,
        logged_ticks=logged_ticks,
        config_source=source_name,
    )


def _replay_ticks(
    db: Database, app: Application, ticks: Sequence[TickFrames], tag: str
) -> tuple[int, int, Divergence | None]:
    """Step ``app`` through ``ticks`` on a private virtual bus, feeding it the logged
    operator frames; (ticks compared, frames compared, the first divergence)."""
    tick_msg = db.get_message_by_name(contract.SIM_TICK)
    tick_key = contract.message_key(tick_msg)
    channel = f"loaderbus-verify-{next(_verify_runs)}-{tag}"
    buses: list[can.BusABC] = []
    compared = 0
    try:
        for _ in range(2):
            buses.append(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
        plant_bus, peer = buses
        runner = EcuRunner(
            plant_bus, app, role=Role.MASTER, mode=Mode.LOCKSTEP, clock=_frozen_clock, db=db
        )
        for i, expected in enumerate(ticks):
            if expected.tick != i:
                return i, compared, Divergence(i, contract.SIM_TICK, "TickNumber", expected.tick, i)
            if not runner.step(0.0):
                raise RuntimeError(f"the plant did not run tick {i}")
            replayed: list[can.Message] = []
            while True:
                msg = peer.recv(timeout=0.0)
                if msg is None:
                    raise RuntimeError(f"the plant sent no SIM_TICK at tick {i}")
                if contract.frame_key(msg.arbitration_id, msg.is_extended_id) == tick_key:
                    number = int(_decode(tick_msg, msg.data)["TickNumber"])
                    if number == i:
                        break
                    continue  # a resend of the previous tick
                if contract.message_of_frame(db, msg.arbitration_id, msg.is_extended_id):
                    replayed.append(msg)  # machine state; not its network management
            diff = _first_difference(db, i, expected.machine, replayed)
            compared += min(len(expected.machine), len(replayed))
            if diff is not None:
                return i + 1, compared, diff
            for f in expected.operator:
                peer.send(f)
        return len(ticks), compared, None
    finally:
        for b in buses:
            b.shutdown()
