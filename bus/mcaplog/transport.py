"""J1939 transport (BAM) in a log: the groups longer than a frame, reassembled as a live
receiver reassembles them.

A DM1 with two or more DTCs goes on the bus as a BAM (TP.CM_BAM, then TP.DT packets);
the log holds those raw frames. :func:`reassemble` runs them, in bus order, through the
network layer's own receiver (:class:`bus.j1939.BamReceiver`: per source address; out of
sequence, or a packet more than T1 = 750 ms after the one before, dropped and counted)
on the frames' simulated time, and makes each completed group the one long frame of its
DBC message (:func:`bus.j1939.reassembled_frame`), at its last TP.DT. The reader
(:mod:`bus.mcaplog.reader`) hands those to the codec in their place among the message's
frames, so the decoded series get one sample per multi-DTC DM1, its whole payload kept.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from cantools.database.can import Database

from bus.codec import Reassembled
from bus.j1939 import PGN_TP_CM, PGN_TP_DT, BamReceiver, reassembled_frame

#: The PDU format byte of TP.CM and TP.DT (PDU1: the destination follows it).
_TP_PF = (PGN_TP_CM >> 8, PGN_TP_DT >> 8)


@dataclass
class TransportStats:
    """What the reader made of a log's BAMs (:attr:`bus.mcaplog.reader.DecodedLog.transport`)."""

    bam_received: int = 0  # reassembled whole
    #: dropped as a live receiver drops them: a packet out of sequence (one missing) or
    #: more than T1 late, a malformed TP.CM_BAM, an abort, a new BAM before the end
    bam_dropped: int = 0
    bam_unfinished: int = 0  # under way when the log ends (not yet T1 late)

    def as_dict(self) -> dict[str, int]:
        return {
            "bam_received": self.bam_received,
            "bam_dropped": self.bam_dropped,
            "bam_unfinished": self.bam_unfinished,
        }


@dataclass(frozen=True)
class Group:
    """A group reassembled from a BAM: ``row`` is the frame of its last TP.DT."""

    row: int
    frame: Reassembled


def tp_rows(
    arbitration_id: np.ndarray, is_extended: np.ndarray, is_error: np.ndarray
) -> np.ndarray:
    """The frames that may be TP.CM or TP.DT (29-bit, PDU format 0xEC/0xEB; the receiver
    checks the whole PGN), in bus order."""
    ids = np.asarray(arbitration_id, dtype=np.int64)
    pf = (ids >> 16) & 0xFF
    tp = np.isin(pf, _TP_PF) & np.asarray(is_extended, dtype=bool)
    return np.flatnonzero(tp & ~np.asarray(is_error, dtype=bool))


def reassemble(
    db: Database,
    arbitration_id: np.ndarray,
    is_extended: np.ndarray,
    is_error: np.ndarray,
    t_s: np.ndarray,
    payload: Callable[[int], bytes],
) -> tuple[list[Group], TransportStats]:
    """The groups the BAMs of a log's frames complete, in bus order, and the counts.

    ``t_s`` is each frame's simulated time (s; the T1 rule runs on it, as a lock-step
    receiver's network layer does), ``payload(i)`` frame ``i``'s bytes. Groups of a PGN
    that ``db`` has no message for from that address are counted received, not returned.
    """
    stats = TransportStats()
    receiver = BamReceiver(stats)
    groups: list[Group] = []
    rows = tp_rows(arbitration_id, is_extended, is_error)
    ids = np.asarray(arbitration_id, dtype=np.int64)[rows].tolist()
    times = np.asarray(t_s, dtype=np.float64)[rows].tolist()
    for i, can_id, t in zip(rows.tolist(), ids, times, strict=True):
        group = receiver.on_frame(can_id, payload(i), t)
        if group is None:
            continue
        whole = reassembled_frame(db, *group, t)
        if whole is not None:
            groups.append(Group(i, whole))
    if len(t_s):  # what a live receiver would have dropped by the end of the log
        receiver.expire(float(np.max(t_s)))
    stats.bam_unfinished = len(receiver.pending)
    return groups, stats
