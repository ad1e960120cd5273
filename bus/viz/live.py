"""Live Rerun views of a running bus: a ``can.Listener`` (``loaderbus run/log --rerun``).

It decodes every frame with the DBC, assigns simulated time by the lock-step rule
(docs/DESIGN.md: an operator frame belongs to the last ``SIM_TICK``, a machine-side frame
to the next one; without ``SIM_TICK`` frames the frame timestamps, from the first one),
buffers the samples, and every ``flush_every_s`` of simulated time logs the new samples
with the same entity paths as :mod:`bus.viz.rerun_log` (bulk ``send_columns``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import rerun as rr
from cantools.database.can import Database

from bus import contract
from bus.viz import blueprint, rerun_log

log = logging.getLogger(__name__)


@dataclass
class _Series:
    t: list[float] = field(default_factory=list)
    values: dict[str, list[float]] = field(default_factory=dict)

    def frozen(self, before: float) -> _Frozen:
        t = np.asarray(self.t, dtype=float)
        n = int(np.searchsorted(t, before, side="left")) if np.all(np.diff(t) >= 0) else t.size
        return _Frozen(t[:n], {k: np.asarray(v[:n], dtype=float) for k, v in self.values.items()})


@dataclass
class _Frozen:
    t_s: np.ndarray
    signals: dict[str, np.ndarray]


@dataclass
class _Snapshot:
    dbc_text: str
    config: Mapping[str, Any]
    messages: dict[str, _Frozen]


class RerunLiveListener(can.Listener):
    """Stream a bus into Rerun while it runs.

    ``recording``: where to log (default: a new recording that spawns the native viewer).
    ``config``: the run configuration (``{"plant", "operator", "workplace"}``) for the
    workplace drawing and frame geometry.
    """

    def __init__(
        self,
        config: Mapping[str, Any] | None = None,
        *,
        recording: rr.RecordingStream | None = None,
        db: Database | None = None,
        dbc_text: str = "",
        flush_every_s: float = 0.5,
    ) -> None:
        self.db = db or contract.load_database()
        self.dbc_text = dbc_text
        self.config: Mapping[str, Any] = dict(config or {})
        self.flush_every_s = float(flush_every_s)
        if recording is None:
            recording = rr.RecordingStream("loaderbus")
            site = rerun_log.location_bounds(_Snapshot(dbc_text, self.config, {}))
            recording.spawn(default_blueprint=blueprint.default_blueprint(location_bounds=site))
        self.rec = recording
        self._decoders = {(m.frame_id, m.is_extended_frame): m for m in self.db.messages}
        self._operator_ids = {m.frame_id for m in contract.messages_sent_by("OPERATOR", db=self.db)}
        tick = self.db.get_message_by_name(contract.SIM_TICK)
        self._tick_id, self._tick_msg = tick.frame_id, tick
        self._period_ns = round(contract.tick_period_s(self.db) * 1e9)
        self._last_tick = 0
        self._before_first_tick = 0
        #: Frames without a SIM_TICK after which the bus counts as one without lock-step.
        self.frames_before_first_tick = 4 * len(self.db.messages)
        self._last_tick_s: float | None = None
        self._t0: float | None = None
        self._series: dict[str, _Series] = {}
        self._logged_until: float | None = None
        self._next_flush = 0.0
        self._static_done = False
        self._lock = threading.Lock()
        self.frames = 0

    def _sim_time(self, msg: can.Message, is_tick: bool, values: Mapping[str, float]) -> float:
        if is_tick:  # times from tick numbers in ns, so that equal ticks give equal floats
            self._last_tick = int(values.get("TickNumber", 0))
            self._last_tick_s = self._last_tick * self._period_ns / 1e9
            return self._last_tick_s
        if self._last_tick_s is None:
            self._before_first_tick += 1
            if self._before_first_tick <= self.frames_before_first_tick:
                return 0.0  # tick 0's machine frames come before SIM_TICK(0)
            if self._t0 is None:  # no SIM_TICK on this bus: frame timestamps
                self._t0 = float(msg.timestamp)
            return float(msg.timestamp) - self._t0
        if msg.arbitration_id in self._operator_ids:
            return self._last_tick_s
        return (self._last_tick + 1) * self._period_ns / 1e9

    def on_message_received(self, msg: can.Message) -> None:
        m = self._decoders.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if m is None or msg.is_error_frame or msg.is_remote_frame:
            return
        try:
            decoded = m.decode(bytes(msg.data), decode_choices=False)
        except Exception:  # a bad frame is the codec's business; the view skips it
            return
        values: dict[str, float] = {str(k): float(v) for k, v in dict(decoded).items()}  # type: ignore[arg-type]
        with self._lock:
            t = self._sim_time(msg, m.frame_id == self._tick_id, values)
            series = self._series.setdefault(m.name, _Series())
            series.t.append(t)
            for k, v in values.items():
                series.values.setdefault(k, []).append(v)
            self.frames += 1
            # at SIM_TICK(k) every frame with t < k*T has arrived (the bus keeps order)
            complete = m.frame_id == self._tick_id or self._t0 is not None
            if complete and t >= self._next_flush:
                self._flush_locked(t)

    def _flush_locked(self, before: float) -> None:
        """Log the samples with logged_until < t < before."""
        snapshot = _Snapshot(
            self.dbc_text, self.config, {k: s.frozen(before) for k, s in self._series.items()}
        )
        rerun_log.log_recording(
            snapshot, self.rec, since_s=self._logged_until, static=not self._static_done
        )
        self._static_done = True
        ends = [float(s.t_s[-1]) for s in snapshot.messages.values() if s.t_s.size]
        if ends:
            self._logged_until = max(ends)
        self._next_flush = before + self.flush_every_s

    def flush(self) -> None:
        """Log everything buffered so far."""
        with self._lock:
            if self._series:
                self._flush_locked(np.inf)

    def stop(self) -> None:
        self.flush()
        self.rec.flush()
