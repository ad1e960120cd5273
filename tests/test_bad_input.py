"""One line, exit 2, everywhere: every command's options and every file it reads.

A walk over every option of every command line (``loaderbus COMMAND``, ``plant-ecu``,
``operator-ecu``) that takes a number or a choice, with a table of bad values; and a
table of bad files (a directory, ``/dev/zero``, an empty, binary, non-UTF-8 or truncated
file; hypothesis for arbitrary bytes) for every option that names a file. Each must end
with one line on stderr and exit 2: no traceback, no usage block, no hang.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import itertools
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dbc
from loaderbus import cli, operator_cli, plant_cli, scenario

GOLDEN = Path(__file__).parent / "data" / "golden" / "lockstep_2s.mcap"
#: A bus that cannot be opened: a command that wrongly accepted its input fails fast.
NO_BUS = ["-i", "socketcan", "-c", "nosuch0"]
_counter = itertools.count()


def _parsers() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    for name in cli.commands():
        module = importlib.import_module(f"{cli.PACKAGE}.{name}")
        yield f"loaderbus {name}", cli.command_parser(name, module)
    yield "plant-ecu", plant_cli.build_parser()
    yield "operator-ecu", operator_cli.build_parser()


def _kind(action: argparse.Action) -> str | None:
    """ "number" for an option whose value is a number, "choice" for one with choices."""
    if not action.option_strings or action.nargs == 0:
        return None
    if action.choices:
        return "choice"
    if action.type in (int, float):
        return "number"
    if callable(action.type) and action.type not in (str, Path):
        with contextlib.suppress(Exception):
            if isinstance(action.type("1"), int | float):
                return "number"
    return None


def _required(parser: argparse.ArgumentParser) -> list[str]:
    """The least a command line needs besides the option under test."""
    argv: list[str] = []
    for action in parser._actions:
        if not action.option_strings and action.nargs != argparse.PARSER:
            if action.nargs not in ("?", "*") and not isinstance(
                action, argparse._SubParsersAction
            ):
                argv.append("x")
        elif action.required:
            argv += [action.option_strings[-1], "x"]
    return argv


def _valued_options() -> list[tuple[str, argparse.ArgumentParser, str, str]]:
    """(program, parser, option, kind) for every option taking a number or a choice."""
    out = []
    for prog, parser in _parsers():
        for action in parser._actions:
            kind = _kind(action)
            if kind is not None:
                out.append((prog, parser, action.option_strings[-1], kind))
    return out


OPTIONS = _valued_options()
BAD_VALUES = {"number": ["nan", "NaN", "inf", "-inf", "abc", ""], "choice": ["abc", ""]}
CASES = [(p, parser, o, v) for p, parser, o, k in OPTIONS for v in BAD_VALUES[k]]


def _one_line(code: int | None, err: str) -> str:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(
    ("prog", "parser", "option", "value"), CASES, ids=[f"{p} {o}={v}" for p, _, o, v in CASES]
)
def test_every_typed_option_refuses_a_bad_value_in_one_line(
    prog: str, parser: argparse.ArgumentParser, option: str, value: str
) -> None:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as done:
        parser.parse_args([f"{option}={value}", *_required(parser)])
    line = _one_line(done.value.code, err.getvalue())  # type: ignore[arg-type]
    assert line.startswith(f"{parser.prog}: error: ") and option in line, line


def test_the_walk_covers_the_options_the_issue_names() -> None:
    names = {(p, o) for p, _, o, _ in OPTIONS}
    for needed in [
        ("plant-ecu", "--duration"),
        ("loaderbus run", "--max-time"),
        ("loaderbus log", "--flush-interval"),
        ("loaderbus replay", "--speed"),
        ("loaderbus view", "--port"),
    ]:
        assert needed in names


# ------------------------------------------------------------------ files
def _commands(tmp: Path) -> dict[str, Callable[[Path], list[str]]]:
    """Every command line that reads a file, the file in its place; outputs unique."""

    def out(suffix: str) -> str:
        return str(tmp / f"out{next(_counter)}{suffix}")

    return {
        "view": lambda f: ["view", str(f), "--rrd", out(".rrd")],
        "report": lambda f: ["report", str(f), "-o", out("")],
        "recover": lambda f: ["recover", str(f), "-o", out(".mcap")],
        "replay --verify": lambda f: ["replay", "--verify", str(f)],
        "replay": lambda f: ["replay", str(f), "-i", "virtual", "--no-timing"],
        "log --config": lambda f: ["log", "-o", out(".mcap"), "--config", str(f), *NO_BUS],
        "log --dbc": lambda f: ["log", "-o", out(".mcap"), "--dbc", str(f), *NO_BUS],
        "run --scenario": lambda f: ["run", "-q", "--scenario", str(f), "--out", out("")],
        "plant-ecu --machine": lambda f: ["@plant", *NO_BUS, "--machine", str(f)],
        "plant-ecu --workplace": lambda f: ["@plant", *NO_BUS, "--workplace", str(f)],
        "operator-ecu --operator": lambda f: ["@operator", *NO_BUS, "--operator", str(f)],
        "operator-ecu --workplace": lambda f: ["@operator", *NO_BUS, "--workplace", str(f)],
    }


def _main(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    mains = {"@plant": plant_cli.main, "@operator": operator_cli.main}
    main, rest = (mains[argv[0]], argv[1:]) if argv[0] in mains else (cli.main, argv)
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(rest)
        except SystemExit as exc:  # argparse
            code = exc.code  # type: ignore[assignment]
    return code, err.getvalue()


def _bad_files(tmp: Path) -> dict[str, Path]:
    files = {
        "a directory": tmp,
        "/dev/zero": Path("/dev/zero"),
        "a binary file": tmp / "binary.bin",
        "not UTF-8": tmp / "latin1.txt",
        "an empty file": tmp / "empty",
        "a truncated DBC": tmp / "truncated.dbc",
        "a truncated MCAP header": tmp / "head.mcap",
    }
    files["a binary file"].write_bytes(bytes(range(256)) * 8)
    files["not UTF-8"].write_bytes("caf\xe9 = 1\n".encode("latin-1"))
    files["an empty file"].write_bytes(b"")
    text = dbc.dbc_text()
    # cut inside a quoted string, so that the half left is never a whole DBC by chance
    files["a truncated DBC"].write_text(text[: text.index('"', len(text) // 2) + 5])
    files["a truncated MCAP header"].write_bytes(GOLDEN.read_bytes()[:40])
    return files


#: Files a reader may accept (then the command goes on and fails on something else).
ACCEPTABLE = {
    # an empty TOML document is a valid scenario (no overrides): it would start a session
    ("run --scenario", "an empty file"),
}


@pytest.mark.parametrize(
    "command",
    [
        "view",
        "report",
        "recover",
        "replay --verify",
        "replay",
        "log --config",
        "log --dbc",
        "run --scenario",
        "plant-ecu --machine",
        "plant-ecu --workplace",
        "operator-ecu --operator",
        "operator-ecu --workplace",
    ],
)
def test_every_file_option_refuses_a_bad_file_in_one_line(tmp_path: Path, command: str) -> None:
    (tmp_path / "in").mkdir()
    files = _bad_files(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    argv_of = _commands(out)[command]
    for what, path in files.items():
        if (command, what) in ACCEPTABLE:
            continue
        code, err = _main(argv_of(path))
        assert code == 2, f"{command} on {what}: exit {code}: {err}"
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, (
            f"{command} on {what}: {err}"
        )


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(min_size=0, max_size=2000), keep=st.integers(min_value=0, max_value=4000))
def test_arbitrary_bytes_as_a_log_are_one_line(fuzz_dir: Path, data: bytes, keep: int) -> None:
    # arbitrary bytes, alone or after a real log's first bytes (past the magic)
    path = fuzz_dir / "fuzz.mcap"
    path.write_bytes(GOLDEN.read_bytes()[:keep] + data)
    for argv in (
        ["view", str(path), "--rrd", str(fuzz_dir / "f.rrd"), "--force"],
        ["replay", "--verify", str(path)],
    ):
        code, err = _main(argv)
        assert "Traceback" not in err, err
        if code != 0:
            assert code in (1, 2) and len(err.strip().splitlines()) == 1, err


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(min_size=1, max_size=500))
def test_arbitrary_bytes_as_a_scenario_are_one_line(fuzz_dir: Path, data: bytes) -> None:
    path = fuzz_dir / "fuzz.toml"
    path.write_bytes(data)
    try:
        scenario.build(path)
    except scenario.parameters.ConfigError as exc:
        assert "\n" not in str(exc)
