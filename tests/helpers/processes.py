"""Child processes in tests: started in their own session, always stopped, never leaked.

``descendants(pid)`` reads ``/proc`` (Linux); elsewhere it returns an empty list and the
leak check in ``conftest.py`` is a no-op.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from bus.lifecycle import child_env

PROC = Path("/proc")
#: Repository root (tests/helpers/processes.py -> ../..).
ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class ProcInfo:
    pid: int
    ppid: int
    state: str
    cmdline: str


def _read_stat(pid: int) -> tuple[int, str] | None:
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    # "pid (comm) state ppid ..."; comm may contain spaces and parentheses
    rest = text[text.rfind(")") + 2 :].split()
    return int(rest[1]), rest[0]


def _cmdline(pid: int) -> str:
    try:
        raw = (PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return "?"
    return raw.replace(b"\0", b" ").decode(errors="replace").strip() or "?"


def descendants(pid: int | None = None) -> list[ProcInfo]:
    """Living (non-zombie) descendants of ``pid`` (default: this process), from /proc."""
    root = os.getpid() if pid is None else pid
    if not PROC.is_dir():
        return []
    table: dict[int, tuple[int, str]] = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            stat = _read_stat(int(entry.name))
            if stat is not None:
                table[int(entry.name)] = stat
    children: dict[int, list[int]] = {}
    for p, (ppid, _state) in table.items():
        children.setdefault(ppid, []).append(p)
    out: list[ProcInfo] = []
    todo = list(children.get(root, []))
    while todo:
        p = todo.pop()
        ppid, state = table[p]
        if state != "Z":
            out.append(ProcInfo(p, ppid, state, _cmdline(p)))
        todo.extend(children.get(p, []))
    return sorted(out, key=lambda i: i.pid)


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (reaps it if it is our zombie child)."""
    stat = _read_stat(pid) if PROC.is_dir() else None
    if stat is None:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return not PROC.is_dir()
    if stat[1] == "Z":
        with contextlib.suppress(ChildProcessError, OSError):
            os.waitpid(pid, os.WNOHANG)
        return False
    return True


def wait_gone(pids: Sequence[int], timeout: float) -> list[int]:
    """Wait up to ``timeout`` s for ``pids`` to end; the ones still alive."""
    deadline = time.monotonic() + timeout
    left = [p for p in pids if alive(p)]
    while left and time.monotonic() < deadline:
        time.sleep(0.02)
        left = [p for p in left if alive(p)]
    return left


def kill_all(pids: Sequence[int], grace: float = 2.0) -> None:
    """SIGTERM, then SIGKILL after ``grace`` s, for each of ``pids`` (ours only)."""
    for p in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(p, signal.SIGTERM)
    for p in wait_gone(pids, grace):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(p, signal.SIGKILL)
    wait_gone(pids, grace)


def become_subreaper() -> bool:
    """Make this process adopt orphaned descendants (Linux ``PR_SET_CHILD_SUBREAPER``).

    Then a grandchild whose parent died is still our descendant and the leak check sees
    it. Returns False where that is not available.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(36, 1, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def stop_process(proc: subprocess.Popen[str] | subprocess.Popen[bytes], grace: float = 3.0) -> None:
    """Stop ``proc`` and everything in its process group (it was started in a new session)."""
    if proc.poll() is None:
        _signal_group(proc, signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            _signal_group(proc, signal.SIGKILL)
            proc.wait()
    # leftovers in its group (e.g. a hub it started and did not stop)
    _signal_group(proc, signal.SIGKILL)
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            with contextlib.suppress(OSError):
                stream.close()


def _signal_group(proc: subprocess.Popen[str] | subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, sig)


def python_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child Python: unbuffered, with the repository importable."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    if extra:
        env.update(extra)
    return env


@contextlib.contextmanager
def running(
    args: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    stdin: int | None = subprocess.PIPE,
) -> Iterator[subprocess.Popen[str]]:
    """``with running([sys.executable, ...]) as proc:`` — text pipes, stopped on exit."""
    proc = subprocess.Popen(
        list(args),
        stdin=stdin,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # our entry points die with the test process however it ends (bus.lifecycle)
        env=child_env(dict(env) if env is not None else python_env()),
        cwd=cwd,
        start_new_session=True,
    )
    try:
        yield proc
    finally:
        stop_process(proc)


def run(
    args: Sequence[str],
    *,
    timeout: float,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    input: str | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run to completion (text output); on timeout the whole process group is killed."""
    with running(args, env=env, cwd=cwd) as proc:
        try:
            out, err = proc.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            stop_process(proc)
            out, err = proc.communicate()
            raise AssertionError(
                f"{' '.join(args)} did not finish within {timeout} s\n"
                f"stdout:\n{out}\nstderr:\n{err}"
            ) from None
        return subprocess.CompletedProcess(list(args), proc.returncode, out, err)


def wait_until(
    predicate: Callable[[], object],
    timeout: float = 30.0,
    what: str = "the condition",
    poll: float = 0.05,
) -> None:
    """Poll ``predicate`` until it is true; AssertionError ``timed out waiting for WHAT``
    after ``timeout`` seconds (tests wait on events with deadlines, never fixed sleeps)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(poll)
