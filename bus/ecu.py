"""The ECU runtime: one runner for both ECUs, two roles, two schedules.

The application (plant or operator) is a step function (:class:`Application`); the
runner does the bus I/O, feeds every received frame to one :class:`~bus.codec.Parser`
with injected time, selects the messages due at the tick (:mod:`bus.schedule`) and packs
them with one :class:`~bus.codec.Packer`.

Roles (docs/DESIGN.md, "Time and lock-step")::

    master (plant)     tick k: app.tick(k) -> state frames due at k, then SIM_TICK(k)
                       lock-step: wait for SIM_TICK_ACK(k), feeding frames to the parser
    follower (operator) on SIM_TICK(k): app.tick(k) -> control frames due at k,
                       then SIM_TICK_ACK(k)

Schedules (one code path; the schedule only decides where the next tick's time comes
from and whether to wait for the peer):

- ``lockstep``: the master ticks as soon as the ACK of its previous tick has arrived, the
  follower on every ``SIM_TICK``. Parser time is simulated time, ``t_ns = k * T_ns``
  (the master stamps frames with the tick it waits for; the follower buffers the frames
  that precede ``SIM_TICK(k)`` and stamps them with ``k``). Identical inputs give
  bit-identical frames.
- ``realtime``: both tick on absolute monotonic deadlines ``t0 + k * T`` (no drift);
  late ticks run back to back to catch up and are counted as overruns when they start
  more than one period late. Parser time is the monotonic clock. Nobody waits; the
  master still sends ``SIM_TICK`` and the follower acknowledges the last one it saw.

Lock-step master and a silent peer: when no ACK arrives within ``lockstep_timeout_s``
(wall time) the master logs a warning and keeps ticking at real-time pace without it
(``degraded``), so that the plant's watchdog can act; it waits again as soon as an ACK
returns. Before the very first ACK it waits up to ``startup_timeout_s`` instead,
repeating ``SIM_TICK`` every ``resend_s`` for a follower that connects late.

:meth:`EcuRunner.step` is non-blocking with ``timeout_s=0`` (one thread can drive a plant
and an operator runner alternately over an in-process ``virtual`` bus);
:meth:`EcuRunner.run` blocks until a stop event, ``max_ticks`` or the application is done.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can
from cantools.database.can import Database

from bus.codec import Packer, Parser
from bus.j1939 import NETWORK_PGNS, NetworkLayer
from bus.schedule import Schedule
from bus.secoc import Authenticator, Verdict, Verifier
from bus.ticks import tick_number_of
from bus.transports import (
    LINK_ERRORS,
    BusLost,
    BusSpec,
    close_bus,
    link_lost_message,
    open_bus,
    start_server,
)
from dbc import contract
from dbc.contract import frame_key

log = logging.getLogger(__name__)

Value = float | int | str
#: Signal values per message name, as an application returns them.
FrameValues = Mapping[str, Mapping[str, Value]]

#: Wall-clock time a lock-step master waits for an ACK before it repeats SIM_TICK.
RESEND_AFTER_NS = 1_000_000_000
#: SIM_TICK / SIM_TICK_ACK carry the tick number in 24 bits.
TICK_MODULO = 1 << 24
#: PDU formats of the J1939 network-management groups (claim, request, ACK, TP): a frame
#: with one goes to the :class:`~bus.j1939.NetworkLayer`, not to the parser.
_NETWORK_PF = frozenset((pgn >> 8) & 0xFF for pgn in NETWORK_PGNS)

#: A real-time master takes its peer as answering while SIM_TICK_ACKs of its ticks of the
#: last this many seconds come (twelve 20 ms ticks; the parser calls a 20 ms message stale
#: after 0.2 s): a loop of replayed frames carries ever older tick numbers.
REALTIME_ACK_WINDOW_S = 0.25

#: A lock-step master takes SIM_TICK_ACK of its last this many ticks as its peer's answer
#: (a slow peer catching up); an older one is a replay, ignored (RunnerStats.stale_acks).
ACK_WINDOW = 3


class Role(enum.Enum):
    """Which side of the lock-step handshake a runner plays."""

    MASTER = "master"  # the plant: sends SIM_TICK, waits for SIM_TICK_ACK
    FOLLOWER = "follower"  # the operator: acts on SIM_TICK, answers SIM_TICK_ACK


class Mode(enum.Enum):
    """Where a tick's time comes from."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


@dataclass(frozen=True)
class TickInput:
    """What an application sees at a tick.

    ``now_ns`` is the parser's time base (simulated in lock-step, monotonic in real
    time): pass it to ``rx.valid``. ``received`` counts the frames the parser accepted
    per message since the previous tick. ``foreign`` counts the frames since then that
    carried one of this ECU's own source addresses: another sender (an impostor, a
    second operator, a node configured with our address), since a bus never hands a
    node its own frames. ``answered``: the peer answered the previous tick (its
    SIM_TICK_ACK of that tick came; always True outside a lock-step master), the
    freshness that an alive counter cannot give: frames replayed in a loop carry old
    tick numbers. ``restarted``: the source addresses of other nodes that claimed their
    address again since the previous tick, unasked and with their NAME (J1939-81: they
    restarted; :mod:`bus.j1939`).
    """

    tick: int
    t_s: float
    now_ns: int
    rx: Parser
    received: Mapping[str, int]
    foreign: int = 0
    answered: bool = True
    restarted: tuple[int, ...] = ()


class Application(Protocol):
    """An ECU's behaviour as a step function; the runner does everything else."""

    @property
    def nodes(self) -> Sequence[str]:
        """DBC nodes whose messages the application transmits."""
        ...

    @property
    def receives(self) -> Sequence[str]:
        """DBC messages the application's parser tracks (lock-step messages are added)."""
        ...

    @property
    def done(self) -> bool:
        """True when the application has finished (the runner stops after this tick)."""
        ...

    def tick(self, inp: TickInput) -> FrameValues:
        """Run tick ``inp.tick``; return values for (at least) every message due now."""
        ...


@dataclass
class RunnerStats:
    """Counters of one runner (for logs, benches and tests)."""

    ticks: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    ack_timeouts: int = 0  # lock-step master: ticks run without the peer's ACK
    sim_tick_resends: int = 0  # lock-step master: SIM_TICK repeated while waiting at start
    ticks_refused: int = 0  # lock-step follower: SIM_TICKs that jumped ahead (forged)
    overruns: int = 0  # real time: ticks started more than one period late
    max_lateness_ns: int = 0  # real time: worst start delay after a deadline
    foreign_frames: int = 0  # frames with one of our own source addresses, from another
    stale_acks: int = 0  # lock-step master: SIM_TICK_ACKs of ticks long past (a replay)
    auth_failed: int = 0  # authenticated mode: frames refused by bus.secoc (never parsed)


class EcuRunner:
    """Runs an :class:`Application` on a bus in one role and one schedule.

    The runner does what every ECU does (receive into its parser, run the application,
    pack and send the messages due, count); *when* a tick runs and what goes with it
    is the business of one small strategy per role and schedule (:class:`Cadence`):
    :class:`LockstepMaster`, :class:`LockstepFollower`, :class:`RealtimeMaster`,
    :class:`RealtimeFollower`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        app: Application,
        *,
        role: Role,
        mode: Mode,
        lockstep_timeout_s: float = 2.0,
        startup_timeout_s: float = 30.0,
        resend_s: float = 0.25,
        clock: Callable[[], int] = time.monotonic_ns,
        db: Database | None = None,
        secoc_key: bytes | None = None,
    ) -> None:
        self.bus = bus
        self.app = app
        self.role = role
        self.mode = mode
        self.db = db or contract.load_database()
        self.schedule = Schedule(app.nodes, db=self.db)
        self.period_ns = self.schedule.tick_period_ns
        self.packer = Packer(self.db)
        self.own_name = contract.SIM_TICK if role is Role.MASTER else contract.SIM_TICK_ACK
        self.peer_name = contract.SIM_TICK_ACK if role is Role.MASTER else contract.SIM_TICK
        self.parser = Parser(self.db, messages=[*app.receives, self.peer_name])
        #: The authenticated mode (:mod:`bus.secoc`, a ``secoc_key``; None when off): an
        #: authenticator before each frame of an authenticated group sent, and every such
        #: frame received verified before the parser sees it.
        self.authenticator: Authenticator | None = None
        self.verifier: Verifier | None = None
        if secoc_key is not None:
            self.authenticator = Authenticator(secoc_key, self.packer, self.db)
            self.verifier = Verifier(
                secoc_key, self.db, messages=self.parser.names, max_age_ns=self.period_ns
            )
        own = [*contract.messages_sent_by(*app.nodes, db=self.db)]
        own.append(self.db.get_message_by_name(self.own_name))
        #: The J1939 source addresses this ECU sends from (the DBC's ids of its messages).
        self.own_sources = frozenset(m.frame_id & 0xFF for m in own if m.is_extended_frame)
        #: J1939 network management of the nodes this ECU sends for (address claim,
        #: requests, BAM): the application's and the handshake's sender.
        self.network = NetworkLayer(
            dict.fromkeys([*app.nodes, *(n for m in own for n in m.senders)]), db=self.db
        )
        self._claimed = False
        self._last_values: dict[str, Mapping[str, Value]] = {}  # what a Request re-sends
        self._foreign = 0  # frames of our addresses from another sender, since the last tick
        self._restarted: list[int] = []  # addresses of restarted nodes, since the last tick
        self._foreign_logged: set[int] = set()
        self.stats = RunnerStats()
        self.clock = clock
        self.received: Counter[str] = Counter()
        self.next_tick = 0  # the next tick to run (master, real time)
        self.last_run: int | None = None
        self.cadence: Cadence = _CADENCES[(role, mode)](
            self,
            lockstep_timeout_ns=int(lockstep_timeout_s * 1e9),
            startup_timeout_ns=int(startup_timeout_s * 1e9),
            resend_ns=int(resend_s * 1e9),
        )

    # ----------------------------------------------------------------- public API
    @property
    def ticks_run(self) -> int:
        return self.stats.ticks

    @property
    def last_tick(self) -> int | None:
        """The last tick run, or None before the first."""
        return self.last_run

    @property
    def degraded(self) -> bool:
        """Lock-step master ticking without its peer's ACK (see :class:`LockstepMaster`)."""
        return self.cadence.degraded

    def step(self, timeout_s: float = 0.0) -> bool:
        """Receive frames for at most ``timeout_s`` (0: only what is queued) and run the
        next tick if it is ready then. Returns True when a tick ran (at most one)."""
        end_ns = self.clock() + int(timeout_s * 1e9)
        if not self._claimed:
            self._claimed = True
            for frame in self.network.claims(self._net_time_s()):
                self._send(frame)
        while True:
            self._drain()
            if self.cadence.ready():
                self._run_tick()
                return True
            now = self.clock()
            if now >= end_ns:
                return False
            wait_ns = min(end_ns, self.cadence.next_event_ns()) - now
            msg = self.bus.recv(timeout=max(wait_ns, 0) / 1e9)
            if msg is not None:
                self._on_frame(msg)

    def run(
        self,
        stop: _Event,
        max_ticks: int | None = None,
        poll_s: float = 0.05,
    ) -> RunnerStats:
        """Run until ``stop`` is set, ``max_ticks`` ticks ran or the application is done."""
        while not stop.is_set():
            if max_ticks is not None and self.stats.ticks >= max_ticks:
                break
            if self.app.done:
                break
            self.step(timeout_s=poll_s)
        return self.stats

    # ----------------------------------------------------------------- receiving
    def _drain(self) -> None:
        """Process every queued frame (until the cadence holds a tick to run first)."""
        while not self.cadence.holding():
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self._on_frame(msg)

    def _on_frame(self, msg: can.Message) -> None:
        self.stats.frames_received += 1
        if msg.is_extended_id:
            if msg.arbitration_id & 0xFF in self.own_sources:
                self._foreign_frame(msg)
            if (msg.arbitration_id >> 16) & 0xFF in _NETWORK_PF:
                self._network_frame(msg)
                return
        self.cadence.on_frame(msg)

    def _net_time_s(self) -> float:
        """The time network management works in: the tick about to run's simulated time
        in lock-step, the monotonic clock in real time."""
        if self.mode is Mode.LOCKSTEP:
            return self.schedule.tick_time_s(self.next_tick)
        return self.clock() / 1e9

    def _network_frame(self, msg: can.Message) -> None:
        """A J1939 network-management frame: answered at once (a claim defended, a
        Request answered or NACKed); a BAM completed goes to the parser as its message; a
        node that restarted (claimed again unasked) is told at the next tick."""
        t_s = self._net_time_s()
        ev = self.network.on_frame(msg, t_s)
        self._restarted.extend(ev.restarted)
        for frame in ev.send:
            self._send(frame)
        for name in ev.resend:
            last = self._last_values.get(name)
            if last is not None:
                self.send_values(name, last, t_s)
        for source, pgn, payload in ev.received:
            whole = self.network.delivered(source, pgn, payload, t_s)
            if whole is not None:
                self.cadence.on_frame(whole)

    def _foreign_frame(self, msg: can.Message) -> None:
        """A frame from one of our own source addresses: a bus never hands a node its own
        frames, so another sender has it (counted, handed to the application at the next
        tick; the frame itself still goes to the parser, which may take it)."""
        self._foreign += 1
        self.stats.foreign_frames += 1
        if msg.arbitration_id not in self._foreign_logged and len(self._foreign_logged) < 32:
            self._foreign_logged.add(msg.arbitration_id)
            log.warning(
                "frame 0x%08X from source address 0x%02X, one of ours: another sender "
                "(an impostor or a second node with our address)",
                msg.arbitration_id,
                msg.arbitration_id & 0xFF,
            )

    def parse(self, t_ns: int, msg: can.Message) -> str | None:
        """Feed one frame to the parser; the accepted message's name (counted) or None.
        In authenticated mode the verifier sees it first: an authenticator is kept, a
        frame it refuses is counted (``stats.auth_failed``) and never parsed."""
        if self.verifier is not None:
            verdict = self.verifier.check(t_ns, msg)
            if not verdict.parse:
                if verdict.refused:
                    self._auth_refused(msg, verdict)
                return None
        name = self.parser.update(t_ns, msg)
        if name is not None:
            self.received[name] += 1
        return name

    def _auth_refused(self, msg: can.Message, verdict: Verdict) -> None:
        """A frame of an authenticated group refused (counted; logged now and then)."""
        n = self.stats.auth_failed = self.stats.auth_failed + 1
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning(
                "frame 0x%08X refused by authentication (%s; %d refused so far)",
                msg.arbitration_id,
                verdict.value.replace("_", " "),
                n,
            )

    def peer_number(self) -> int:
        """``TickNumber`` of the peer's last accepted handshake frame."""
        return int(self.parser.values(self.peer_name)["TickNumber"])

    # ----------------------------------------------------------------- ticking
    def _run_tick(self) -> None:
        k = self.cadence.take_tick()
        self.next_tick = k + 1
        now_ns = self.cadence.tick_time_ns(k)
        t_s = self.schedule.tick_time_s(k)
        received = dict(self.received)
        self.received.clear()
        foreign, self._foreign = self._foreign, 0
        restarted, self._restarted = tuple(dict.fromkeys(self._restarted)), []
        values = self.app.tick(
            TickInput(
                k, t_s, now_ns, self.parser, received, foreign, self.cadence.answered, restarted
            )
        )
        due = self.schedule.due(k)
        for name in due:
            signals = values.get(name)
            if signals is None:
                raise RuntimeError(f"application gave no values for {name}, due at tick {k}")
            self.send_values(name, signals, t_s)
        for name in self.network.dm1_on_change(values, due, t_s):
            self.send_values(name, values[name], t_s)
        for frame in self.network.due(t_s):
            self._send(frame)
        self.network.expire(self._net_time_s() if self.mode is Mode.REALTIME else t_s)
        self.last_run = k
        self.stats.ticks += 1
        self.cadence.after_tick(k, t_s)

    def send_sim_tick(self, k: int) -> None:
        t_s = self.schedule.tick_time_s(k)
        self.send_values(self.own_name, {"TickNumber": k % TICK_MODULO, "SimTime": t_s}, t_s)

    def send_values(self, name: str, signals: Mapping[str, Value], t_s: float) -> None:
        self._last_values[name] = signals
        for frame in self.network.frames_of(self.packer, name, signals, t_s):
            self._send(frame)

    def _send(self, frame: can.Message) -> None:
        if self.authenticator is not None:
            auth = self.authenticator.authenticate(frame)
            if auth is not None:  # the cryptographic PDU goes first (bus.secoc)
                self.bus.send(auth)
                self.stats.frames_sent += 1
        self.bus.send(frame)
        self.stats.frames_sent += 1


class Cadence:
    """When a runner's next tick runs, and what goes with a tick besides its messages.

    ``holding``: a tick is waiting to run (stop draining the bus before it);
    ``on_frame``: a received frame; ``ready``/``next_event_ns``: whether the next tick may
    run now / when that may change without a frame; ``take_tick``: which tick runs;
    ``tick_time_ns``: the parser's time base for it; ``after_tick``: the handshake.
    """

    degraded = False
    #: The peer answered the tick before the one about to run (lock-step master).
    answered = True

    def __init__(
        self,
        runner: EcuRunner,
        *,
        lockstep_timeout_ns: int,
        startup_timeout_ns: int,
        resend_ns: int,
    ) -> None:
        self.r = runner
        self.lockstep_timeout_ns = lockstep_timeout_ns
        self.startup_timeout_ns = startup_timeout_ns
        self.resend_ns = resend_ns

    def holding(self) -> bool:
        return False

    def on_frame(self, msg: can.Message) -> None:
        name = self.r.parse(self.rx_time_ns(), msg)
        if name == self.r.peer_name:
            self.on_peer(self.r.peer_number())

    def rx_time_ns(self) -> int:
        return self.r.clock()

    def on_peer(self, number: int) -> None:
        """The peer's handshake frame (SIM_TICK or SIM_TICK_ACK) with its tick number."""

    def ready(self) -> bool:
        raise NotImplementedError

    def next_event_ns(self) -> int:
        return self.r.clock() + 10**12  # only a frame can make it ready

    def take_tick(self) -> int:
        return self.r.next_tick

    def tick_time_ns(self, k: int) -> int:
        return k * self.r.period_ns

    def after_tick(self, k: int, t_s: float) -> None:
        """What follows the tick's messages (SIM_TICK, SIM_TICK_ACK)."""


class LockstepMaster(Cadence):
    """The plant in lock-step: tick k, then SIM_TICK(k); the next tick once
    SIM_TICK_ACK(k) arrived. Frames are stamped with the tick awaited.

    A silent peer: when no ACK arrives within ``lockstep_timeout`` (wall time) it logs a
    warning and keeps ticking at real-time pace without it (``degraded``), so that the
    plant's watchdog can act; it waits again as soon as an ACK of one of the last
    :data:`ACK_WINDOW` ticks returns (an older one is a replay: frames looped by an
    impostor carry old tick numbers). A tick runs ``answered`` only when the ACK of the
    tick before it came. Before the very
    first ACK it waits up to ``startup_timeout`` instead, repeating SIM_TICK every
    ``resend`` for a follower that connects late; later, after :data:`RESEND_AFTER_NS`
    without an ACK, it repeats SIM_TICK every ``resend`` too (a frame lost while the bus
    reconnected), which the follower answers without running the tick twice.
    """

    def __init__(self, runner: EcuRunner, **timeouts: int) -> None:
        super().__init__(runner, **timeouts)
        self.awaiting: int | None = None  # tick whose ACK is awaited
        self.await_since_ns = 0
        self.next_resend_ns = 0
        self.ever_acked = False

    def rx_time_ns(self) -> int:
        return max(self.r.next_tick - 1, 0) * self.r.period_ns

    def on_peer(self, number: int) -> None:
        sent = self.r.next_tick - 1  # the last tick run (and its SIM_TICK sent)
        if sent < 0 or (sent - number) % TICK_MODULO >= ACK_WINDOW:
            self.r.stats.stale_acks += 1
            log.debug("ignoring SIM_TICK_ACK(%d): tick %d is the last one sent", number, sent)
            return
        if not self.ever_acked:
            log.info("first SIM_TICK_ACK (tick %d): lock-step with the peer", number)
        self.ever_acked = True
        if self.degraded:
            log.warning("SIM_TICK_ACK returned (tick %d): waiting for the peer again", number)
            self.degraded = False
        if self.awaiting is not None and number == self.awaiting % TICK_MODULO:
            self.awaiting = None
            self.answered = True
        else:
            log.debug("ignoring SIM_TICK_ACK(%d) while waiting for %s", number, self.awaiting)

    def ready(self) -> bool:
        if self.awaiting is None:
            return True
        now = self.r.clock()
        waited = now - self.await_since_ns
        if not self.ever_acked and not self.degraded:
            if waited >= self.startup_timeout_ns:
                log.warning(
                    "no SIM_TICK_ACK within %.1f s of the start: ticking without the peer",
                    self.startup_timeout_ns / 1e9,
                )
                return self._give_up_waiting()
            if now >= self.next_resend_ns:
                self.r.send_sim_tick(self.awaiting)
                self.r.stats.sim_tick_resends += 1
                self.next_resend_ns = now + self.resend_ns
            return False
        limit = self.r.period_ns if self.degraded else self.lockstep_timeout_ns
        if not self.degraded and waited >= RESEND_AFTER_NS and now >= self.next_resend_ns:
            # SIM_TICK or its ACK may have been lost (a bus that reconnected): ask again;
            # the follower answers a repeated tick without running it twice
            self.r.send_sim_tick(self.awaiting)
            self.r.stats.sim_tick_resends += 1
            self.next_resend_ns = now + self.resend_ns
        if waited >= limit:
            if not self.degraded:
                log.warning(
                    "no SIM_TICK_ACK(%d) within %.1f s: ticking without the peer",
                    self.awaiting,
                    limit / 1e9,
                )
            return self._give_up_waiting()
        return False

    def _give_up_waiting(self) -> bool:
        self.degraded = True
        self.r.stats.ack_timeouts += 1
        self.awaiting = None
        self.answered = False
        return True

    def next_event_ns(self) -> int:
        if self.awaiting is None:
            return super().next_event_ns()
        if not self.ever_acked and not self.degraded:
            return min(self.next_resend_ns, self.await_since_ns + self.startup_timeout_ns)
        limit = self.r.period_ns if self.degraded else self.lockstep_timeout_ns
        if self.degraded:
            return self.await_since_ns + limit
        resend = max(self.next_resend_ns, self.await_since_ns + RESEND_AFTER_NS)
        return min(self.await_since_ns + limit, resend)

    def after_tick(self, k: int, t_s: float) -> None:
        self.r.send_sim_tick(k)
        self.awaiting = k
        self.answered = False  # until SIM_TICK_ACK(k) comes
        self.await_since_ns = self.r.clock()
        self.next_resend_ns = self.await_since_ns + self.resend_ns


class LockstepFollower(Cadence):
    """The operator in lock-step: on SIM_TICK(k) (every frame of tick k arrived before
    it, the bus keeps one sender's order) it parses the buffered frames stamped with k,
    runs tick k, and answers SIM_TICK_ACK(k). A repeated SIM_TICK(k) is answered again;
    one that jumps ahead of k + 1 is refused unless the next one goes on from it (a master
    that ticked on without us), so that one forged tick cannot throw the follower's clock
    far ahead; one that goes back is taken (a restarted master: the application sees its
    time run back)."""

    def __init__(self, runner: EcuRunner, **timeouts: int) -> None:
        super().__init__(runner, **timeouts)
        self.pending: int | None = None  # SIM_TICK received, tick not run yet
        self.jump: int | None = None  # a SIM_TICK ahead of the next, refused until confirmed
        self.buffer: list[can.Message] = []
        self._peer_codec = runner.packer.codec(runner.peer_name)
        self._peer_key = frame_key(self._peer_codec.frame_id, self._peer_codec.is_extended)

    def holding(self) -> bool:
        return self.pending is not None

    def on_frame(self, msg: can.Message) -> None:
        r = self.r
        if frame_key(msg.arbitration_id, msg.is_extended_id) != self._peer_key:
            self.buffer.append(msg)
            return
        number = tick_number_of(self._peer_codec, bytes(msg.data))
        if number is None:  # wrong length: let the parser count it
            number = r.last_run + 1 if r.last_run is not None else 0
        t_ns = number * r.period_ns
        for frame in self.buffer:
            r.parse(t_ns, frame)
        self.buffer.clear()
        if r.parse(t_ns, msg) is None:
            log.warning("SIM_TICK rejected by the parser (tick %d)", number)
            return
        if number == r.last_run:
            r.send_values(r.own_name, {"TickNumber": number}, t_ns / 1e9)
            return
        if r.last_run is not None:
            ahead = (number - r.last_run) % TICK_MODULO
            confirmed = self.jump is not None and number == (self.jump + 1) % TICK_MODULO
            if 1 < ahead < TICK_MODULO // 2 and not confirmed:
                # lock-step ticks advance by one: a jump is taken only when the next tick
                # goes on from it (a master that ticked on without us), never on one frame
                self.jump = number
                r.stats.ticks_refused += 1
                if r.stats.ticks_refused in (1, 10, 100) or r.stats.ticks_refused % 1000 == 0:
                    log.warning(
                        "SIM_TICK %d after %d refused: lock-step ticks advance by one "
                        "(%d refused so far)",
                        number,
                        r.last_run,
                        r.stats.ticks_refused,
                    )
                return
            if ahead != 1:  # back (a restarted master: the application decides) or on
                log.info("SIM_TICK moved from %d to %d", r.last_run, number)
        self.jump = None
        self.pending = number

    def ready(self) -> bool:
        return self.pending is not None

    def take_tick(self) -> int:
        assert self.pending is not None
        k, self.pending = self.pending, None
        return k

    def after_tick(self, k: int, t_s: float) -> None:
        self.r.send_values(self.r.own_name, {"TickNumber": k % TICK_MODULO}, t_s)


class _Realtime(Cadence):
    """Ticks on absolute monotonic deadlines ``t0 + k * T`` (no drift); late ticks run
    back to back to catch up and count as overruns when more than one period late.
    Parser time is the monotonic clock; nobody waits for the peer."""

    def __init__(self, runner: EcuRunner, **timeouts: int) -> None:
        super().__init__(runner, **timeouts)
        self.t0_ns: int | None = None

    def deadline_ns(self, k: int) -> int:
        assert self.t0_ns is not None
        return self.t0_ns + k * self.r.period_ns

    def ready(self) -> bool:
        if self.t0_ns is None:
            self.t0_ns = self.r.clock()
        return self.r.clock() >= self.deadline_ns(self.r.next_tick)

    def next_event_ns(self) -> int:
        if self.t0_ns is None:
            return self.r.clock()
        return self.deadline_ns(self.r.next_tick)

    def tick_time_ns(self, k: int) -> int:
        now_ns = self.r.clock()
        late = now_ns - self.deadline_ns(k)
        stats = self.r.stats
        stats.max_lateness_ns = max(stats.max_lateness_ns, late)
        if late > self.r.period_ns:
            stats.overruns += 1
        return now_ns


class RealtimeMaster(_Realtime):
    """The plant in real time: it still sends SIM_TICK after each tick (logs carry
    simulated time), and takes its peer's SIM_TICK_ACKs as the freshness that an alive
    counter cannot give: once a peer has acknowledged a tick, the peer counts as
    ``answered`` only while ACKs of one of the last :data:`REALTIME_ACK_WINDOW_S` of ticks
    keep coming (frames replayed in a loop carry old tick numbers). A peer that never
    acknowledges (a real ECU knows no SIM_TICK) is not judged by it."""

    def __init__(self, runner: EcuRunner, **timeouts: int) -> None:
        super().__init__(runner, **timeouts)
        self._window_ticks = max(1, round(REALTIME_ACK_WINDOW_S * 1e9 / runner.period_ns))
        self._fresh_until_ns: int | None = None

    def on_peer(self, number: int) -> None:
        sent = self.r.next_tick - 1
        if sent < 0 or (sent - number) % TICK_MODULO >= self._window_ticks:
            self.r.stats.stale_acks += 1
            return
        self._fresh_until_ns = self.r.clock() + round(REALTIME_ACK_WINDOW_S * 1e9)

    def take_tick(self) -> int:
        until = self._fresh_until_ns
        self.answered = until is None or self.r.clock() < until
        return super().take_tick()

    def after_tick(self, k: int, t_s: float) -> None:
        self.r.send_sim_tick(k)


class RealtimeFollower(_Realtime):
    """The operator in real time: acknowledges the last SIM_TICK it saw, once."""

    def __init__(self, runner: EcuRunner, **timeouts: int) -> None:
        super().__init__(runner, **timeouts)
        self.last_seen: int | None = None
        self.last_acked: int | None = None

    def on_peer(self, number: int) -> None:
        self.last_seen = number

    def after_tick(self, k: int, t_s: float) -> None:
        if self.last_seen is not None and self.last_seen != self.last_acked:
            self.r.send_values(self.r.own_name, {"TickNumber": self.last_seen}, t_s)
            self.last_acked = self.last_seen


_CADENCES: dict[tuple[Role, Mode], type[Cadence]] = {
    (Role.MASTER, Mode.LOCKSTEP): LockstepMaster,
    (Role.FOLLOWER, Mode.LOCKSTEP): LockstepFollower,
    (Role.MASTER, Mode.REALTIME): RealtimeMaster,
    (Role.FOLLOWER, Mode.REALTIME): RealtimeFollower,
}


class _Event(Protocol):
    def is_set(self) -> bool: ...


# --------------------------------------------------------------------------- serving


def max_ticks_for(duration_s: float, db: Database | None = None) -> int | None:
    """Ticks in ``duration_s`` simulated seconds (0 = unlimited: None)."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"--duration {duration_s}: must be a finite number of seconds >= 0")
    if duration_s == 0:
        return None
    return max(1, round(duration_s / contract.tick_period_s(db)))


def serve(
    spec: BusSpec,
    make_runner: Callable[[can.BusABC], EcuRunner],
    stop: threading.Event,
    *,
    max_ticks: int | None = None,
    start_hub: bool = False,
    ready_file: str | Path | None = None,
) -> EcuRunner:
    """Open the bus (starting a hub first if asked), run until stopped, close everything.

    Raises :class:`~bus.transports.BusLost` (one line: ``bus lost: hub at ws://...
    closed the connection``) when the link breaks while running, after closing the bus
    and stopping a hub it started.
    """
    hub = start_server(spec) if start_hub else None
    try:
        bus = open_bus(spec)
        try:
            runner = make_runner(bus)
            log.info("%s %s on %s", runner.role.value, runner.mode.value, spec.describe())
            if ready_file is not None:
                Path(ready_file).touch()
            try:
                runner.run(stop, max_ticks=max_ticks)
            except LINK_ERRORS as exc:
                _log_stats(runner)
                raise BusLost(link_lost_message(spec, exc)) from exc
            _log_stats(runner)
            return runner
        finally:
            close_bus(bus)
    finally:
        if hub is not None:
            hub.stop()


def _log_stats(runner: EcuRunner) -> None:
    s = runner.stats
    # authenticated mode (bus.secoc): the frames its verifier refused, too
    auth = f", {s.auth_failed} refused by authentication" if runner.verifier is not None else ""
    log.info(
        "stopped after %d ticks: %d frames sent, %d received, %d ACK timeouts, %d overruns%s",
        s.ticks,
        s.frames_sent,
        s.frames_received,
        s.ack_timeouts,
        s.overruns,
        auth,
    )
