"""Real-time scheduling priority for an ECU process (``--rt-priority``).

A real-time ECU ticks on absolute deadlines (:mod:`bus.ecu`, ``--schedule realtime``);
on a machine whose cores other processes keep busy, the kernel's fair scheduler lets it
start a tick several milliseconds late (``bench/realtime.py``). A hardware-in-the-loop
rig runs its ECUs at a fixed real-time priority instead (``SCHED_FIFO``, as ``chrt -f``
does): a woken ECU then preempts every normal process at once. The ECUs sleep between
ticks and the kernel keeps 5 % of each second for normal processes (its real-time
throttling), so a stuck ECU cannot take a machine down.
"""

from __future__ import annotations

import argparse
import os

#: Lowest and highest SCHED_FIFO priority Linux accepts.
MIN_PRIORITY, MAX_PRIORITY = 1, 99


class PriorityError(OSError):
    """The real-time priority could not be set (a message that says what to do)."""


def set_realtime_priority(priority: int, pid: int = 0) -> None:
    """Run ``pid`` (0: this process) under ``SCHED_FIFO`` at ``priority``; processes it
    starts run under the normal scheduler (``SCHED_RESET_ON_FORK``)."""
    if not MIN_PRIORITY <= priority <= MAX_PRIORITY:
        raise ValueError(
            f"real-time priority must be {MIN_PRIORITY}..{MAX_PRIORITY}, got {priority}"
        )
    if not hasattr(os, "sched_setscheduler"):
        raise PriorityError("real-time priorities need Linux (os.sched_setscheduler)")
    try:
        # children start under the normal scheduler again (a busy child at this
        # priority would starve every normal process)
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(pid, policy, os.sched_param(priority))
    except PermissionError as e:
        raise PriorityError(
            f"SCHED_FIFO priority {priority} refused ({e.strerror}): it needs root, "
            "CAP_SYS_NICE (setcap cap_sys_nice+ep on the interpreter) or an rtprio limit "
            "(ulimit -r, /etc/security/limits.conf) of at least that"
        ) from e


def priority_argument(text: str) -> int:
    """argparse type of ``--rt-priority``: a SCHED_FIFO priority, 1..99."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not MIN_PRIORITY <= value <= MAX_PRIORITY:
        raise argparse.ArgumentTypeError(
            f"a SCHED_FIFO priority is {MIN_PRIORITY}..{MAX_PRIORITY}, got {value}"
        )
    return value


def realtime_priority(pid: int = 0) -> int:
    """``pid``'s SCHED_FIFO priority, 0 when it runs under another policy."""
    if os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != os.SCHED_FIFO:
        return 0
    return int(os.sched_getparam(pid).sched_priority)


def set_batch_scheduling(pid: int = 0) -> bool:
    """Run ``pid`` (0: this process) under ``SCHED_BATCH`` (as ``chrt -b`` does): when
    woken it does not preempt the process that woke it, so a burst of frames reaches it
    in one read instead of one wake-up each. The bus broker runs so by default: on the
    2-core VM its fan-out to four clients doubles (``bench/transports.py``), while a
    woken broker still runs at once on an idle core. False where the policy is missing."""
    policy = getattr(os, "SCHED_BATCH", None)
    if policy is None or not hasattr(os, "sched_setscheduler"):
        return False
    os.sched_setscheduler(pid, policy | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(0))
    return True
