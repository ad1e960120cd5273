"""Screenshots of a recording in the real Rerun viewer, headless (no GPU needed: Mesa's
software Vulkan driver, lavapipe, is enough).

The viewer binary that ships with rerun-sdk is started on a free loopback port with its
own HOME (the first start writes an analytics config there), driven through
``rerun.experimental.ViewerClient`` (open, wait until loaded, pause at a time, save the
whole window and each view of the default blueprint), and always stopped.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dbc import files
from dbc.errors import RunError
from loaderbus.viz import blueprint, rerun_log

log = logging.getLogger(__name__)

#: Window size of the README picture and of the tests, logical pixels.
DEFAULT_WINDOW = (1400, 900)
#: How long the viewer may take to start and to load a recording, s.
STARTUP_TIMEOUT_S = 20.0
#: The viewer's exit code without a usable graphics adapter.
NO_RENDER_CONTEXT = 102


class ViewerUnavailable(RunError, RuntimeError):
    """The viewer cannot render here (no Vulkan driver: install mesa-vulkan-drivers)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def viewer_env(home: Path) -> dict[str, str]:
    """The environment of the viewer and rerun CLI: a private HOME, errors only in logs."""
    home.mkdir(parents=True, exist_ok=True)
    return dict(os.environ, HOME=str(home), XDG_RUNTIME_DIR=str(home), RUST_LOG="error")


@contextmanager
def headless_viewer(
    home: Path | None = None, window: tuple[int, int] = DEFAULT_WINDOW
) -> Iterator[Any]:
    """A headless viewer on a free 127.0.0.1 port; yields its ``ViewerClient``.

    Raises :class:`ViewerUnavailable` when it cannot render. The process is stopped on
    exit, also when the body raises.
    """
    from rerun.experimental import ViewerClient

    with tempfile.TemporaryDirectory(prefix="rerun-home-") as tmp:
        port = _free_port()
        proc = subprocess.Popen(
            [
                str(rerun_log.viewer_binary()),
                "--headless",
                "--hide-welcome-screen",
                "--bind",
                "127.0.0.1",
                "--port",
                str(port),
                "--window-size",
                f"{window[0]}x{window[1]}",
            ],
            env=viewer_env(home or Path(tmp)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            client = None
            deadline = time.monotonic() + STARTUP_TIMEOUT_S
            while client is None:
                if proc.poll() is not None:
                    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                    if proc.returncode == NO_RENDER_CONTEXT or "render context" in err:
                        raise ViewerUnavailable(f"no Vulkan driver: {err[-300:]}")
                    raise RuntimeError(f"viewer exited with {proc.returncode}: {err[-500:]}")
                try:
                    client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.1)
            yield client
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
            if proc.stderr:
                proc.stderr.close()


@dataclass(frozen=True)
class Shots:
    """The screenshots of one recording: the whole window and each view by name."""

    window: Path
    views: dict[str, Path]
    reports: dict[str, list[Any]]  # what the viewer says it could not visualise, by view


def _file_name(view_name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", view_name).strip("_").lower() + ".png"


def capture(
    client: Any,
    rrd: Path,
    out_dir: Path,
    at_s: float,
    *,
    views: bool = True,
    settle_s: float = 0.5,
) -> Shots:
    """Open ``rrd``, pause at simulated time ``at_s``, save the whole window (``window.png``)
    and, with ``views``, each view of the default blueprint (named after the view)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    client.open(str(Path(rrd).resolve()))
    state = None
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        state = client.get_state()
        if not state.loading and state.recordings and len(state.views) == len(blueprint.VIEW_NAMES):
            break
        time.sleep(0.1)
    else:
        raise TimeoutError(f"the viewer did not load {rrd} with every view: {state}")
    client.set_time(blueprint.TIMELINE, duration=float(at_s), play_state="paused")
    time.sleep(settle_s)
    window = out_dir / "window.png"
    client.save_screenshot(str(window.resolve()))
    shots: dict[str, Path] = {}
    reports: dict[str, list[Any]] = {}
    for view in state.views:
        reports[view.name] = list(view.reports)
        if views:
            path = out_dir / _file_name(view.name)
            client.save_screenshot(str(path.resolve()), view_id=view.view_id)
            shots[view.name] = path
    return Shots(window, shots, reports)


def screenshot(
    rrd: Path,
    png: Path,
    at_s: float,
    window: tuple[int, int] = DEFAULT_WINDOW,
    settle_s: float = 6.0,
) -> Path:
    """The default blueprint of ``rrd`` at ``at_s`` as one PNG (the README picture).

    ``settle_s``: wait this long after loading (the viewer's start-up notice fades).
    """
    with tempfile.TemporaryDirectory(prefix="loaderbus-shot-") as tmp:
        with headless_viewer(window=window) as client:
            shots = capture(client, rrd, Path(tmp), at_s, views=False, settle_s=settle_s)
        png.parent.mkdir(parents=True, exist_ok=True)
        with files.atomic_path(png) as partial:
            partial.write_bytes(shots.window.read_bytes())
    return png
