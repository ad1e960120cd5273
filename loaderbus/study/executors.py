"""Where a study's variants run: in this process, a local process pool, a Dask cluster.

Every executor takes tasks (plain data, :mod:`loaderbus.study.runner`), calls
``on_result(result)`` in the calling thread as each variant finishes, in whatever order
they finish, and returns when all are done or ``stop`` is set (then what finished has
been reported and the rest is dropped). Each runs :func:`loaderbus.study.runner.run_task`;
the results, and so the table, do not depend on the executor.

- :class:`SerialExecutor`: one variant after the other in this process (tests, bench).
- :class:`PoolExecutor`: the default, N worker processes (``python -m
  loaderbus.study.worker``, each running one variant at a time: a task as one JSON line
  on its stdin, the result as one line on its stdout). A worker that dies (killed, out
  of memory, a crash in native code) loses only the variant it was running: that
  variant is run once more on a fresh worker, and if that worker dies too it is reported
  failed. Workers run in their own session (Ctrl-C is the study's: it stops them) and
  die with the study's process.
- :class:`DaskExecutor`: a ``distributed`` cluster (``--scheduler tcp://HOST:PORT``, or a
  ``LocalCluster`` given by a test). Variants are submitted as data to
  ``run_task`` (pickled by reference: the workers need loaderbus installed); a worker that
  dies loses its running variant, which the scheduler runs once more before Dask reports
  ``KilledWorker``, which becomes a failed row. For this the study sets, on the
  scheduler, ``allowed_failures = 1`` and ``worker-saturation = 1.0`` (a worker holds
  only the variants it runs, so none queued behind a dying one is blamed).
"""

from __future__ import annotations

import collections
import contextlib
import json
import multiprocessing.connection
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any, Protocol

import distributed
from distributed import Client

from bus import lifecycle
from dbc.errors import BadInput, LinkError
from loaderbus.study import runner

Task = dict[str, Any]
Result = dict[str, Any]
OnResult = Callable[[Result], None]

#: Seconds between looks at the stop request while waiting for results.
POLL_S = 0.2
#: Seconds a stopped worker may take to exit before it is killed.
STOP_GRACE_S = 3.0
#: Runs of a variant whose worker died: the first, and one retry.
ATTEMPTS = 2


class Executor(Protocol):
    def run(self, tasks: Sequence[Task], on_result: OnResult, stop: threading.Event) -> None: ...


class SerialExecutor:
    """Every variant in this process, one after the other."""

    workers = 1

    def run(self, tasks: Sequence[Task], on_result: OnResult, stop: threading.Event) -> None:
        for task in tasks:
            if stop.is_set():
                return
            on_result(runner.run_task(task))


# --- the local process pool -----------------------------------------------------------------


class _Worker:
    """One ``python -m loaderbus.study.worker`` process: a task per line in, a result
    per line out (JSON)."""

    def __init__(self, stderr: IO[bytes] | None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "loaderbus.study.worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=lifecycle.child_env(),
            start_new_session=True,  # Ctrl-C is the study's to handle
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.stdin: IO[bytes] = self.proc.stdin
        self.stdout: IO[bytes] = self.proc.stdout
        self.task: Task | None = None
        self.attempt = 0

    def send(self, task: Task, attempt: int) -> None:
        self.task, self.attempt = task, attempt
        self.stdin.write(json.dumps(task).encode("utf-8") + b"\n")
        self.stdin.flush()

    def stop(self) -> None:
        with contextlib.suppress(OSError):
            self.stdin.close()
        if self.task is not None:
            self.proc.terminate()
        try:
            self.proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.stdout.close()


class PoolExecutor:
    """``workers`` worker processes, one variant each at a time (see the module doc);
    their stderr goes to ``log_path`` (default: this process's stderr)."""

    def __init__(self, workers: int | None = None, log_path: Path | None = None) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.log_path = log_path

    def run(self, tasks: Sequence[Task], on_result: OnResult, stop: threading.Event) -> None:
        queue: collections.deque[tuple[Task, int]] = collections.deque((t, 0) for t in tasks)
        pool: list[_Worker] = []
        with contextlib.ExitStack() as stack:
            log = None
            if self.log_path is not None:
                log = stack.enter_context(open(self.log_path, "ab"))
            try:
                pool = [_Worker(log) for _ in range(min(self.workers, len(queue)))]
                while not stop.is_set() and (queue or any(w.task is not None for w in pool)):
                    for w in pool:
                        if w.task is None and queue:
                            w.send(*queue.popleft())
                    busy = [w.stdout.fileno() for w in pool if w.task is not None]
                    if not multiprocessing.connection.wait(busy, timeout=POLL_S):
                        continue
                    for i, w in enumerate(pool):
                        if w.task is not None:
                            pool[i] = self._collect(w, on_result, queue, log)
            finally:
                for w in pool:
                    w.stop()

    def _collect(
        self,
        w: _Worker,
        on_result: OnResult,
        queue: collections.deque[tuple[Task, int]],
        log: IO[bytes] | None,
    ) -> _Worker:
        """Take ``w``'s result if it has one ready; replace it if it died."""
        assert w.task is not None
        if not multiprocessing.connection.wait([w.stdout.fileno()], timeout=0):
            return w
        line = w.stdout.readline()
        if line:
            w.task = None
            on_result(json.loads(line))
            return w
        code = w.proc.wait()
        task, attempt = w.task, w.attempt
        w.task = None
        w.stop()
        if attempt + 1 < ATTEMPTS:
            queue.appendleft((task, attempt + 1))
        else:
            on_result(runner.failed(task, f"worker died twice while running it (exit {code})"))
        return _Worker(log)


# --- Dask -----------------------------------------------------------------------------------


def _one_retry_no_queue(dask_scheduler: Any) -> tuple[int, float]:
    """On the scheduler: a task whose worker died is run once more, then KilledWorker;
    and a worker holds no more tasks than it has threads (``worker-saturation`` 1.0), so
    that a dying worker takes down only the variant it was running, none queued behind
    it. Returns the values it replaced."""
    before = (int(dask_scheduler.allowed_failures), float(dask_scheduler.WORKER_SATURATION))
    dask_scheduler.allowed_failures = ATTEMPTS - 1
    dask_scheduler.WORKER_SATURATION = 1.0
    return before


class DaskExecutor:
    """The variants on a ``distributed`` cluster: ``address`` (``tcp://HOST:PORT``) or an
    existing cluster object (a test's ``LocalCluster``)."""

    def __init__(self, address: str | Any, connect_timeout_s: float = 10.0) -> None:
        self.address = address
        self.connect_timeout_s = connect_timeout_s
        self.workers = 0

    def _client(self) -> Client:
        try:
            return Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise LinkError(f"no Dask scheduler at {self.address}: {e}") from e
        except ValueError as e:
            raise BadInput(f"--scheduler {self.address!r}: {e}") from e

    def run(self, tasks: Sequence[Task], on_result: OnResult, stop: threading.Event) -> None:
        if not tasks:
            return
        client = self._client()
        try:
            client.run_on_scheduler(_one_retry_no_queue)
            self.workers = len(client.scheduler_info().get("workers", {}))
            futures = {
                client.submit(
                    runner.run_task, t, key=f"loaderbus-variant-{t['index']}-{t['key']}", pure=False
                ): t
                for t in tasks
            }
            pending = list(futures)
            while pending and not stop.wait(POLL_S):
                done = [f for f in pending if f.done()]
                if not done:
                    continue
                taken = {id(f) for f in done}
                pending = [f for f in pending if id(f) not in taken]
                for f in sorted(done, key=lambda f: futures[f]["index"]):
                    on_result(_dask_result(f, futures[f]))
            if pending:
                client.cancel(list(pending))
        finally:
            client.close()


def _dask_result(future: distributed.Future, task: Task) -> Result:
    try:
        return dict(future.result())
    except distributed.KilledWorker:
        return runner.failed(task, "worker died twice while running it (Dask KilledWorker)")
    except Exception as e:
        return runner.failed(task, f"error: {type(e).__name__}: {' '.join(str(e).split())}")
