"""The DBC-driven codec: :class:`Packer` (one per transmitting ECU) and :class:`Parser`
(one per receiving ECU), in the opendbc style.

Everything about a message (id, length, signal layout, scaling, range, value table,
cycle time, E2E data id) comes from the cantools database and is precomputed once per
message at construction (:class:`MessageCodec`); the per-frame path is integer shifts
and masks over the frame read as one little-endian (Intel) or big-endian (Motorola) word.

Transmit (:meth:`Packer.pack`)::

    values -> raw (clip to [min, max], count) -> bits, unused bits = 1
           -> protected message: alive counter, then CRC last (bus.e2e.protect)

Receive (:meth:`Parser.update`)::

    frame -> known id? right length?               no: count, log once, ignore
          -> protected: CRC ok? counter ok?         bad: count, fault hysteresis,
                                                         keep the last good values
          -> every raw value within [min, max]?    no: count, log once, ignore frame
          -> take the values, note the time

Validity (:meth:`Parser.valid`): seen at least once, fewer than ``max_counter_faults``
outstanding CRC/counter faults (each bad frame +1, each good one -1, capped at the
maximum), and not stale (last good frame at most ``stale_factor`` x cycle time ago).
Time is passed in (nanoseconds); nothing here reads a clock. Nothing on the receive path
raises on a bad frame: it is counted (``stats``) and logged once per message and kind.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import can
from cantools.database.can import Database, Message, Signal

from bus import e2e
from dbc.contract import e2e_data_id, frame_key, is_multipacket, load_database, messages_by_key

log = logging.getLogger(__name__)

#: Names of the E2E signals of protected messages (written by :func:`bus.e2e.protect`).
CHECKSUM = "Checksum"
COUNTER = "Counter"

#: Receive-side statistics kinds.
PARSER_KINDS = (
    "accepted",
    "unknown_id",
    "bad_length",
    "bad_crc",
    "bad_counter",
    "out_of_range",
    "stale",
    "ignored",
)
#: Transmit-side statistics kinds.
PACKER_KINDS = ("sent", "out_of_range")

#: How many distinct unknown ids get their own log line before they are only counted.
_MAX_LOGGED_UNKNOWN_IDS = 16

Value = float | int | str


@dataclass(frozen=True, slots=True)
class SignalCodec:
    """One signal's layout and scaling, precomputed from the DBC.

    ``shift`` is the position of the signal's least significant bit in the frame read as
    one integer (little-endian for Intel signals, big-endian for Motorola signals).
    ``raw_lo``/``raw_hi`` are the raw values of the DBC's [min, max] (rounded to the
    nearest step), limited to what the bits can hold.
    """

    name: str
    shift: int
    length: int
    mask: int
    signed: bool
    big_endian: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    raw_lo: int
    raw_hi: int
    raw_zero: int  # raw value of physical 0, limited to [raw_lo, raw_hi]
    integer: bool  # scale and offset integral: physical values are ints
    choices: Mapping[int, str] | None
    raw_by_name: Mapping[str, int] | None

    @classmethod
    def from_signal(cls, sig: Signal, frame_length: int) -> SignalCodec:
        if sig.is_float:
            raise ValueError(f"signal {sig.name}: IEEE float signals are not supported")
        if sig.is_multiplexer or sig.multiplexer_ids:
            raise ValueError(f"signal {sig.name}: multiplexed signals are not supported")
        length = sig.length
        big = sig.byte_order == "big_endian"
        if big:
            msb = (frame_length - 1 - sig.start // 8) * 8 + sig.start % 8
            shift = msb - (length - 1)
        else:
            shift = sig.start
        if shift < 0 or shift + length > 8 * frame_length:
            raise ValueError(f"signal {sig.name}: bits outside the {frame_length}-byte frame")
        if sig.is_signed:
            bit_lo, bit_hi = -(1 << (length - 1)), (1 << (length - 1)) - 1
        else:
            bit_lo, bit_hi = 0, (1 << length) - 1
        scale = float(sig.scale)
        offset = float(sig.offset)
        if scale == 0:
            raise ValueError(f"signal {sig.name}: scale 0")
        raw_lo, raw_hi = bit_lo, bit_hi
        bounds = []
        for limit in (sig.minimum, sig.maximum):
            bounds.append(None if limit is None else round((float(limit) - offset) / scale))
        if scale < 0:
            bounds.reverse()
        if bounds[0] is not None:
            raw_lo = max(bit_lo, bounds[0])
        if bounds[1] is not None:
            raw_hi = min(bit_hi, bounds[1])
        choices = None
        raw_by_name = None
        if sig.choices:
            choices = {int(k): str(v) for k, v in sig.choices.items()}
            raw_by_name = {name: raw for raw, name in choices.items()}
        integer = float(scale).is_integer() and float(offset).is_integer()
        return cls(
            name=sig.name,
            shift=shift,
            length=length,
            mask=(1 << length) - 1,
            signed=bool(sig.is_signed),
            big_endian=big,
            scale=scale,
            offset=offset,
            minimum=None if sig.minimum is None else float(sig.minimum),
            maximum=None if sig.maximum is None else float(sig.maximum),
            raw_lo=raw_lo,
            raw_hi=raw_hi,
            raw_zero=min(max(round(-offset / scale), raw_lo), raw_hi),
            integer=integer,
            choices=choices,
            raw_by_name=raw_by_name,
        )

    @property
    def na_raw(self) -> int | None:
        """J1939's "not available" raw value (all ones) when the DBC's range leaves it
        free (an unsigned signal whose maximum is below it), else None."""
        if self.signed:
            return None
        ones = self.mask
        return ones if ones > self.raw_hi else None

    def unavailable_kind(self, raw: int) -> str:
        """What a raw value outside [raw_lo, raw_hi] says, in J1939's terms (SAE J1939-71
        5.1.4): ``"not available"`` (all ones; for whole bytes, the top byte 0xFF),
        ``"error"`` (the one below; the top byte 0xFE), else ``"out of range"``."""
        if not self.signed:
            if self.length % 8 == 0 and self.length > 8:
                top = raw >> (self.length - 8)
                if top == 0xFF:
                    return "not available"
                if top == 0xFE:
                    return "error"
            elif raw == self.mask:
                return "not available"
            elif raw == self.mask - 1:
                return "error"
        return "out of range"

    def raw_of(self, le: Any, be: Any) -> Any:
        """The one bit rule: this signal's raw value in a frame read as one little-endian
        (``le``) and one big-endian (``be``) word. For Python ints (a frame) and numpy
        uint64 arrays (a log's column) alike: shift, mask, then two's complement by
        ``(raw ^ half) - half`` (wrapping in uint64; view it as int64 afterwards)::

            byte 0       byte 1            le = int.from_bytes(data, "little")
            76543210     FEDCBA98  <- bit  raw = (le >> shift) & mask
            .....xxx     xxxxx...          signed: (raw ^ 2**(length-1)) - 2**(length-1)
        """
        raw = ((be if self.big_endian else le) >> self.shift) & self.mask
        if self.signed:
            half = 1 << (self.length - 1)
            raw = (raw ^ half) - half
        return raw

    def to_phys(self, raw: int) -> Value:
        """The engineering value of ``raw``; the VAL name where the value table has one."""
        if self.choices is not None:
            name = self.choices.get(raw)
            if name is not None:
                return name
        if self.integer:
            return int(raw * self.scale + self.offset)
        return raw * self.scale + self.offset

    def resolution(self) -> float:
        """One raw step in engineering units."""
        return abs(self.scale)


@dataclass(frozen=True, slots=True)
class MessageCodec:
    """One message's frame layout, precomputed from the DBC.

    ``signals`` are the data signals (for a protected message, without Checksum and
    Counter, which :func:`bus.e2e.protect` writes). ``padding`` has a 1 in every bit no
    signal covers (frame read as a little-endian integer).
    """

    name: str
    frame_id: int
    is_extended: bool
    length: int
    cycle_ns: int  # 0 = not cyclic
    data_id: int | None  # E2E data id of a protected message
    signals: tuple[SignalCodec, ...]
    padding: int
    has_big_endian: bool
    index: Mapping[str, int] = field(default_factory=dict)
    #: May arrive longer than ``length`` (a J1939 group carried by TP: DM1); the DBC
    #: defines its first ``length`` bytes.
    multipacket: bool = False

    @classmethod
    def from_message(cls, msg: Message) -> MessageCodec:
        length = msg.length
        data_id = e2e_data_id(msg)
        names = {s.name for s in msg.signals}
        protected = data_id is not None and data_id != 0
        if protected:
            if not {CHECKSUM, COUNTER} <= names:
                raise ValueError(f"{msg.name}: E2EDataId but no {CHECKSUM}/{COUNTER} signal")
            crc = msg.get_signal_by_name(CHECKSUM)
            ctr = msg.get_signal_by_name(COUNTER)
            if (crc.start, crc.length, ctr.start, ctr.length) != (0, 8, 8, 4) or length < 2:
                raise ValueError(
                    f"{msg.name}: {CHECKSUM} must be 0|8 and {COUNTER} 8|4 (E2E Profile 1)"
                )
        all_codecs = [SignalCodec.from_signal(s, length) for s in msg.signals]
        covered = 0
        for sc in all_codecs:
            bits = sc.mask << sc.shift
            if sc.big_endian:
                bits = int.from_bytes(bits.to_bytes(length, "big"), "little")
            covered |= bits
        full = (1 << (8 * length)) - 1
        data = tuple(sc for sc in all_codecs if not (protected and sc.name in (CHECKSUM, COUNTER)))
        cycle = msg.cycle_time or 0
        return cls(
            name=msg.name,
            frame_id=msg.frame_id,
            is_extended=bool(msg.is_extended_frame),
            length=length,
            cycle_ns=int(cycle) * 1_000_000,
            data_id=data_id if protected else None,
            signals=data,
            padding=full & ~covered,
            has_big_endian=any(sc.big_endian for sc in data),
            index={sc.name: i for i, sc in enumerate(data)},
            multipacket=is_multipacket(msg),
        )

    @property
    def protected(self) -> bool:
        return self.data_id is not None

    def encode_raw(self, raws: Iterable[int]) -> bytearray:
        """The frame bytes of raw signal values (in ``signals`` order), unused bits 1."""
        le = self.padding
        be = 0
        for sc, raw in zip(self.signals, raws, strict=True):
            if sc.big_endian:
                be |= (raw & sc.mask) << sc.shift
            else:
                le |= (raw & sc.mask) << sc.shift
        if be:
            le |= int.from_bytes(be.to_bytes(self.length, "big"), "little")
        return bytearray(le.to_bytes(self.length, "little"))

    def decode_raw(self, data: bytes | bytearray) -> list[int]:
        """Raw signal values (in ``signals`` order) of a frame of the right length."""
        le = int.from_bytes(data, "little")
        be = int.from_bytes(data, "big") if self.has_big_endian else 0
        return [sc.raw_of(le, be) for sc in self.signals]

    def decode_values(self, raws: Iterable[int]) -> dict[str, Value]:
        return {sc.name: sc.to_phys(raw) for sc, raw in zip(self.signals, raws, strict=True)}


class Reassembled(can.Message):
    """A group reassembled from the J1939 transport protocol (:mod:`bus.j1939`), longer
    than a frame: the one kind of long payload a :class:`Parser` takes, for a message
    that may be multi-packet (:attr:`MessageCodec.multipacket`); a frame that long
    from a bus is still a bad length."""


@lru_cache(maxsize=8)
def message_codecs(db: Database) -> dict[str, MessageCodec]:
    """Every message's :class:`MessageCodec`, by name (built once per database)."""
    return {m.name: MessageCodec.from_message(m) for m in db.messages}


@dataclass
class Stats:
    """Counts by kind: ``total`` over everything, ``messages`` per DBC message name."""

    total: dict[str, int]
    messages: dict[str, dict[str, int]]


class _OnceLog:
    """Logs a warning once per (subject, kind); later occurrences are only counted."""

    def __init__(self) -> None:
        self._seen: set[tuple[str, str]] = set()

    def __call__(self, subject: str, kind: str, text: str, *args: object) -> None:
        key = (subject, kind)
        if key in self._seen:
            return
        self._seen.add(key)
        log.warning(text + " (logged once; further ones only counted in stats)", *args)


class Packer:
    """Packs engineering values into frames; one per transmitting ECU.

    Keeps one alive counter per protected message (0, 1, ..., 14, 0, ...).
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = db or load_database()
        self._codecs = message_codecs(self.db)
        self._counters = dict.fromkeys(self._codecs, 0)
        self._counts = {name: dict.fromkeys(PACKER_KINDS, 0) for name in self._codecs}
        self._once = _OnceLog()

    def codec(self, name: str) -> MessageCodec:
        return self._codecs[name]

    def pack(self, name: str, values: Mapping[str, Value], timestamp: float = 0.0) -> can.Message:
        """The frame of message ``name`` carrying ``values`` (engineering units).

        Every data signal must be given (Checksum/Counter are written here and ignored if
        given). Enums take a VAL name or the raw int. A value beyond [min, max] (by more
        than half a step) is clipped, counted (``stats``) and logged once; NaN packs as
        J1939's "not available" (all ones) where the DBC's range leaves it free, else as
        physical 0 (limited to [min, max]), counted. Unknown message or signal names, unknown VAL
        names and missing signals raise ``ValueError`` (programming errors).
        """
        codec = self._codecs.get(name)
        if codec is None:
            raise ValueError(f"no message {name!r} in the DBC")
        raws = []
        for sc in codec.signals:
            try:
                value = values[sc.name]
            except KeyError:
                raise ValueError(f"{name}: signal {sc.name!r} missing") from None
            raws.append(self._raw(codec, sc, value))
        extra = len(values) - len(codec.signals)
        if extra > 0:
            unknown = set(values) - set(codec.index) - {CHECKSUM, COUNTER}
            if unknown:
                raise ValueError(f"{name}: no signal(s) {sorted(unknown)} in the message")
        data = codec.encode_raw(raws)
        if codec.data_id is not None:
            counter = self._counters[name]
            e2e.protect(codec.data_id, data, counter)
            self._counters[name] = e2e.next_counter(counter)
        self._counts[name]["sent"] += 1
        return can.Message(
            timestamp=timestamp,
            arbitration_id=codec.frame_id,
            is_extended_id=codec.is_extended,
            data=data,
            dlc=codec.length,
        )

    def _raw(self, codec: MessageCodec, sc: SignalCodec, value: Value) -> int:
        if isinstance(value, str):
            if sc.raw_by_name is None or value not in sc.raw_by_name:
                raise ValueError(f"{codec.name}.{sc.name}: no value {value!r} in its table")
            return sc.raw_by_name[value]
        if sc.choices is not None and isinstance(value, int):
            x: float = int(value)  # a raw enum value
        else:
            x = (value - sc.offset) / sc.scale
        lo, hi = sc.raw_lo, sc.raw_hi
        if lo <= x <= hi:
            return round(x)
        # Beyond the raw bounds: within half a step it is rounding, not out of range.
        if x != x:  # NaN: not available (J1939) where the DBC leaves that value free
            if sc.na_raw is not None:
                return sc.na_raw
            self._out_of_range(codec, sc, value)
            return sc.raw_zero
        if x > hi:
            if x >= hi + 0.5:
                self._out_of_range(codec, sc, value)
            return hi
        if x <= lo - 0.5:
            self._out_of_range(codec, sc, value)
        return lo

    def _out_of_range(self, codec: MessageCodec, sc: SignalCodec, value: Value) -> None:
        self._counts[codec.name]["out_of_range"] += 1
        self._once(
            codec.name,
            f"out_of_range:{sc.name}",
            "pack %s.%s: %r outside [%s, %s], clipped",
            codec.name,
            sc.name,
            value,
            sc.minimum,
            sc.maximum,
        )

    def counter(self, name: str) -> int:
        """The alive counter the next frame of ``name`` will carry."""
        return self._counters[name]

    @property
    def stats(self) -> Stats:
        messages = {n: dict(c) for n, c in self._counts.items()}
        total = {k: sum(c[k] for c in messages.values()) for k in PACKER_KINDS}
        return Stats(total=total, messages=messages)


class _MessageState:
    """Receive state of one message."""

    __slots__ = (
        "cache",
        "codec",
        "counter",
        "counts",
        "double_ns",
        "double_open",
        "faults",
        "last_data",
        "last_ns",
        "payload",
        "raws",
        "repeats",
        "second_sender_ns",
        "second_senders",
        "stale_noted",
        "stale_ns",
        "unavailable",
    )

    def __init__(self, codec: MessageCodec, stale_factor: float) -> None:
        self.codec = codec
        self.stale_ns = round(stale_factor * codec.cycle_ns)  # 0 = never stale
        self.last_ns: int | None = None
        self.counter: int | None = None
        self.faults = 0
        self.raws: list[int] | None = None
        self.cache: dict[str, Value] | None = None
        self.stale_noted = False
        self.unavailable: set[str] = set()  # signals the last frame gave no value
        self.last_data: bytes | None = None  # the last frame whose CRC was good
        self.payload: bytes | None = None  # the last accepted, when longer than a frame
        self.second_sender_ns: int | None = None  # when two senders were last seen
        self.second_senders = 0
        self.double_ns: int | None = None  # when one counter last came with two payloads
        self.double_open = False  # that double waits for the next frame to tell what it is
        self.repeats = 0  # frames in a row with the counter of the one before
        self.counts = dict.fromkeys(PARSER_KINDS, 0)


class Parser:
    """Checks and decodes received frames; one per receiving ECU.

    ``messages`` selects the DBC messages to track (default: all); frames of other DBC
    messages are counted as ``ignored``. ``stale_factor`` x cycle time is the staleness
    limit; ``max_counter_faults`` the CRC/counter fault level at which a message turns
    invalid. A value outside the DBC's range (J1939's "not available" and "error" raw
    values among them) makes that parameter unavailable, never the frame: the others
    are taken, it keeps its last good value (:meth:`available` says which).
    """

    def __init__(
        self,
        db: Database | None = None,
        messages: Iterable[str] | None = None,
        *,
        stale_factor: float = 10.0,
        max_counter_faults: int = 5,
    ) -> None:
        if stale_factor <= 0:
            raise ValueError("stale_factor must be > 0")
        if max_counter_faults < 1:
            raise ValueError("max_counter_faults must be >= 1")
        self.db = db or load_database()
        codecs = message_codecs(self.db)
        names = list(codecs) if messages is None else list(messages)
        for n in names:
            if n not in codecs:
                raise ValueError(f"no message {n!r} in the DBC")
        self.max_counter_faults = max_counter_faults
        self._states = {n: _MessageState(codecs[n], stale_factor) for n in names}
        # by frame_key: a J1939 frame is its message at any priority (dbc.contract)
        self._known_ids = set(messages_by_key(self.db))
        self._by_id = {
            frame_key(s.codec.frame_id, s.codec.is_extended): s for s in self._states.values()
        }
        self._unknown_ids: dict[int, int] = {}
        self._other = dict.fromkeys(("unknown_id", "ignored"), 0)
        self._now_ns = 0
        self._once = _OnceLog()

    @property
    def names(self) -> list[str]:
        """The tracked messages."""
        return list(self._states)

    def update(self, t_ns: int, msg: can.Message) -> str | None:
        """Feed one received frame at simulated time ``t_ns``.

        Returns the message name when the frame's values were taken, else None.
        """
        if msg.is_error_frame or msg.is_remote_frame:
            self._other["ignored"] += 1
            return None
        key = frame_key(msg.arbitration_id, msg.is_extended_id)
        st = self._by_id.get(key)
        if st is None:
            if key in self._known_ids:
                self._other["ignored"] += 1
            else:
                self._unknown(msg)
            return None
        codec = st.codec
        data = msg.data
        payload = None
        if msg.dlc != codec.length or len(data) != codec.length:
            if codec.multipacket and len(data) > codec.length and isinstance(msg, Reassembled):
                payload = bytes(data)  # reassembled from TP: the DBC defines the head
                data = data[: codec.length]
            else:
                self._bad_length(st, msg)
                return None
        self._note_stale(st, t_ns)
        self._now_ns = t_ns
        if codec.data_id is not None and not self._check_e2e(st, data):
            return None
        raws = codec.decode_raw(data)
        for i, (sc, raw) in enumerate(zip(codec.signals, raws, strict=True)):
            if raw < sc.raw_lo or raw > sc.raw_hi:
                self._unavailable(st, i, sc, raw)
                raws[i] = st.raws[i] if st.raws is not None else sc.raw_zero
            elif st.unavailable:
                st.unavailable.discard(sc.name)
        st.raws = raws
        st.cache = None
        st.payload = payload
        st.last_ns = t_ns
        st.stale_noted = False
        st.counts["accepted"] += 1
        return codec.name

    def _bad_length(self, st: _MessageState, msg: can.Message) -> None:
        codec = st.codec
        st.counts["bad_length"] += 1
        self._once(
            codec.name,
            "bad_length",
            "%s: frame of %d bytes (dlc %d), expected %d; ignored",
            codec.name,
            len(msg.data),
            msg.dlc,
            codec.length,
        )

    def _unavailable(self, st: _MessageState, i: int, sc: SignalCodec, raw: int) -> None:
        """One parameter the frame does not give (J1939: a value is unavailable, never
        the frame): its last good value is kept and it is marked unavailable."""
        st.counts["out_of_range"] += 1
        st.unavailable.add(sc.name)
        kind = sc.unavailable_kind(raw)
        self._once(
            st.codec.name,
            f"unavailable:{sc.name}",
            "%s.%s: raw %d (%s; %r outside [%s, %s]): last good value kept",
            st.codec.name,
            sc.name,
            raw,
            kind,
            raw * sc.scale + sc.offset,
            sc.minimum,
            sc.maximum,
        )

    def available(self, name: str, signal: str) -> bool:
        """Whether the last frame of ``name`` gave ``signal`` a value (not J1939's "not
        available" or "error", nor outside the DBC's range); when not, :meth:`values`
        holds its last good value."""
        return signal not in self._state(name).unavailable

    def _check_e2e(self, st: _MessageState, data: bytes | bytearray) -> bool:
        """CRC then counter, with fault hysteresis. True when the values may be taken."""
        codec = st.codec
        assert codec.data_id is not None
        if data[0] != e2e.crc8_profile1(codec.data_id, data):
            st.counts["bad_crc"] += 1
            st.faults = min(st.faults + 1, self.max_counter_faults)
            self._once(codec.name, "bad_crc", "%s: CRC mismatch; last good values kept", codec.name)
            return False
        counter = data[1] & 0x0F
        frame = bytes(data)
        self._check_senders(st, counter, frame)
        st.last_data = frame
        if counter == e2e.COUNTER_INVALID:
            st.counts["bad_counter"] += 1
            st.faults = min(st.faults + 1, self.max_counter_faults)
            self._once(codec.name, "counter_invalid", "%s: counter 15 (invalid)", codec.name)
            return False
        if st.counter is not None and counter != e2e.next_counter(st.counter):
            st.counts["bad_counter"] += 1
            st.faults = min(st.faults + 1, self.max_counter_faults)
            self._once(
                codec.name,
                "bad_counter",
                "%s: counter %d after %d",
                codec.name,
                counter,
                st.counter,
            )
        elif st.faults > 0:
            st.faults -= 1
        st.counter = counter
        return st.faults < self.max_counter_faults

    def _check_senders(self, st: _MessageState, counter: int, frame: bytes) -> None:
        """One counter value with two payloads (a double) is a second sender following the
        counter, or a counter that stopped; the next frame tells: the counter going on
        after it is two senders (:meth:`second_sender_ns`), the same value a third time a
        stuck counter (the counter check rejects those)."""
        if counter == st.counter:
            st.repeats += 1
            if st.repeats == 1 and frame != st.last_data:
                st.double_ns = self._now_ns
                st.double_open = True
            elif st.repeats > 1 and st.double_open:
                st.double_open = False
                self._once(
                    st.codec.name, "stuck_counter", "%s: counter %d stuck", st.codec.name, counter
                )
            return
        if st.double_open and st.counter is not None and counter == e2e.next_counter(st.counter):
            st.second_sender_ns = st.double_ns
            st.second_senders += 1
            self._once(
                st.codec.name,
                "second_sender",
                "%s: counter %d twice with different data, then on: a second sender",
                st.codec.name,
                st.counter,
            )
        st.double_open = False
        st.repeats = 0

    def _unknown(self, msg: can.Message) -> None:
        self._other["unknown_id"] += 1
        aid = msg.arbitration_id
        n = self._unknown_ids.get(aid)
        if n is None and len(self._unknown_ids) < _MAX_LOGGED_UNKNOWN_IDS:
            log.warning(
                "unknown frame id 0x%X (%s); ignored (logged once per id)",
                aid,
                "extended" if msg.is_extended_id else "standard",
            )
        if n is not None or len(self._unknown_ids) < _MAX_LOGGED_UNKNOWN_IDS:
            self._unknown_ids[aid] = (n or 0) + 1

    def _note_stale(self, st: _MessageState, t_ns: int) -> bool:
        """Whether the message is stale at ``t_ns``; counts each stale episode once."""
        if st.last_ns is None or st.stale_ns == 0 or t_ns - st.last_ns <= st.stale_ns:
            return False
        if not st.stale_noted:
            st.stale_noted = True
            st.counts["stale"] += 1
            self._once(
                st.codec.name,
                "stale",
                "%s: no good frame for %.3f s (limit %.3f s)",
                st.codec.name,
                (t_ns - st.last_ns) / 1e9,
                st.stale_ns / 1e9,
            )
        return True

    def _state(self, name: str) -> _MessageState:
        try:
            return self._states[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not tracked by this parser") from None

    def values(self, name: str) -> dict[str, Value]:
        """The last good values of ``name`` (enums as VAL names).

        Before the first good frame: every signal at physical 0 (limited to [min, max])
        (check :meth:`valid` first). The dict is shared until the next good frame: do not
        modify it.
        """
        st = self._state(name)
        if st.cache is None:
            codec = st.codec
            raws = st.raws
            if raws is None:
                raws = [sc.raw_zero for sc in codec.signals]
            st.cache = codec.decode_values(raws)
        return st.cache

    def numbers(self, name: str) -> dict[str, float]:
        """The last good values of ``name`` as numbers (enums as their raw values, as a
        log's decoded columns hold them); before the first good frame, physical 0."""
        st = self._state(name)
        raws = st.raws if st.raws is not None else [sc.raw_zero for sc in st.codec.signals]
        return {
            sc.name: raw * sc.scale + sc.offset
            for sc, raw in zip(st.codec.signals, raws, strict=True)
        }

    def valid(self, name: str, t_ns: int) -> bool:
        """Seen, fewer than ``max_counter_faults`` CRC/counter faults, and not stale."""
        st = self._state(name)
        if st.last_ns is None or st.faults >= self.max_counter_faults:
            return False
        return not self._note_stale(st, t_ns)

    def all_valid(self, t_ns: int, names: Iterable[str] | None = None) -> bool:
        """Every one of ``names`` (default: every tracked message) :meth:`valid`."""
        result = True
        for n in self._states if names is None else names:
            if not self.valid(n, t_ns):
                result = False  # go on: every stale one gets counted
        return result

    def payload(self, name: str) -> bytes | None:
        """The whole payload of the last accepted ``name`` when it came longer than its
        DBC frame (a multi-packet group reassembled from TP, e.g. a DM1 with several
        DTCs; :meth:`values` decode its first frame), else None."""
        return self._state(name).payload

    def last_seen_ns(self, name: str) -> int | None:
        """Simulated time of the last good frame of ``name``, None before the first."""
        return self._state(name).last_ns

    def second_sender_ns(self, name: str) -> int | None:
        """When ``name`` last arrived twice with one alive counter and different data,
        and then with the next counter (two senders of it, each following the counter: an
        impostor, a second controller), None if never."""
        return self._state(name).second_sender_ns

    def double_counter_ns(self, name: str) -> int | None:
        """When ``name`` last arrived twice with one alive counter and different data: a
        second sender or a stuck counter, which the next frame tells apart; a receiver
        that must not wait for it goes safe at once. None if never."""
        return self._state(name).double_ns

    def counter_faults(self, name: str) -> int:
        """The outstanding CRC/counter fault level of ``name`` (0..max_counter_faults)."""
        return self._state(name).faults

    @property
    def unknown_ids(self) -> dict[int, int]:
        """Counts of frames with unknown ids, by id (the first few distinct ids only)."""
        return dict(self._unknown_ids)

    @property
    def stats(self) -> Stats:
        messages = {n: dict(s.counts) for n, s in self._states.items()}
        total = {k: sum(c[k] for c in messages.values()) for k in PARSER_KINDS}
        for k, v in self._other.items():
            total[k] += v
        return Stats(total=total, messages=messages)
