"""python-can file-format plugin for ``.mcap`` (entry points in pyproject.toml).

With the package installed, python-can's own tools read and write loaderbus logs::

    python -m can.logger -i remote -c ws://127.0.0.1:54701/ -f bus.mcap
    python -m can.player -i remote -c ws://127.0.0.1:54701/ bus.mcap
    python -m can.logconvert bus.mcap bus.asc
    can.LogReader("bus.mcap")

Extra ``can.logger`` arguments become keyword arguments here: ``--dbc=FILE.dbc`` (the
DBC to decode with and store, default the repository's contract) and
``--config=FILE.json`` (a run configuration to store).
"""

from __future__ import annotations

import json
import os
from collections.abc import Generator
from pathlib import Path
from typing import Any

import can
from can.io.generic import MessageReader, MessageWriter

from bus.mcaplog.reader import iter_frames
from bus.mcaplog.writer import McapLogWriter


def _path(file: Any) -> Path:
    if isinstance(file, str | os.PathLike):
        return Path(file)
    name = getattr(file, "name", None)
    if isinstance(name, str):
        return Path(name)
    raise TypeError("the .mcap plugin needs a file path")


class McapCanWriter(MessageWriter):
    """``can.Logger`` for ``.mcap``: a :class:`McapLogWriter` with python-can's signature."""

    def __init__(
        self,
        file: Any,
        append: bool = False,
        dbc: str | os.PathLike[str] | None = None,
        config: str | os.PathLike[str] | dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        path = _path(file)
        if hasattr(file, "close") and not isinstance(file, str | os.PathLike):
            file.close()  # python-can may hand over an open file; MCAP writes its own
        db_text = None if dbc is None else Path(dbc).read_text(encoding="utf-8")
        cfg: dict[str, Any] | None
        if config is None or isinstance(config, dict):
            cfg = config
        else:
            cfg = json.loads(Path(config).read_text(encoding="utf-8"))
        self.writer = McapLogWriter(path, db_text, cfg, append=bool(append))

    def on_message_received(self, msg: can.Message) -> None:
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        self.writer.stop()

    @property
    def file_size(self) -> int:
        return self.writer.path.stat().st_size


class McapCanReader(MessageReader):
    """``can.LogReader`` for ``.mcap``: the raw frames of a loaderbus log, in bus order."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        self.path = _path(file)
        if hasattr(file, "close") and not isinstance(file, str | os.PathLike):
            file.close()

    def __iter__(self) -> Generator[can.Message, None, None]:
        yield from iter_frames(self.path)

    def stop(self) -> None:
        """Nothing to release: every iteration opens and closes the file itself."""
