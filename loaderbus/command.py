"""How every loaderbus command runs: one line for an error, one exit-code map, one
place for signal handlers.

:func:`run_command` wraps a command's ``func(args)``: an error that reaches it is one
line on stderr (``PROG: MESSAGE``, never a traceback) and the exit code of
:func:`dbc.errors.exit_code_of` (2 bad input, 1 a lost link or a failed run, 141 when
stdout was closed). After a signal a service (an ECU, ``vecu``, ``log``, ``hub``, ``view
--serve``) exits 0, a clean stop; a command with an end of its own (``run``, ``replay``,
``study``) that the signal cut short exits 128 + its number (:meth:`Stop.exit_code`).
Bad input: a :class:`~dbc.errors.BadInput`, a missing or unreadable file (``OSError``),
a file the MCAP reader rejects.

:func:`stop_on_signals` (:mod:`bus.stopping`, re-exported here) turns SIGTERM and SIGINT
into a :class:`Stop` event inside a ``with`` block (restoring the handlers after it),
and remembers which signal came, so a command can exit with 128 + its number.
"""

from __future__ import annotations

import argparse
import errno
import logging
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from mcap.exceptions import McapError

from bus.mcaplog.reader import LogFormatError, database_from_text
from bus.stopping import Stop as Stop  # re-exported: every command's stop
from bus.stopping import stop_on_signals as stop_on_signals
from dbc import contract, files
from dbc.errors import (
    EXIT_BAD_INPUT,
    EXIT_BROKEN_PIPE,
    BadInput,
    LoaderbusError,
    exit_code_of,
)

log = logging.getLogger(__name__)


class OneLineParser(argparse.ArgumentParser):
    """The argument parser of every loaderbus command line: a usage error is one line
    (``PROG: error: WHAT (see PROG --help)``, exit 2), and a number option refuses NaN and
    the infinities (``--duration inf`` would run for ever, ``nan`` compares false with
    every limit)."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {text} (see {self.prog} --help)\n")

    def _get_value(self, action: argparse.Action, arg_string: str) -> Any:
        value = super()._get_value(action, arg_string)
        if isinstance(value, float) and not math.isfinite(value):
            raise argparse.ArgumentError(action, f"{arg_string!r} is not a finite number")
        return value


def read_dbc(path: str | os.PathLike[str], option: str) -> str:
    """The text of a DBC file an option names (``--dbc``, ``--trust-dbc``), parsed once so
    that a bad, binary or truncated file is one :class:`BadInput` line before anything
    else happens. A DBC that lacks messages of the loaderbus contract is refused."""
    text = files.read_text(path, "DBC file")
    try:
        db = database_from_text(text)
    except Exception as exc:  # cantools raises many kinds, none of them ours
        detail = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise BadInput(f"{option} {path}: not a valid DBC file ({detail})") from None
    missing = sorted(contract_names() - {m.name for m in db.messages})
    if missing:
        more = " ..." if len(missing) > 4 else ""
        raise BadInput(
            f"{option} {path}: lacks the contract's message(s) {', '.join(missing[:4])}{more} "
            "(truncated, or not a loaderbus DBC)"
        )
    return text


def contract_names() -> set[str]:
    """The names of the messages of the loaderbus contract (``dbc/wheel_loader.dbc``)."""
    return {m.name for m in contract.load_database().messages}


def add_trust_dbc_argument(parser: argparse.ArgumentParser) -> None:
    """``--trust-dbc FILE``: decode a log with this DBC instead of the one stored in it."""
    parser.add_argument(
        "--trust-dbc",
        type=Path,
        default=None,
        metavar="FILE",
        help="decode with this DBC instead of the one stored in the log (for a log whose "
        "stored DBC is damaged: its digest does not match)",
    )


def trusted_dbc(args: argparse.Namespace) -> str | None:
    """The text of ``--trust-dbc`` (None when not given)."""
    path = getattr(args, "trust_dbc", None)
    return None if path is None else read_dbc(path, "--trust-dbc")


def run_command(
    prog: str, func: Callable[[argparse.Namespace], int], args: argparse.Namespace
) -> int:
    """Run ``func(args)``; whatever error reaches here becomes one line and its exit code."""
    try:
        return int(func(args))
    except KeyboardInterrupt as exc:
        return exit_code_of(exc)
    except BrokenPipeError:
        return quiet_broken_pipe()
    except (McapError, LogFormatError) as exc:
        print(f"{prog}: {_mcap_error(exc, args)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except LoaderbusError as exc:
        print(f"{prog}: {error_line(exc)}", file=sys.stderr)
        return exit_code_of(exc)
    except OSError as exc:
        print(f"{prog}: {os_error_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as exc:  # bad input a library refused (a number, a text encoding)
        print(f"{prog}: {error_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT


def error_line(exc: BaseException) -> str:
    """The error as one line for users, after ``PROG: `` (``error: ...``; a lost bus
    says ``bus lost: ...``)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    prefix = exc.prefix if isinstance(exc, LoaderbusError) else "error: "
    return text if text.startswith(prefix) else f"{prefix}{text}"


def _input_path(args: argparse.Namespace) -> str | None:
    for key in ("input", "log", "logs", "path"):
        value = getattr(args, key, None)
        if isinstance(value, list | tuple) and len(value) == 1:
            value = value[0]
        if isinstance(value, str | os.PathLike):
            return str(value)
    return None


def _mcap_error(exc: Exception, args: argparse.Namespace) -> str:
    """``not a readable MCAP log PATH (detail)`` for a file the MCAP reader rejects."""
    text = str(exc) or type(exc).__name__
    path = _input_path(args)
    if path is not None and path in text:
        return text
    where = f" {path}" if path is not None else ""
    return f"not a readable MCAP log{where} ({text})"


def os_error_line(exc: OSError) -> str:
    """``no such file or directory PATH`` from an OSError (its strerror and file name)."""
    what = (exc.strerror or type(exc).__name__).lower()
    if exc.errno == errno.ENOENT:
        what = "no such file or directory"
    name = exc.filename if exc.filename is not None else ""
    target = f" {name}" if name != "" else ""
    if exc.filename2 is not None:
        target += f" -> {exc.filename2}"
    return f"{what}{target}" if target else str(exc)


def quiet_broken_pipe() -> int:
    """After a BrokenPipeError on stdout: silence stdout for good and return 141.

    The reader of our output left (``| head -1``); pointing stdout at /dev/null keeps
    Python's flush at exit from raising the same error again with a traceback.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
    return EXIT_BROKEN_PIPE
