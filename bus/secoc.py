"""The optional authenticated mode of the proprietary groups, after AUTOSAR SecOC.

The E2E CRC and alive counter (:mod:`bus.e2e`) are public: a sender that computes them is
taken. In authenticated mode every frame of an E2E-protected group (the DBC's proprietary
B groups, :func:`dbc.contract.authenticated_messages`) travels as a secured PDU split in
two, as SecOC does when the authentic PDU leaves no room (classic CAN, 8 full bytes): the
frame itself, unchanged, and just before it an authenticator frame ``SECOC_<NODE>`` from
the same node (the cryptographic PDU; its layout is the DBC's, read here through the
codec)::

    SECOC_<NODE>   byte 0      Checksum     E2E Profile 1 CRC-8 of this frame
                   byte 1      Counter      this frame's alive counter (low nibble)
                               LinkCounter  the authenticated frame's alive counter (high)
                   byte 2      LinkPgn      the authenticated group's PGN, low byte
                   bytes 3-4   Freshness    the freshness value's low 16 bits (Intel)
                   bytes 5-7   Mac          the MAC's leftmost 24 bits (Intel)

    MAC = AES-128-CMAC(key, E2EDataId (2 bytes, big-endian)
                            || the authenticated frame's 8 bytes
                            || the full freshness value (8 bytes, big-endian))

The truncation lengths are the DBC signals' (``Freshness``, ``Mac``).

Freshness (one rule for lock-step and real time): a counter per authenticated group, kept
whole by its sender (+1 per frame, the first frame 1) and by each receiver (the last value
it accepted, 0 at the start). The receiver rebuilds the whole value from the truncated
one as AUTOSAR does (:func:`reconstruct`: the received low bits above the last accepted
ones, else the next epoch), so the value is always greater than the last accepted and
at most 2**16 beyond it (the acceptance window); a replayed pair carries an old value,
which rebuilds into the next epoch and fails its MAC (counted as ``replayed`` when the
MAC fits the old value). Counters advance with frames, not the clock: a lock-step run
is bit-identical run to run. A sender that restarts starts at 1 again and is refused
until its receivers restart too (AUTOSAR keeps the counter in non-volatile memory or
resynchronises it; neither is done here).

Receiving (:meth:`Verifier.check`): an authenticator is kept, by its sender, group and
link counter, for ``max_age_ns``; a frame of an authenticated group is taken only when an
authenticator of it that arrived before it verifies (the authenticator is then used up);
otherwise it is refused (``no_authenticator``, ``bad_mac``, ``replayed``) and never
reaches the parser, whose validity rules (staleness) then do the rest. An authenticator
that fails to verify stays kept, so that a forged frame between it and its own frame
takes nothing from the genuine one.

Pure and machine-agnostic: no clock (time is passed in), no I/O but :func:`load_key`.
"""

from __future__ import annotations

import enum
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import can
from cantools.database.can import Database
from cryptography.hazmat.primitives.ciphers.algorithms import AES
from cryptography.hazmat.primitives.cmac import CMAC

from bus import e2e
from bus.codec import MessageCodec, Packer, message_codecs
from dbc import contract
from dbc.errors import BadInput
from dbc.files import check_regular, read_text

#: An AES-128 key: 16 bytes, written in the key file as 32 hexadecimal digits.
KEY_BYTES = 16
#: Bytes of the whole freshness value in the MAC's input.
FRESHNESS_BYTES = 8
#: The key file's mode bits that refuse it: readable or writable by others, or writable
#: by the group (``chmod 600`` or ``640`` are fine).
_UNSAFE_MODE = stat.S_IROTH | stat.S_IWOTH | stat.S_IWGRP
#: A key file is 32 hex digits and white space; anything much larger is something else.
_MAX_KEY_FILE_BYTES = 4096


class SecOCKeyError(BadInput):
    """A SecOC key file that cannot be used (exit 2)."""


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The 16-byte key of a key file: 32 hex digits (surrounding white space allowed), in
    a regular file that others can neither read nor write."""
    p = Path(path)
    try:
        size = check_regular(p, "SecOC key file").stat().st_size
        if size > _MAX_KEY_FILE_BYTES:
            raise BadInput(f"{p}: {size} bytes, not a key file of {2 * KEY_BYTES} hex digits")
        text = read_text(p, "SecOC key file", limit=_MAX_KEY_FILE_BYTES)
        mode = p.stat().st_mode
    except BadInput as exc:
        raise SecOCKeyError(f"--secoc-key: {exc}") from None
    except OSError as exc:  # gone since the read
        raise SecOCKeyError(f"--secoc-key {p}: {(exc.strerror or str(exc)).lower()}") from None
    if mode & _UNSAFE_MODE:
        raise SecOCKeyError(
            f"--secoc-key {p}: mode {stat.S_IMODE(mode):03o} lets others read or change the "
            f"key; chmod 600 {p}"
        )
    digits = text.strip()
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise SecOCKeyError(
            f"--secoc-key {p}: not hexadecimal; the file holds {2 * KEY_BYTES} hex digits "
            f"(an AES-128 key)"
        ) from None
    if len(key) != KEY_BYTES:
        raise SecOCKeyError(
            f"--secoc-key {p}: {len(''.join(digits.split()))} hex digits, an AES-128 key "
            f"has {2 * KEY_BYTES}"
        )
    return key


def cmac(key: bytes, data: bytes) -> bytes:
    """The whole AES-CMAC (RFC 4493) of ``data``: 16 bytes."""
    c = CMAC(AES(key))
    c.update(data)
    return c.finalize()


def truncate(mac: bytes, bits: int) -> int:
    """The leftmost ``bits`` of ``mac`` (AUTOSAR truncates to the most significant bits)."""
    return int.from_bytes(mac, "big") >> (8 * len(mac) - bits)


def reconstruct(last: int, received: int, bits: int) -> int:
    """The whole freshness value of the truncated ``received`` (its low ``bits``), given
    the ``last`` value accepted (AUTOSAR SecOC): the received bits above the last ones
    keep its upper part, otherwise the upper part goes one up. Always > ``last``."""
    low = (1 << bits) - 1
    if received > last & low:
        return (last & ~low) | received
    return (((last >> bits) + 1) << bits) | received


def data_to_authenticate(data_id: int, payload: bytes, freshness: int) -> bytes:
    """The MAC's input: the data id, the authenticated frame, the whole freshness value."""
    return data_id.to_bytes(2, "big") + payload + freshness.to_bytes(FRESHNESS_BYTES, "big")


@dataclass(frozen=True)
class _Group:
    """One authenticated group as the DBC defines it."""

    name: str
    data_id: int
    source: int  # J1939 source address
    ps: int  # the PGN's low byte (LinkPgn)
    authenticator: str  # SECOC_<sender>


@dataclass(frozen=True)
class _Layout:
    """Where the authenticator's signals are (from the DBC, through its codec)."""

    codec: MessageCodec
    link_counter: int
    link_pgn: int
    freshness: int
    mac: int
    freshness_bits: int
    mac_bits: int

    @classmethod
    def of(cls, codec: MessageCodec) -> _Layout:
        i = codec.index
        return cls(
            codec=codec,
            link_counter=i["LinkCounter"],
            link_pgn=i["LinkPgn"],
            freshness=i["Freshness"],
            mac=i["Mac"],
            freshness_bits=codec.signals[i["Freshness"]].length,
            mac_bits=codec.signals[i["Mac"]].length,
        )


def _groups(db: Database) -> dict[tuple[int, bool], _Group]:
    """Every authenticated group whose sender has an authenticator, by frame key."""
    out: dict[tuple[int, bool], _Group] = {}
    for m in contract.authenticated_messages(db):
        auth = contract.authenticator_of(m.senders[0], db)
        data_id = contract.e2e_data_id(m)
        if auth is None or data_id is None:
            continue
        out[contract.message_key(m)] = _Group(
            m.name, data_id, m.frame_id & 0xFF, (m.frame_id >> 8) & 0xFF, auth.name
        )
    return out


class Authenticator:
    """The sending side: the authenticator frame of each frame of an authenticated group,
    with the group's freshness counter (one per group, from 1)."""

    def __init__(self, key: bytes, packer: Packer, db: Database | None = None) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a SecOC key has {KEY_BYTES} bytes, not {len(key)}")
        self.db = db or packer.db
        self.key = key
        self.packer = packer
        self._groups = _groups(self.db)
        codecs = message_codecs(self.db)
        self._layouts = {
            g.authenticator: _Layout.of(codecs[g.authenticator]) for g in self._groups.values()
        }
        self._freshness = {g.name: 0 for g in self._groups.values()}

    def freshness(self, name: str) -> int:
        """The whole freshness value of the last frame of ``name`` sent (0: none yet)."""
        return self._freshness[name]

    def authenticate(self, frame: can.Message) -> can.Message | None:
        """The authenticator to send just before ``frame``; None when its group is not
        authenticated (a standard group, a network frame)."""
        if not frame.is_extended_id:
            return None
        group = self._groups.get(contract.frame_key(frame.arbitration_id, True))
        if group is None:
            return None
        fv = self._freshness[group.name] + 1
        self._freshness[group.name] = fv
        data = bytes(frame.data)
        layout = self._layouts[group.authenticator]
        mac = cmac(self.key, data_to_authenticate(group.data_id, data, fv))
        values = {
            "LinkCounter": data[1] & 0x0F,
            "LinkPgn": group.ps,
            "Freshness": fv & ((1 << layout.freshness_bits) - 1),
            "Mac": truncate(mac, layout.mac_bits),
        }
        return self.packer.pack(group.authenticator, values, timestamp=frame.timestamp)


class Verdict(enum.Enum):
    """What :meth:`Verifier.check` made of a frame."""

    PLAIN = "plain"  # not an authenticated group (or not one we receive): parse it
    VERIFIED = "verified"  # an authenticated group's frame with a valid authenticator
    AUTHENTICATOR = "authenticator"  # an authenticator, kept for its frame
    BAD_AUTHENTICATOR = "bad_authenticator"  # an authenticator of wrong length or CRC
    NO_AUTHENTICATOR = "no_authenticator"  # none (in time) for the frame: refused
    BAD_MAC = "bad_mac"  # the authenticator's MAC does not fit the frame: refused
    REPLAYED = "replayed"  # the MAC fits an old freshness value: a replay, refused

    @property
    def refused(self) -> bool:
        """A frame of an authenticated group that must not be used."""
        return self in (Verdict.NO_AUTHENTICATOR, Verdict.BAD_MAC, Verdict.REPLAYED)

    @property
    def parse(self) -> bool:
        """The frame goes on to the parser."""
        return self in (Verdict.PLAIN, Verdict.VERIFIED)


@dataclass
class _Pending:
    t_ns: int
    freshness: int  # truncated
    mac: int  # truncated


class Verifier:
    """The receiving side: checks each frame before the parser sees it.

    ``messages``: the authenticated groups to check (default all; others are
    :attr:`Verdict.PLAIN`, for the parser to ignore); ``max_age_ns``: how long an
    authenticator waits for its frame (time passed in, as to the parser).
    """

    def __init__(
        self,
        key: bytes,
        db: Database | None = None,
        *,
        messages: Iterable[str] | None = None,
        max_age_ns: int | None = None,
    ) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a SecOC key has {KEY_BYTES} bytes, not {len(key)}")
        self.db = db or contract.load_database()
        self.key = key
        wanted = None if messages is None else set(messages)
        groups = _groups(self.db)
        self._groups = {k: g for k, g in groups.items() if wanted is None or g.name in wanted}
        self._by_link = {(g.source, g.ps): g for g in self._groups.values()}
        codecs = message_codecs(self.db)
        #: the authenticators' layouts, by frame key and by the group they authenticate
        self._layouts: dict[tuple[int, bool], _Layout] = {}
        self._layout_of: dict[str, _Layout] = {}
        for g in self._groups.values():
            codec = codecs[g.authenticator]
            layout = _Layout.of(codec)
            self._layouts[contract.frame_key(codec.frame_id, True)] = layout
            self._layout_of[g.name] = layout
        self.max_age_ns = (
            round(contract.tick_period_s(self.db) * 1e9) if max_age_ns is None else max_age_ns
        )
        self._last = {g.name: 0 for g in self._groups.values()}
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        self.counts = dict.fromkeys((v.value for v in Verdict), 0)

    @property
    def refused(self) -> int:
        """Frames of authenticated groups refused so far."""
        return sum(self.counts[v.value] for v in Verdict if v.refused)

    def last_freshness(self, name: str) -> int:
        """The whole freshness value last accepted for ``name`` (0: none yet)."""
        return self._last[name]

    def check(self, t_ns: int, frame: can.Message) -> Verdict:
        """The verdict on ``frame`` received at ``t_ns`` (counted in :attr:`counts`)."""
        verdict = self._check(t_ns, frame)
        self.counts[verdict.value] += 1
        return verdict

    def _check(self, t_ns: int, frame: can.Message) -> Verdict:
        if not frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return Verdict.PLAIN
        key = contract.frame_key(frame.arbitration_id, True)
        layout = self._layouts.get(key)
        if layout is not None:
            return self._keep(t_ns, frame, layout)
        group = self._groups.get(key)
        if group is None:
            return Verdict.PLAIN
        data = bytes(frame.data)
        if len(data) < 2:
            return Verdict.PLAIN  # a wrong length: the parser counts it
        link = (group.source, group.ps, data[1] & 0x0F)
        pending = self._pending.get(link)
        if pending is None or not 0 <= t_ns - pending.t_ns <= self.max_age_ns:
            return Verdict.NO_AUTHENTICATOR
        layout = self._layout_of[group.name]
        last = self._last[group.name]
        fv = reconstruct(last, pending.freshness, layout.freshness_bits)
        if self._mac(group, data, fv, layout) == pending.mac:
            self._last[group.name] = fv
            del self._pending[link]
            return Verdict.VERIFIED
        old = fv - (1 << layout.freshness_bits)
        if 0 < old <= last and self._mac(group, data, old, layout) == pending.mac:
            return Verdict.REPLAYED
        return Verdict.BAD_MAC

    def _mac(self, group: _Group, data: bytes, fv: int, layout: _Layout) -> int:
        mac = cmac(self.key, data_to_authenticate(group.data_id, data, fv))
        return truncate(mac, layout.mac_bits)

    def _keep(self, t_ns: int, frame: can.Message, layout: _Layout) -> Verdict:
        """An authenticator: checked (length, CRC) and kept for the frame it links to."""
        codec = layout.codec
        data = bytes(frame.data)
        if len(data) != codec.length or codec.data_id is None:
            return Verdict.BAD_AUTHENTICATOR
        if data[0] != e2e.crc8_profile1(codec.data_id, data):
            return Verdict.BAD_AUTHENTICATOR
        raws = codec.decode_raw(data)
        source = frame.arbitration_id & 0xFF
        link = (source, raws[layout.link_pgn], raws[layout.link_counter])
        if (source, raws[layout.link_pgn]) not in self._by_link:
            return Verdict.AUTHENTICATOR  # a group we do not receive
        self._pending[link] = _Pending(t_ns, raws[layout.freshness], raws[layout.mac])
        return Verdict.AUTHENTICATOR
