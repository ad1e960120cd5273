"""A fault-injecting bus around any other: ``-i faulty`` (python-can interface plug-in).

Frames pass through a list of :class:`Fault` rules, each one kind of damage to the
frames it selects (by DBC message name or id, direction and time window), with a
probability drawn from one seeded generator, so the same frames in the same order get
the same damage (lock-step runs are reproducible).

Kinds (``direction`` ``rx``: frames this node receives; ``tx``: frames it sends):

- ``drop``: the frame is lost;
- ``blackout``: every selected frame in the window is lost (``drop`` at probability 1);
- ``duplicate``: the frame arrives twice;
- ``corrupt``: one bit of the data is flipped (the E2E CRC must catch it);
- ``cut``: the frame is cut off after ``keep_bytes`` bytes (dlc shortened);
- ``delay`` (rx only): the frame arrives ``delay_ms`` ± ``jitter_ms`` (uniform) later on
  the bus clock (:meth:`FaultyBus.delay_clock`: in lock-step, ticks later);
  frames overtake one another when the jitter exceeds their spacing, unless
  ``keep_order = true``: then a frame never overtakes an earlier delayed frame of its
  own id (latency jitter as a CAN bus has it: one sender's frames of one id stay in
  order);
- ``reorder`` (rx only): the frame is held back and delivered after the next one;
- ``stuck_counter``: the alive counter of an E2E-protected frame stays at the value it had
  in the first frame the rule touched (per id), the CRC made right again (a sender whose
  counter is stuck: only the counter check can tell).

Time: ``clock = "bus"`` (default) measures windows in the simulated time of the last
``SIM_TICK`` seen (wall seconds since the bus was opened until the first one), so a
window means the same moment of a session in lock-step and in real time; ``"wall"``:
seconds since the bus was opened.

Use it by name with any inner transport: ``-i faulty -c default`` and
``CAN_CONFIG='{"inner_interface": "loaderbus", "faults": "faults.toml"}'``, or wrap a bus
in-process with :meth:`FaultyBus.around`. The fault file::

    seed = 7
    clock = "bus"
    [[fault]]
    kind = "drop"
    probability = 0.05
    [[fault]]
    kind = "blackout"
    start_s = 10.0
    end_s = 10.5
    messages = ["MACHINE_CONTROLS"]
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
import time
import tomllib
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import can

from bus import e2e
from bus.frames import copy_frame
from bus.transports.base import BusSpec, Provider
from dbc import contract
from dbc.errors import BadInput

KINDS = ("drop", "blackout", "duplicate", "corrupt", "cut", "delay", "reorder", "stuck_counter")
_RX_ONLY = ("delay", "reorder")
DIRECTIONS = ("rx", "tx", "both")
CLOCKS = ("bus", "wall")
#: Largest fault file read, bytes.
MAX_FILE_BYTES = 1 << 20


class FaultSpecError(BadInput):
    """A fault rule or file that cannot be used."""


@dataclass(frozen=True)
class Fault:
    """One rule: ``kind`` applied with ``probability`` to the selected frames."""

    kind: str
    probability: float = 1.0
    messages: frozenset[int] = frozenset()  # frame ids; empty: every frame
    direction: str = "rx"
    start_s: float = 0.0
    end_s: float = math.inf
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    keep_bytes: int = 0
    keep_order: bool = False

    def selects(self, msg: can.Message, t_s: float, direction: str) -> bool:
        if self.direction != "both" and self.direction != direction:
            return False
        if not self.start_s <= t_s < self.end_s:
            return False
        if not self.messages:
            return True
        return contract.frame_key(msg.arbitration_id, msg.is_extended_id)[0] in self.messages


@dataclass
class FaultPlan:
    """The rules, the seed and the clock of one faulty bus."""

    faults: list[Fault] = field(default_factory=list)
    seed: int = 0
    clock: str = "bus"


def _number(rule: Mapping[str, Any], key: str, default: float, lo: float, hi: float) -> float:
    value = rule.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FaultSpecError(f"fault {key}: a number is needed, not {value!r}")
    value = float(value)
    if math.isnan(value) or not lo <= value <= hi:
        raise FaultSpecError(f"fault {key} = {value!r}: must be within [{lo:g}, {hi:g}]")
    return value


def _frame_ids(names: Iterable[Any]) -> frozenset[int]:
    """The ids a fault's ``messages`` name, without J1939 priority (a message is damaged
    at whatever priority it is sent)."""
    db = contract.load_database()
    ids = set()
    for name in names:
        if isinstance(name, int) and not isinstance(name, bool):
            ids.add(contract.frame_key(name, name > 0x7FF)[0])
            continue
        try:
            ids.add(contract.message_key(db.get_message_by_name(str(name)))[0])
        except KeyError:
            raise FaultSpecError(f"fault messages: {name!r} is not a message of the DBC") from None
    return frozenset(ids)


def parse_fault(rule: Mapping[str, Any]) -> Fault:
    """One rule from its table (keys as in the module's docstring)."""
    known = {
        "kind", "probability", "messages", "direction", "start_s", "end_s",
        "delay_ms", "jitter_ms", "keep_bytes", "keep_order",
    }  # fmt: skip
    unknown = sorted(set(rule) - known)
    if unknown:
        raise FaultSpecError(f"fault: unknown key(s) {', '.join(unknown)}")
    kind = rule.get("kind")
    if kind not in KINDS:
        raise FaultSpecError(f"fault kind {kind!r}: one of {', '.join(KINDS)}")
    direction = rule.get("direction", "rx")
    if direction not in DIRECTIONS:
        raise FaultSpecError(f"fault direction {direction!r}: one of {', '.join(DIRECTIONS)}")
    if kind in _RX_ONLY and direction != "rx":
        raise FaultSpecError(f"fault kind {kind!r} works on received frames only (direction rx)")
    messages = rule.get("messages", [])
    if isinstance(messages, str | int):
        messages = [messages]
    start = _number(rule, "start_s", 0.0, 0.0, math.inf)
    end = _number(rule, "end_s", math.inf, 0.0, math.inf)
    if end <= start:
        raise FaultSpecError(f"fault window: end_s {end:g} must be after start_s {start:g}")
    keep_order = rule.get("keep_order", False)
    if not isinstance(keep_order, bool):
        raise FaultSpecError(f"fault keep_order = {keep_order!r}: true or false")
    return Fault(
        kind=kind,
        probability=_number(rule, "probability", 1.0, 0.0, 1.0),
        messages=_frame_ids(messages),
        direction=direction,
        start_s=start,
        end_s=end,
        delay_ms=_number(rule, "delay_ms", 0.0, 0.0, 60_000.0),
        jitter_ms=_number(rule, "jitter_ms", 0.0, 0.0, 60_000.0),
        keep_bytes=int(_number(rule, "keep_bytes", 0, 0, 63)),
        keep_order=keep_order,
    )


def parse_plan(data: Mapping[str, Any]) -> FaultPlan:
    """A plan from a mapping: ``seed``, ``clock`` and a list ``fault`` of rules."""
    unknown = sorted(set(data) - {"seed", "clock", "fault"})
    if unknown:
        raise FaultSpecError(f"fault plan: unknown key(s) {', '.join(unknown)}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise FaultSpecError(f"fault plan seed: an integer is needed, not {seed!r}")
    clock = data.get("clock", "bus")
    if clock not in CLOCKS:
        raise FaultSpecError(f"fault plan clock {clock!r}: one of {', '.join(CLOCKS)}")
    rules = data.get("fault", [])
    if not isinstance(rules, list) or not all(isinstance(r, Mapping) for r in rules):
        raise FaultSpecError("fault plan: 'fault' must be a list of tables")
    return FaultPlan([parse_fault(r) for r in rules], seed, clock)


def load_plan(path: str | Path) -> FaultPlan:
    """A plan from a TOML file (one line naming the file when it cannot be used)."""
    p = Path(path)
    try:
        if not p.is_file():
            raise FaultSpecError(f"{p}: not a fault file")
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
        if len(raw) > MAX_FILE_BYTES:
            raise FaultSpecError(f"{p}: larger than {MAX_FILE_BYTES} bytes")
        return parse_plan(tomllib.loads(raw.decode("utf-8")))
    except FaultSpecError as exc:
        text = str(exc)
        raise FaultSpecError(text if text.startswith(str(p)) else f"{p}: {text}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise FaultSpecError(f"{p}: {exc}") from None


Faults = FaultPlan | str | Path | Mapping[str, Any] | Sequence[Any] | None


def _plan_of(faults: Faults, seed: int | None, clock: str | None) -> FaultPlan:
    if faults is None:
        plan = FaultPlan()
    elif isinstance(faults, FaultPlan):
        plan = faults
    elif isinstance(faults, str | Path):
        plan = load_plan(faults)
    elif isinstance(faults, Mapping):
        plan = parse_plan(faults)
    else:
        rules = cast(Sequence[Fault | Mapping[str, Any]], faults)
        plan = FaultPlan([f if isinstance(f, Fault) else parse_fault(f) for f in rules])
    if seed is not None:
        plan = FaultPlan(plan.faults, int(seed), plan.clock)
    if clock is not None:
        if clock not in CLOCKS:
            raise FaultSpecError(f"fault clock {clock!r}: one of {', '.join(CLOCKS)}")
        plan = FaultPlan(plan.faults, plan.seed, clock)
    return plan


def _copy(msg: can.Message, data: bytes | bytearray | None = None) -> can.Message:
    return copy_frame(msg, data)


class FaultyBus(can.BusABC):
    """A bus that damages frames on their way in and out of an inner bus."""

    def __init__(
        self,
        channel: Any = None,
        *,
        inner_interface: str = "loaderbus",
        inner: can.BusABC | None = None,
        faults: Faults = None,
        seed: int | None = None,
        clock: str | None = None,
        inner_kwargs: Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        self.plan = _plan_of(faults, seed, clock)
        if inner is None:
            if inner_interface == "faulty":
                raise FaultSpecError("faulty: the inner interface cannot be faulty itself")
            inner = can.Bus(interface=inner_interface, channel=channel, **dict(inner_kwargs or {}))
        self.inner = inner
        self.channel_info = f"faulty({getattr(inner, 'channel_info', channel)})"
        self._rng = random.Random(self.plan.seed)
        self._opened = time.monotonic()
        self._sim_s: float | None = None
        self._sim_wall = 0.0  # monotonic time the last SIM_TICK was seen
        tick = contract.load_database().get_message_by_name(contract.SIM_TICK)
        self._tick_id, self._tick_key = tick.frame_id, contract.message_key(tick)
        self._held: list[tuple[float, int, can.Message]] = []  # delayed: (due, seq, msg)
        self._last_due: dict[tuple[int, bool], float] = {}  # keep_order: latest due per id
        self._stuck: dict[tuple[int, tuple[int, bool]], int] = {}  # (rule, id) -> counter
        db = contract.load_database()
        self._data_ids = {
            contract.message_key(m): data_id
            for m in db.messages
            if (data_id := contract.e2e_data_id(m))
        }
        self._seq = itertools.count()
        self._reordered: can.Message | None = None
        self._ready: list[can.Message] = []
        #: How many frames each kind of fault touched, per direction (``"rx drop"``).
        self.counts: Counter[str] = Counter()
        super().__init__(channel=channel, **kwargs)

    @classmethod
    def around(
        cls, bus: can.BusABC, faults: Faults, *, seed: int | None = None, clock: str | None = None
    ) -> FaultyBus:
        """Wrap a bus already open (in-process sessions, tests)."""
        channel = getattr(bus, "channel_info", None)
        return cls(channel, inner=bus, faults=faults, seed=seed, clock=clock)

    # ------------------------------------------------------------------ the clock
    def now_s(self) -> float:
        """The fault clock: simulated time of the last SIM_TICK (``bus``), else wall."""
        if self.plan.clock == "bus" and self._sim_s is not None:
            return self._sim_s
        return time.monotonic() - self._opened

    def delay_clock(self) -> float:
        """The clock delayed frames wait on: the fault clock running on with the wall clock
        since its last SIM_TICK (``bus``), so that in lock-step a delayed frame comes as
        many ticks late as its delay spans, and in real time as late as the wall says."""
        if self.plan.clock == "bus" and self._sim_s is not None:
            return self._sim_s + (time.monotonic() - self._sim_wall)
        return time.monotonic() - self._opened

    def _saw(self, msg: can.Message) -> None:
        key = contract.frame_key(msg.arbitration_id, msg.is_extended_id)
        if key == self._tick_key and self.plan.clock == "bus":
            # SIM_TICK's SimTime: decode through the contract (no second table of its layout)
            try:
                values = contract.load_database().decode_message(self._tick_id, bytes(msg.data))
            except (KeyError, ValueError, TypeError):
                return
            value = values.get("SimTime") if isinstance(values, dict) else None
            if isinstance(value, int | float):
                before = self.delay_clock()
                first = self._sim_s is None
                self._sim_s, self._sim_wall = float(value), time.monotonic()
                shift = self.delay_clock() - before
                if first or shift < 0:  # a new time base: the waits stay as long
                    self._held = [(due + shift, n, m) for due, n, m in self._held]
                    heapq.heapify(self._held)
                    self._last_due = {k: due + shift for k, due in self._last_due.items()}

    # ------------------------------------------------------------------ the damage
    def _damage(self, msg: can.Message, direction: str) -> list[can.Message]:
        """What becomes of one frame: none, one (perhaps changed) or two."""
        out = [msg]
        t_s = self.now_s()
        for index, fault in enumerate(self.plan.faults):
            if not out or not fault.selects(msg, t_s, direction):
                continue
            if fault.probability < 1.0 and self._rng.random() >= fault.probability:
                continue
            self.counts[f"{direction} {fault.kind}"] += 1
            kind = fault.kind
            if kind in ("drop", "blackout"):
                return []
            if kind == "duplicate":
                out = [out[0], _copy(out[0])]
            elif kind == "corrupt" and len(out[0].data):
                data = bytearray(out[0].data)
                bit = self._rng.randrange(8 * len(data))
                data[bit // 8] ^= 1 << (bit % 8)
                out = [_copy(m, data) for m in out]
            elif kind == "cut":
                out = [_copy(m, bytes(m.data)[: fault.keep_bytes]) for m in out]
            elif kind == "delay":
                spread = self._rng.uniform(-fault.jitter_ms, fault.jitter_ms)
                due = self.delay_clock() + max(0.0, fault.delay_ms + spread) / 1000.0
                if fault.keep_order:
                    key = contract.frame_key(msg.arbitration_id, msg.is_extended_id)
                    due = max(due, self._last_due.get(key, due))
                    self._last_due[key] = due
                for m in out:
                    heapq.heappush(self._held, (due, next(self._seq), m))
                return []
            elif kind == "stuck_counter":
                key = contract.frame_key(msg.arbitration_id, msg.is_extended_id)
                data_id = self._data_ids.get(key)
                if data_id is not None and len(out[0].data) >= 2:
                    counter = self._stuck.setdefault((index, key), out[0].data[1] & 0x0F)
                    if counter != e2e.COUNTER_INVALID:
                        data = bytearray(out[0].data)
                        e2e.protect(data_id, data, counter)
                        out = [_copy(m, data) for m in out]
            elif kind == "reorder" and self._reordered is None:
                self._reordered = out[0]  # delivered after the next frame that passes
                return []
        return out

    # ------------------------------------------------------------------ python-can
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._saw(msg)
        for m in self._damage(msg, "tx"):
            self.inner.send(m, timeout)

    def _take(self, msg: can.Message) -> None:
        self._saw(msg)
        passed = self._damage(msg, "rx")
        if passed and self._reordered is not None and self._reordered is not msg:
            held, self._reordered = self._reordered, None
            passed = [*passed, held]
        self._ready.extend(passed)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            now = time.monotonic()
            clock = self.delay_clock()
            while self._held and self._held[0][0] <= clock:
                self._ready.append(heapq.heappop(self._held)[2])
            if self._ready:
                return self._ready.pop(0), False
            wait = None if deadline is None else max(0.0, deadline - now)
            if self._held:
                until_due = max(0.0, self._held[0][0] - clock)
                wait = until_due if wait is None else min(wait, until_due)
            msg = self.inner.recv(wait)
            if msg is not None:
                self._take(msg)
                continue
            if deadline is not None and time.monotonic() >= deadline and not self._due():
                return None, False

    def _due(self) -> bool:
        return bool(self._ready) or bool(self._held and self._held[0][0] <= self.delay_clock())

    def fileno(self) -> int:
        return -1  # frames may be held here: callers must not select on the inner socket

    def shutdown(self) -> None:
        try:
            self.inner.shutdown()
        finally:
            super().shutdown()


class FaultyProvider(Provider):
    """``faulty``: as physical as its inner bus (the interlock asks the inner provider)."""

    interface = "faulty"

    def __init__(self, lookup: Callable[[str], Provider]) -> None:
        self._lookup = lookup

    def _inner(self, spec: BusSpec) -> BusSpec:
        inner = str(spec.kwargs.get("inner_interface", "loaderbus"))
        if inner == self.interface:
            raise FaultSpecError("faulty: the inner interface cannot be faulty itself")
        return BusSpec(inner, spec.channel, spec.bitrate, spec.kwargs.get("inner_kwargs", {}))

    def default_channel(self) -> str | None:
        return self._lookup("loaderbus").default_channel()

    def check(self, spec: BusSpec) -> None:
        inner = self._inner(spec)
        self._lookup(inner.interface).check(inner)

    def may_be_physical(self, spec: BusSpec) -> bool:
        inner = self._inner(spec)
        return self._lookup(inner.interface).may_be_physical(inner)
