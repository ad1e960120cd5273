"""Reading what a user names and writing what a command makes, safely.

Inputs: :func:`read_bytes` / :func:`read_text` open only regular files and read at most a
stated number of bytes (a directory, ``/dev/zero`` or a FIFO is one :class:`BadInput`
line, never a hang or an unbounded read); :func:`check_regular` does the same check for
readers that stream a file themselves.

Outputs: :func:`check_output` refuses to write over one of the command's inputs and
keeps an existing file unless the command was given ``--force``; :func:`atomic_path`
hands out a temporary name beside the output and renames it into place only when the
writer finished, so a crash or Ctrl-C never leaves a half-written file under the real
name.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

from dbc.errors import BadInput

#: The most a text input (TOML, JSON, DBC) may hold, bytes.
MAX_TEXT_BYTES = 16 * 1024 * 1024


def check_regular(path: str | os.PathLike[str], what: str = "file") -> Path:
    """``path`` as a Path when it names an existing regular file; else one BadInput line."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise BadInput(f"no such file or directory {p}") from None
    except OSError as exc:
        raise BadInput(f"cannot read {what} {p}: {(exc.strerror or str(exc)).lower()}") from None
    if stat.S_ISDIR(st.st_mode):
        raise BadInput(f"{p}: a directory, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise BadInput(f"{p}: not a regular file (a device, FIFO or socket), not a {what}")
    return p


def read_bytes(
    path: str | os.PathLike[str], what: str = "file", limit: int = MAX_TEXT_BYTES
) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; BadInput otherwise."""
    p = check_regular(path, what)
    try:
        with open(p, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # replaced since the check
                raise BadInput(f"{p}: not a regular file, not a {what}")
            data = f.read(limit + 1)
    except OSError as exc:
        raise BadInput(f"cannot read {what} {p}: {(exc.strerror or str(exc)).lower()}") from None
    if len(data) > limit:
        raise BadInput(f"{p}: larger than {limit // (1024 * 1024)} MiB, not a {what}")
    return data


def read_text(path: str | os.PathLike[str], what: str = "file", limit: int = MAX_TEXT_BYTES) -> str:
    """:func:`read_bytes` decoded as UTF-8; a binary file is one BadInput line."""
    data = read_bytes(path, what, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BadInput(f"{path}: not UTF-8 text (byte {exc.start}), not a {what}") from None


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True when ``a`` and ``b`` name one file (also through links or ``..``)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_output(
    path: str | os.PathLike[str],
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    *,
    force: bool = False,
    what: str = "output",
) -> Path:
    """Refuse (BadInput) an output that is one of ``inputs``, a directory, in a folder that
    does not exist, or an existing file when ``force`` is false."""
    p = Path(path)
    for source in inputs:
        if source is not None and same_file(p, source):
            raise BadInput(f"the {what} {p} is also an input ({source}): choose another name")
    if p.is_dir():
        raise BadInput(f"the {what} {p} is a directory")
    if not p.parent.is_dir():
        raise BadInput(f"no such directory {p.parent} for the {what} {p}")
    if not force and (p.exists() or p.is_symlink()):
        raise BadInput(f"{p} exists: kept; choose another name or pass --force to replace it")
    return p


def partial_name(path: str | os.PathLike[str]) -> Path:
    """The temporary name a file is written under before it is renamed to ``path`` (in
    the same folder, the suffix kept: ``.NAME.partial-PID.SUFFIX``)."""
    p = Path(path)
    return p.with_name(f".{p.stem}.partial-{os.getpid()}{p.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """``with atomic_path(out) as tmp:`` write ``tmp``; on a clean exit it is renamed to
    ``out`` (replacing it), on an error it is removed and ``out`` is left as it was."""
    final = Path(path)
    tmp = partial_name(final)
    try:
        yield tmp
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    os.replace(tmp, final)


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` under a temporary name, then rename it."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
