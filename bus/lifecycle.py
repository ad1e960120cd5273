"""Children that die with their parent, and the child processes loaderbus starts.

A process that starts a child (:class:`ChildProcess`) gives it :data:`PARENT_ENV` with its
own pid; the child's entry point calls :func:`die_with_parent` first thing, which asks
the kernel (Linux ``PR_SET_PDEATHSIG``) for SIGTERM when that parent dies, however it
dies (SIGKILL included), and ends at once if the parent is already gone. So a killed
``loaderbus run`` or ``loaderbus hub`` leaves no ECU, logger or hub behind, and no port
or socket held. Children also run in their own session: a terminal's Ctrl-C reaches
only the parent, which stops them in order.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
import weakref
from collections.abc import Callable, Sequence
from typing import IO

log = logging.getLogger(__name__)

#: The parent's pid, given to every child loaderbus starts.
PARENT_ENV = "LOADERBUS_PARENT_PID"
_PR_SET_PDEATHSIG = 1

_running: weakref.WeakSet[ChildProcess] = weakref.WeakSet()


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child that is to die with this process."""
    out = dict(os.environ if env is None else env)
    out[PARENT_ENV] = str(os.getpid())
    out.setdefault("PYTHONUNBUFFERED", "1")
    return out


def module_argv(module: str, *args: str) -> list[str]:
    """The command line running ``module``'s ``main()`` in a fresh interpreter.

    Not ``python -m``: runpy would run a module its own package has already imported
    (``bus.transports`` imports the broker) a second time, with a warning each start.
    """
    code = f"import sys; from {module} import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, *args]


def die_with_parent(signum: int = signal.SIGTERM) -> bool:
    """In a child started by loaderbus: get ``signum`` when the parent dies.

    Returns True when armed (Linux, started with :func:`child_env`). The variable is
    removed from the environment, so that this process's own children do not inherit a
    parent that is not theirs.
    """
    parent = os.environ.pop(PARENT_ENV, None)
    if parent is None or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != int(parent):  # the parent died before we could ask
        os.kill(os.getpid(), signum)
    return True


def _arm_death_signal() -> None:  # runs in the child between fork and exec
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class ChildError(RuntimeError):
    """A child process could not be started or did not become ready."""


class ChildProcess:
    """A child process that dies with this one, in its own session, its output kept.

    ``ready``: a predicate that becomes true once the child serves (polled until
    ``start_timeout``); ``output``: where its stdout and stderr go (``None``: a temporary
    file quoted in start errors, removed on :meth:`stop`). ``foreign``: the child is not
    a loaderbus entry point (e.g. the Rerun viewer binary), so the death signal is armed
    between fork and exec instead of by :func:`die_with_parent`.
    """

    name = "child"

    def __init__(
        self,
        argv: Sequence[str],
        *,
        ready: Callable[[], bool] = lambda: True,
        start_timeout: float = 15.0,
        stop_grace: float = 3.0,
        output: IO[bytes] | int | None = None,
        env: dict[str, str] | None = None,
        foreign: bool = False,
    ) -> None:
        self.argv = list(argv)
        self.foreign = foreign
        self.ready = ready
        self.start_timeout = start_timeout
        self.stop_grace = stop_grace
        self._output_target = output
        self._env = env
        self._log_file: IO[bytes] | None = None
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def output_tail(self, lines: int = 10) -> str:
        """The last lines the child wrote (when its output is kept here)."""
        if self._log_file is None:
            return ""
        try:
            self._log_file.flush()
            self._log_file.seek(0)
            text = self._log_file.read().decode(errors="replace")
        except (OSError, ValueError):
            return ""
        kept = [ln for ln in text.splitlines() if ln.strip()]
        return "\n".join(kept[-lines:])

    def start(self) -> ChildProcess:
        """Start the child and wait until it is ready."""
        if not self.running():
            self.spawn()
            self.wait_ready()
        return self

    def describe(self) -> str:
        return f"{self.name} (pid {self.pid})"

    def spawn(self) -> None:
        """Start the child (without waiting for it to be ready)."""
        if self._output_target is None:
            self._log_file = tempfile.TemporaryFile(prefix=f"loaderbus-{self.name}-")  # noqa: SIM115
            out: IO[bytes] | int = self._log_file
        else:
            out = self._output_target
        self.process = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=out,
            env=child_env(self._env),
            start_new_session=True,  # Ctrl-C reaches the parent, which stops us in order
            preexec_fn=_arm_death_signal if self.foreign else None,
        )
        _running.add(self)

    def wait_ready(self) -> None:
        """Poll :attr:`ready` until true; :class:`ChildError` (with the child's last
        output) when the child exits first or the timeout passes."""
        assert self.process is not None
        deadline = time.monotonic() + self.start_timeout
        while True:
            code = self.process.poll()
            if code is not None:
                detail = self.output_tail()
                self._cleanup()
                raise ChildError(
                    f"{self.name} exited with code {code} at start"
                    + (f":\n{detail}" if detail else "")
                )
            if self.ready():
                return
            if time.monotonic() > deadline:
                detail = self.output_tail()
                self.stop()
                raise ChildError(
                    f"{self.name} was not ready within {self.start_timeout:g} s"
                    + (f":\n{detail}" if detail else "")
                )
            time.sleep(0.02)

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after the grace period; reap the child. Idempotent.

        Returns the child's exit code (None if it was never started).
        """
        proc = self.process
        if proc is None:
            self._cleanup()
            return None
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(self.stop_grace)
            except subprocess.TimeoutExpired:
                log.warning("%s pid %d ignored SIGTERM; killing it", self.name, proc.pid)
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait()
        self._cleanup()
        return proc.returncode

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the child to exit on its own; its exit code, or None on timeout."""
        if self.process is None:
            return None
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def _cleanup(self) -> None:
        _running.discard(self)
        if self._log_file is not None:
            with contextlib.suppress(OSError):
                self._log_file.close()
            self._log_file = None


def stop_all() -> None:
    """Stop every child still running (the interpreter's exit does it too)."""
    for child in list(_running):
        child.stop()


atexit.register(stop_all)
