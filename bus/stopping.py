"""Stopping on SIGTERM and SIGINT, safely: :class:`Stop` and :func:`stop_on_signals`.

A Python signal handler runs in the main thread between two bytecodes of whatever it
interrupted, and a second signal can run it again inside its first run. A parent's
death sends several: ``PR_SET_PDEATHSIG`` (:mod:`bus.lifecycle`) follows the *thread*
that started the child, and as a process exits its children are handed from thread to
thread, each hand-over one more SIGTERM (a killed ``loaderbus run`` sends its broker
four to six). A handler that takes a lock (``threading.Event.set``, ``logging``) then
waits for itself for ever: the broker and the logger were found so, asleep on a futex
in ``Event.set`` inside ``Event.set``. So the handler here takes no lock and does no
I/O: it records the signal, :meth:`Stop.is_set` sees it at once and :meth:`Stop.wait`
within :data:`SIGNAL_POLL_S`.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import threading
import time
from collections.abc import Iterator, Sequence

from dbc.errors import EXIT_OK, exit_code_for_signal

#: How often :meth:`Stop.wait` looks for a signal recorded without the event's lock, s.
SIGNAL_POLL_S = 0.05


class Stop(threading.Event):
    """A stop request: set by the code itself (:meth:`set`) or by a signal
    (:meth:`mark`, the one thing a handler may call)."""

    def __init__(self) -> None:
        super().__init__()
        self.signum: int | None = None

    def mark(self, signum: int) -> None:
        """Record ``signum`` (the first one counts): safe inside a signal handler, inside
        itself, and while the interrupted code holds the event's lock."""
        if self.signum is None:
            self.signum = signum

    def is_set(self) -> bool:
        return self.signum is not None or super().is_set()

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            left = SIGNAL_POLL_S
            if deadline is not None:
                left = min(left, deadline - time.monotonic())
                if left <= 0.0:
                    return False
            super().wait(left)
        return True

    def exit_code(self, default: int = EXIT_OK) -> int:
        """128 + the signal that stopped us, else ``default``."""
        return default if self.signum is None else exit_code_for_signal(self.signum)


@contextlib.contextmanager
def stop_on_signals(
    stop: Stop | None = None,
    signals: Sequence[int] = (signal.SIGTERM, signal.SIGINT),
    *,
    exit_after_s: float | None = None,
) -> Iterator[Stop]:
    """``with stop_on_signals() as stop:`` SIGTERM and SIGINT set ``stop`` inside the block.

    The handlers that were installed before are restored on leaving it (also on an
    error), so a library caller (a test, ``loaderbus run``) keeps its own.
    ``exit_after_s``: a service's bound on stopping. When the block has not been left
    that long after the first signal, every thread's stack goes to stderr (where the
    stop hung) and the process exits with code 1, so that a parent's death (SIGTERM by
    ``PR_SET_PDEATHSIG``) never leaves it running.
    """
    event = stop if stop is not None else Stop()
    if threading.current_thread() is not threading.main_thread():
        yield event  # only the main thread may install handlers: a library caller's job
        return

    def _handler(signum: int, _frame: object) -> None:
        if event.signum is not None:
            return  # a repeated signal: the stop is under way
        event.mark(signum)
        if exit_after_s is not None:
            faulthandler.dump_traceback_later(exit_after_s, exit=True)

    previous = {s: signal.signal(s, _handler) for s in signals}
    try:
        yield event
    finally:
        if exit_after_s is not None:
            faulthandler.cancel_dump_traceback_later()
        for s, handler in previous.items():
            signal.signal(s, handler)
