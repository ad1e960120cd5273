"""The study's progress on stderr: a rich bar on a terminal, a line now and then elsewhere.

Shows done, failed and remaining variants, the elapsed time and the estimated time left
(from the variants finished in this run, not those taken over by ``--resume``).
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

#: Seconds between two plain progress lines when stderr is not a terminal.
LINE_EVERY_S = 10.0


class StudyProgress:
    """``with StudyProgress(total, resumed) as p: p.update(ok=...)``; ``quiet`` shows
    nothing."""

    def __init__(
        self,
        total: int,
        resumed: int = 0,
        resumed_failed: int = 0,
        *,
        quiet: bool = False,
        stream: IO[str] | None = None,
        title: str = "variants",
    ) -> None:
        self.total = total
        self.done = resumed
        self.failed = resumed_failed
        self.resumed = resumed
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.title = title
        self.t0 = time.monotonic()
        self._last_line = 0.0
        self._printed = -1
        self._bar: Progress | None = None
        self._task: TaskID | None = None

    @property
    def remaining(self) -> int:
        return self.total - self.done

    def _fields(self) -> dict[str, Any]:
        return {"ok": self.done - self.failed, "failed": self.failed, "left": self.remaining}

    def __enter__(self) -> StudyProgress:
        if self.quiet:
            return self
        if self.stream.isatty():
            self._bar = Progress(
                TextColumn(f"[bold]{self.title}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total} done"),
                TextColumn("[green]{task.fields[ok]} ok[/] [red]{task.fields[failed]} failed[/]"),
                TextColumn("{task.fields[left]} remaining"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task(
                self.title, total=self.total, completed=self.done, **self._fields()
            )
        else:
            self._line(force=True)
        return self

    def update(self, ok: bool) -> None:
        self.done += 1
        if not ok:
            self.failed += 1
        if self._bar is not None and self._task is not None:
            self._bar.update(self._task, completed=self.done, **self._fields())
        elif not self.quiet:
            self._line()

    def eta_s(self) -> float | None:
        ran = self.done - self.resumed
        if ran <= 0:
            return None
        return (time.monotonic() - self.t0) / ran * self.remaining

    def _line(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._printed == self.done and self.done:
            return
        if not force and now - self._last_line < LINE_EVERY_S and self.remaining:
            return
        self._last_line = now
        self._printed = self.done
        eta = self.eta_s()
        eta_text = "-" if eta is None else f"{eta:.0f} s"
        f = self._fields()
        self.stream.write(
            f"{self.title}: {self.done}/{self.total} done ({f['ok']} ok, {f['failed']} failed), "
            f"{f['left']} remaining, {now - self.t0:.0f} s elapsed, ETA {eta_text}\n"
        )
        self.stream.flush()

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
        elif not self.quiet:
            self._line(force=True)
