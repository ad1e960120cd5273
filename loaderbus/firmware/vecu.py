"""The virtual ECU host: firmware compiled for this machine as a shared library, run as
one node of the DBC on any python-can bus (``loaderbus vecu LIB.so --node NAME``).

The library exports the interface of ``loaderbus_vecu.h`` (version 1): ``init`` with a
send callback, ``receive`` for every frame on the bus, ``step`` by milliseconds. The
host keeps the simulation's lock-step protocol to itself: in lock-step it steps the
firmware by one tick on each ``SIM_TICK(k)`` (after every frame of tick k, which arrive
before it) and answers ``SIM_TICK_ACK(k)``; in real time it steps on the wall clock.

The host passes on only what the node may send: a frame whose id the DBC does not give
to that node is dropped and counted (:attr:`VirtualEcu.refused`), so a firmware cannot
speak for another node. It also does the node's J1939 network management for it
(:class:`bus.j1939.NetworkLayer`): the address claim at start and its defence, a Request
answered with the firmware's last frame of that group or NACKed; network frames do not
reach the firmware.
"""

from __future__ import annotations

import ctypes
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import can

from bus.codec import Packer
from bus.frames import frame_problem
from bus.j1939 import NetworkLayer, is_network_frame
from bus.ticks import tick_number_of
from dbc import contract
from dbc.errors import BadInput

log = logging.getLogger(__name__)

API_VERSION = 1


class LbFrame(ctypes.Structure):
    """``lb_frame`` of ``loaderbus_vecu.h``."""

    _fields_ = (
        ("id", ctypes.c_uint32),
        ("extended", ctypes.c_uint8),
        ("dlc", ctypes.c_uint8),
        ("data", ctypes.c_uint8 * 8),
    )


SEND_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(LbFrame))
SYMBOLS = ("lb_vecu_api_version", "lb_vecu_init", "lb_vecu_receive", "lb_vecu_step")


class FirmwareError(BadInput):
    """A library that is not a loaderbus virtual ECU (or refuses to start)."""


class Firmware:
    """One loaded firmware library (one instance per process: C statics are global)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FirmwareError(f"{self.path}: no such firmware library")
        try:
            lib = ctypes.CDLL(str(self.path.resolve()))
        except OSError as exc:
            raise FirmwareError(f"{self.path}: not a loadable library ({exc})") from None
        missing = [s for s in SYMBOLS if not hasattr(lib, s)]
        if missing:
            lacks = ", ".join(missing)
            raise FirmwareError(f"{self.path}: not a loaderbus virtual ECU: lacks {lacks}")
        lib.lb_vecu_api_version.restype = ctypes.c_int
        lib.lb_vecu_init.argtypes = (SEND_FN, ctypes.c_void_p)
        lib.lb_vecu_init.restype = ctypes.c_int
        lib.lb_vecu_receive.argtypes = (ctypes.POINTER(LbFrame),)
        lib.lb_vecu_receive.restype = None
        lib.lb_vecu_step.argtypes = (ctypes.c_uint32,)
        lib.lb_vecu_step.restype = None
        version = lib.lb_vecu_api_version()
        if version != API_VERSION:
            raise FirmwareError(
                f"{self.path}: virtual ECU interface version {version}, this host speaks "
                f"{API_VERSION}"
            )
        self._lib = lib
        self._sent: list[can.Message] = []
        self._callback = SEND_FN(self._on_send)  # kept: C holds the pointer

    def _on_send(self, _host: int | None, frame_p: ctypes._Pointer[LbFrame]) -> None:
        f = frame_p.contents
        dlc = min(int(f.dlc), 8)
        self._sent.append(
            can.Message(
                arbitration_id=int(f.id),
                is_extended_id=bool(f.extended),
                dlc=dlc,
                data=bytes(f.data[:dlc]),
                check=False,
            )
        )

    def init(self) -> None:
        code = self._lib.lb_vecu_init(self._callback, None)
        if code != 0:
            raise FirmwareError(f"{self.path}: lb_vecu_init returned {code}")

    def receive(self, msg: can.Message) -> None:
        frame = LbFrame()
        frame.id = msg.arbitration_id
        frame.extended = 1 if msg.is_extended_id else 0
        data = bytes(msg.data)[:8]
        frame.dlc = len(data)
        frame.data[: len(data)] = list(data)
        self._lib.lb_vecu_receive(ctypes.byref(frame))

    def step(self, elapsed_ms: int) -> list[can.Message]:
        """Advance the firmware; the frames it sent meanwhile."""
        self._sent = []
        self._lib.lb_vecu_step(int(elapsed_ms))
        return self._sent


@dataclass
class VecuStats:
    ticks: int = 0
    received: int = 0
    sent: int = 0


class VirtualEcu:
    """A firmware as ``node`` on ``bus``: lock-step follower or real time."""

    def __init__(self, firmware: Firmware, bus: can.BusABC, node: str) -> None:
        db = contract.load_database()
        nodes = contract.node_names(db)
        if node not in nodes:
            raise BadInput(f"--node {node}: not a node of the DBC ({', '.join(nodes)})")
        self.firmware = firmware
        self.bus = bus
        self.node = node
        self.db = db
        # its node's messages, at any J1939 priority (dbc.contract.frame_key)
        self._own = {contract.message_key(m) for m in contract.messages_sent_by(node, db=db)}
        self._packer = Packer(db)
        self._tick = self._packer.codec(contract.SIM_TICK)
        self._tick_key = contract.frame_key(self._tick.frame_id, self._tick.is_extended)
        self._period_ms = round(contract.tick_period_s(db) * 1000)
        self.stats = VecuStats()
        #: Frames the firmware sent that are not its node's, by id.
        self.refused: Counter[int] = Counter()
        self._last_tick: int | None = None
        self.network = NetworkLayer([node], db)
        self._claimed = False
        self._last_frame: dict[str, can.Message] = {}  # what a Request is answered with
        firmware.init()

    def _claim(self) -> None:
        if not self._claimed:
            self._claimed = True
            for frame in self.network.claims(self._now_s()):
                self.bus.send(frame)

    def _now_s(self) -> float:
        return 0.0 if self._last_tick is None else self._last_tick * self._period_ms / 1000.0

    def _send(self, frames: list[can.Message]) -> None:
        for msg in frames:
            problem = frame_problem(msg)
            own = contract.frame_key(msg.arbitration_id, msg.is_extended_id) in self._own
            if problem is not None or not own:
                if self.refused[msg.arbitration_id] == 0:
                    why = problem or f"not a frame of {self.node} in the DBC"
                    log.warning("firmware frame 0x%08x dropped: %s", msg.arbitration_id, why)
                self.refused[msg.arbitration_id] += 1
                continue
            if not self.network.may_send(msg.arbitration_id & 0xFF):
                continue  # the address was lost to a lower NAME
            self.bus.send(msg)
            self.stats.sent += 1
            m = contract.message_of_frame(self.db, msg.arbitration_id, msg.is_extended_id)
            if m is not None:
                self._last_frame[m.name] = msg

    def _on_frame(self, msg: can.Message) -> int | None:
        """Hand a frame to the firmware; the tick number when it is a SIM_TICK."""
        if contract.frame_key(msg.arbitration_id, msg.is_extended_id) == self._tick_key:
            return tick_number_of(self._tick, bytes(msg.data))
        if is_network_frame(msg):
            ev = self.network.on_frame(msg, self._now_s())
            for frame in ev.send:
                self.bus.send(frame)
            for name in ev.resend:
                if name in self._last_frame:
                    self.bus.send(self._last_frame[name])
            return None
        self.firmware.receive(msg)
        self.stats.received += 1
        return None

    def run_lockstep(self, stop: threading.Event, max_ticks: int | None = None) -> VecuStats:
        """Step on every SIM_TICK, answer its ACK, until ``stop`` or ``max_ticks``."""
        self._claim()
        while not stop.is_set() and (max_ticks is None or self.stats.ticks < max_ticks):
            msg = self.bus.recv(0.1)
            if msg is None:
                continue
            k = self._on_frame(msg)
            if k is None:
                continue
            if k != self._last_tick:
                self._send(self.firmware.step(self._period_ms))
                self.stats.ticks += 1
                self._last_tick = k
            # a repeated SIM_TICK(k) (our ACK was lost) is answered again, not stepped
            t_s = k * self._period_ms / 1000.0
            self.bus.send(self._packer.pack(contract.SIM_TICK_ACK, {"TickNumber": k}, t_s))
        return self.stats

    def run_realtime(self, stop: threading.Event, duration_s: float | None = None) -> VecuStats:
        """Step every tick period on the wall clock (absolute deadlines, no drift)."""
        self._claim()
        period = self._period_ms / 1000.0
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            if duration_s is not None and k * period >= duration_s:
                break
            deadline = t0 + (k + 1) * period
            while (left := deadline - time.monotonic()) > 0 and not stop.is_set():
                msg = self.bus.recv(left)
                if msg is not None:
                    self._on_frame(msg)
            self._send(self.firmware.step(self._period_ms))
            self.stats.ticks += 1
            k += 1
        return self.stats
