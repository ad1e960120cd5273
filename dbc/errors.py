"""Every error loaderbus raises on purpose, and the exit code each one means.

One root, a small tree beneath it (python-can's ``CanError`` is the model); each class
lives where it is raised, and every command maps what reaches it with
:func:`exit_code_of`, in one place (``loaderbus.command``)::

    LoaderbusError                 exit 1   the root
     +-- BadInput (ValueError)     exit 2   a file, option or value that cannot be used
     |    +-- ConfigError          dbc.parameters      a parameter file or --set item
     |    +-- LogFormatError       bus.mcaplog.reader  a file that is not a readable log
     |    +-- LaunchError          loaderbus.launcher  a session that cannot run as asked
     |    +-- NotLockstepError     loaderbus.replay    a log replay --verify cannot check
     +-- LinkError                 exit 1   a bus, hub or peer unreachable or gone
     |    +-- BusError             bus.transports      a bus could not be opened
     |    +-- BusLost              bus.transports      the link to a bus in use broke
     |    +-- HubError             bus.transports.hub  a hub could not be started
     +-- RunError                  exit 1   a session or tool failed while running
          +-- SessionStalled       loaderbus.session   lock-step made no progress
          +-- DiskFull             bus.mcaplog.writer  the disk filled while logging
          +-- SelftestError        loaderbus.selftest  the bus self-test failed
          +-- ViewerUnavailable    loaderbus.viz       no Rerun viewer could be used

Outside the tree: 130 after SIGINT (Ctrl-C), 143 after SIGTERM, 141 when the reader of
stdout went away (SIGPIPE), 2 for argparse's usage errors and for an unreadable file
(``OSError``).
"""

from __future__ import annotations

import signal

#: Exit codes.
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


class LoaderbusError(Exception):
    """The root of every error loaderbus raises on purpose; ``exit_code`` says what a
    command exits with when it ends on this error. The message is one line for users."""

    exit_code = EXIT_FAILED
    #: What the one-line message starts with (after ``PROG: ``).
    prefix = "error: "


class BadInput(LoaderbusError, ValueError):
    """A file, option or value the user gave cannot be used (exit 2)."""

    exit_code = EXIT_BAD_INPUT


class LinkError(LoaderbusError):
    """A bus, hub or peer could not be reached, or went away (exit 1)."""


class RunError(LoaderbusError):
    """A session or tool failed while running (exit 1)."""


def exit_code_of(exc: BaseException) -> int:
    """The exit code a command ends with when ``exc`` reaches it."""
    if isinstance(exc, LoaderbusError):
        return exc.exit_code
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_SIGINT
    if isinstance(exc, BrokenPipeError):
        return EXIT_BROKEN_PIPE
    if isinstance(exc, OSError | ValueError):
        return EXIT_BAD_INPUT
    return EXIT_FAILED


def exit_code_for_signal(signum: int) -> int:
    """128 + the signal's number (130 for SIGINT, 143 for SIGTERM), as shells report it."""
    return 128 + int(signum)
