"""Bad input and a dying hub: one clear line and a defined exit code, never a traceback.

- ``loaderbus view/report/replay/recover`` on a missing or non-MCAP file: exit 2.
- ``loaderbus log -o`` into a missing directory, ``replay --speed`` <= 0: exit 2.
- Workplace values out of range: :class:`dbc.parameters.ConfigError`, ECUs exit 2.
- ``plant-ecu bench``: ``--set`` after the sub-command; a closed stdout is no traceback.
- The hub killed under ``plant-ecu``, ``operator-ecu`` and ``loaderbus log``: exit 1 with
  ``bus lost: hub at ws://... closed the connection``; the log file is finalised.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.processes import alive, python_env, running, wait_until
from test_mcap_log import session_frames, write_log

from bus.mcaplog.reader import iter_frames, load_log
from bus.stopping import Stop
from bus.transports import close_bus, open_bus
from bus.transports.broker import BrokerProcess
from bus.transports.hub import Hub
from dbc.errors import EXIT_BROKEN_PIPE
from dbc.parameters import ConfigError
from dbc.workplace import Workplace, load_values, workplace_ranges
from loaderbus import cli


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def not_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bad") / "notes.mcap"
    path.write_text("these are my notes, not a bus log\n" * 20)
    return path


def _commands(path: Path, out: Path) -> dict[str, list[str]]:
    return {
        "view": ["view", str(path), "--rrd", str(out / "x.rrd")],
        "report": ["report", str(path), "-o", str(out / "report")],
        "replay": ["replay", str(path), "-i", "virtual", "--no-timing"],
        "replay --verify": ["replay", "--verify", str(path)],
        "recover": ["recover", str(path), "-o", str(out / "recovered.mcap")],
    }


@pytest.mark.parametrize("command", ["view", "report", "replay", "replay --verify", "recover"])
def test_a_missing_file_is_one_line_and_exit_2(tmp_path: Path, command: str) -> None:
    missing = tmp_path / "no_such_run" / "bus.mcap"
    code, out, err = _cli(_commands(missing, tmp_path)[command])
    assert code == 2, err
    lines = err.strip().splitlines()
    name = command.split()[0]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"loaderbus {name}: ")
    assert "no such file or directory" in lines[0] and str(missing) in lines[0]
    assert "Traceback" not in err and out == ""


@pytest.mark.parametrize("command", ["view", "report", "replay", "replay --verify", "recover"])
def test_a_file_that_is_not_mcap_is_one_line_and_exit_2(
    tmp_path: Path, not_mcap: Path, command: str
) -> None:
    code, _, err = _cli(_commands(not_mcap, tmp_path)[command])
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"loaderbus {command.split()[0]}: ")
    assert str(not_mcap) in lines[0] and "not a" in lines[0] and "MCAP" in lines[0]
    assert "no DBC stored" not in lines[0]  # the file is no MCAP at all, let alone ours
    assert not (tmp_path / "recovered.mcap").exists()


def test_log_into_a_missing_directory_fails_before_opening_the_bus(tmp_path: Path) -> None:
    target = tmp_path / "nonexist" / "dir" / "x.mcap"
    code, _, err = _cli(["log", "-o", str(target), "-i", "virtual", "--duration", "5"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("loaderbus log: ")
    assert str(target.parent) in lines[0] and "no such directory" in lines[0]
    assert not target.parent.exists()


@pytest.mark.parametrize("speed", ["0", "-1", "nan", "fast"])
def test_replay_speed_must_be_a_positive_number(
    tmp_path: Path, speed: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bus.mcap"
    write_log(path, session_frames(3))
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", str(path), "-i", "virtual", "--speed", speed])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "argument --speed" in err and speed in err
    assert "Traceback" not in err
    from loaderbus.commands.replay import positive_float

    assert positive_float("0.25") == 0.25 and positive_float("1e3") == 1000.0


# ------------------------------------------------------------------ workplace ranges
@pytest.mark.parametrize(
    ("key", "value", "why"),
    [
        ("layout.a", 0.0, "outside its allowed range"),
        ("layout.b", -5.0, "outside its allowed range"),
        ("receiver.length", -1.0, "outside its allowed range"),
        ("receiver.width", 0.0, "outside its allowed range"),
        ("receiver.height", -0.1, "outside its allowed range"),
        ("receiver.capacity", 0.0, "outside its allowed range"),
        ("pile.height", 0.0, "outside its allowed range"),
        ("pile.density", -1700.0, "outside its allowed range"),
        ("pile.density", math.inf, "outside its allowed range"),
        ("receiver.passes", 0, "outside its allowed range"),
        ("pile.repose_angle", 0.0, "outside its allowed range"),
        ("pile.repose_angle", 90.0, "outside its allowed range"),
        ("pile.repose_angle", 120.0, "outside its allowed range"),
    ],
)
def test_workplace_values_out_of_range_name_the_parameter(key: str, value: float, why: str) -> None:
    values = load_values()
    section, name = key.split(".")
    values[section][name] = value
    with pytest.raises(ConfigError, match=why) as exc:
        Workplace.from_values(values)
    assert key in str(exc.value)


def test_workplace_limits_just_inside_are_accepted() -> None:
    values = load_values()
    values["pile"]["repose_angle"] = 89.9
    values["receiver"]["passes"] = 1
    lowest_b = workplace_ranges()["layout.b"][0]  # the range workplace.toml states
    values["layout"]["b"] = lowest_b
    wp = Workplace.from_values(values)
    assert (wp.pile_repose_angle, wp.passes, wp.b) == (89.9, 1, lowest_b)
    Workplace.from_values(load_values())  # the packaged workplace is valid


@pytest.mark.parametrize("prog", ["operator_cli", "plant_cli"])
def test_ecus_report_a_bad_workplace_in_one_line(prog: str) -> None:
    import importlib

    main = importlib.import_module(f"loaderbus.{prog}").main
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["-i", "virtual", "--set", "layout.b=-5"]) == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and "layout.b = -5" in lines[0] and "allowed range 1..100 m" in lines[0]
    assert lines[0].startswith(prog.replace("_cli", "-ecu") + ": error: ")


# ------------------------------------------------------------------ plant-ecu bench
def test_bench_takes_set_before_and_after_the_sub_command() -> None:
    from loaderbus.plant_cli import load_config, parse_args

    before = parse_args(["--set", "engine.high_idle=2000", "bench", "--json"])
    after = parse_args(["bench", "--json", "--set", "engine.high_idle=2000"])
    both = parse_args(["--set", "layout.b=12", "bench", "--set", "engine.high_idle=2000"])
    assert before.command == after.command == "bench" and after.json
    m_before, w_before = load_config(before)
    m_after, w_after = load_config(after)
    m_both, w_both = load_config(both)
    default, _ = load_config(parse_args(["bench"]))
    assert default["engine"]["high_idle"] != 2000.0
    assert m_before == m_after and m_before["engine"]["high_idle"] == 2000.0
    assert w_before == w_after
    assert m_both["engine"]["high_idle"] == 2000.0 and w_both.b == 12.0


def test_bench_reports_a_bad_set_after_the_sub_command_in_one_line() -> None:
    from loaderbus.plant_cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["bench", "--set", "engine.nope=1"]) == 2
    assert err.getvalue().strip().splitlines() == [
        "plant-ecu: error: --set 'engine.nope=1': no parameter 'engine.nope'"
    ]


def _closed_stdout(args: list[str]) -> subprocess.CompletedProcess[str]:
    """Run ``args`` with a stdout pipe whose reader is gone before it writes (``| head``)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run(
            args,
            stdin=subprocess.DEVNULL,
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            env=python_env(),
            timeout=120,
            start_new_session=True,
        )
    finally:
        os.close(write_end)
    return proc


@pytest.mark.parametrize(
    "args",
    [["loaderbus.plant_cli", "bench", "--json"], ["loaderbus.cli", "dbc", "--json"]],
    ids=["plant-ecu bench", "loaderbus dbc"],
)
def test_a_closed_stdout_is_no_traceback(args: list[str]) -> None:
    proc = _closed_stdout([sys.executable, "-m", *args])
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == ""
    assert proc.returncode == EXIT_BROKEN_PIPE


# ------------------------------------------------------------------ the hub dies
def _wait_file(path: Path, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"exited early: {proc.communicate()}"
        assert time.monotonic() < deadline, "not ready in time"
        time.sleep(0.02)


def _kill_hub(hub: Hub) -> None:
    assert hub.process is not None
    hub.process.kill()  # SIGKILL: no goodbye to the clients
    hub.stop()


@pytest.mark.parametrize(
    "command",
    [
        ["loaderbus.plant_cli", "--schedule", "realtime"],
        ["loaderbus.plant_cli", "--schedule", "lockstep"],  # waiting for an operator's ACK
        ["loaderbus.operator_cli", "--schedule", "realtime"],
        ["loaderbus.operator_cli", "--schedule", "lockstep"],  # waiting for SIM_TICK
    ],
    ids=["plant realtime", "plant lockstep", "operator realtime", "operator lockstep"],
)
def test_an_ecu_whose_hub_dies_exits_1_with_one_line(
    hub: Hub, tmp_path: Path, command: list[str]
) -> None:
    ready = tmp_path / "ready"
    args = [sys.executable, "-m", *command, "-i", "remote", "-c", hub.channel]
    with running([*args, "--ready-file", str(ready)], stdin=subprocess.DEVNULL) as proc:
        _wait_file(ready, proc)
        time.sleep(0.3)  # let it tick (or wait) on the bus for a while
        _kill_hub(hub)
        _, err = proc.communicate(timeout=60)
    prog = command[0].split(".")[1].replace("_cli", "-ecu")
    assert proc.returncode == 1, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    # the last line says what happened (a plant without an operator warned before)
    assert lines[-1] == f"{prog}: bus lost: hub at {hub.channel} closed the connection"
    assert [ln for ln in lines if "bus lost" in ln or "Error" in ln] == [lines[-1]]


def test_loaderbus_log_whose_hub_dies_finalises_the_file(hub: Hub, tmp_path: Path) -> None:
    out = tmp_path / "bus.mcap"
    ready = tmp_path / "ready"
    frames = session_frames(10)
    cmd = [sys.executable, "-m", "loaderbus.cli", "log", "-o", str(out), "--ready-file", str(ready)]
    cmd += ["-i", "remote", "-c", hub.channel]
    bus = open_bus(hub.spec)
    try:
        with running(cmd, stdin=subprocess.DEVNULL) as proc:
            _wait_file(ready, proc)
            for f in frames:
                bus.send(f)
            deadline = time.monotonic() + 60
            while sum(1 for _ in _snapshot_frames(out)) < len(frames):
                assert proc.poll() is None and time.monotonic() < deadline
                time.sleep(0.1)
            _kill_hub(hub)
            _, err = proc.communicate(timeout=60)
    finally:
        close_bus(bus)
    assert proc.returncode == 1, err
    assert "Traceback" not in err, err
    assert f"loaderbus log: bus lost: hub at {hub.channel} closed the connection" in err
    decoded = load_log(out)
    assert decoded.complete  # finalised: summary and footer written
    assert [bytes(m.data) for m in iter_frames(out)] == [bytes(f.data) for f in frames]


def _snapshot_frames(path: Path) -> list[object]:
    """The frames of a live log so far (read from a copy; [] before the first flush)."""
    if not path.exists():
        return []
    snap = path.with_suffix(".snap")
    snap.write_bytes(path.read_bytes())
    try:
        return list(iter_frames(snap))
    except ValueError:
        return []


# ------------------------------------------------------------------ signals
def test_stop_on_signals_sets_the_event_and_restores_the_handlers() -> None:
    from loaderbus.command import stop_on_signals

    calls: list[int] = []

    def mine(signum: int, _frame: object) -> None:
        calls.append(signum)

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        with stop_on_signals() as stop:
            assert not stop.is_set()
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.wait(5.0)
            assert calls == []  # ours was replaced inside the block
        assert signal.getsignal(signal.SIGTERM) is mine
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 5
        while not calls and time.monotonic() < deadline:
            time.sleep(0.01)
        assert calls == [signal.SIGTERM]
        given = Stop()
        with pytest.raises(RuntimeError), stop_on_signals(given):
            raise RuntimeError("boom")
        assert signal.getsignal(signal.SIGTERM) is mine  # restored after an error too
    finally:
        signal.signal(signal.SIGTERM, previous)


SIGNAL_STORM = """
import signal
from bus.stopping import stop_on_signals
signal.signal(signal.SIGTERM, signal.SIG_IGN)  # what the block restores: the storm's tail
with stop_on_signals() as stop:
    print("ready", flush=True)
    while not stop.is_set():
        stop.wait(0.0001)  # in and out of the event's lock, as a service's loop is
        stop.clear()
print("stopped", flush=True)
"""


def test_a_storm_of_signals_never_deadlocks_the_stop() -> None:
    """A parent's death sends several SIGTERMs (one per thread of the parent), and a
    handler may run inside itself or inside the event's own lock: the stop must still
    happen (the broker and the logger were once found asleep in Event.set inside
    Event.set)."""
    for _ in range(3):
        with running([sys.executable, "-c", SIGNAL_STORM], env=python_env()) as proc:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            for _ in range(200):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(proc.pid, signal.SIGTERM)
            out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and out.strip() == "stopped"


def test_a_broker_sent_many_sigterms_at_once_stops(tmp_path: Path) -> None:
    broker = BrokerProcess(tmp_path / "b.sock").start()
    try:
        assert broker.pid is not None
        for _ in range(50):
            with contextlib.suppress(ProcessLookupError):
                os.kill(broker.pid, signal.SIGTERM)
        wait_until(lambda: not alive(broker.pid), 20, "the broker to stop")  # type: ignore[arg-type]
        assert not (tmp_path / "b.sock").exists()  # it stopped in order
    finally:
        broker.stop()


HANGS_ON_STOP = """
import sys, time
from loaderbus.command import stop_on_signals
with stop_on_signals(exit_after_s=float(sys.argv[1])) as stop:
    print("ready", flush=True)
    stop.wait(60)
    time.sleep(60)  # a stop that hangs (sleep resumes after the handler ran)
print("left the block", flush=True)
"""


def test_a_service_whose_stop_hangs_says_where_and_exits() -> None:
    with running([sys.executable, "-c", HANGS_ON_STOP, "1.0"]) as proc:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert "left the block" not in out
    # every thread's stack, the main one in the sleep that hung (line 7 of the script)
    assert "most recent call first" in err and 'File "<string>", line 7' in err
