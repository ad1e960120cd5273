"""Sessions over the loaderbus broker as separate processes: a broker killed and started
again mid-session (ECUs and logger reconnect, the log records the gap, the cycle
completes), and a ``loaderbus run`` killed with SIGKILL (nothing left running)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path

from helpers.processes import alive, descendants, python_env, running, wait_until

from bus.mcaplog.reader import load_log
from bus.transports.broker import BrokerProcess, listening, runtime_dir
from bus.transports.lbus import LoaderbusBus
from dbc import contract
from loaderbus.summary import format_summary, summarize


def test_a_session_survives_a_broker_restart(tmp_path: Path) -> None:
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    bus_args = ["-i", "loaderbus", "-c", str(sock)]
    py, env = sys.executable, python_env()
    log_path = tmp_path / "bus.mcap"
    ready = {n: tmp_path / f"{n}.ready" for n in ("log", "op", "plant")}
    broker = BrokerProcess(sock).start()
    second: BrokerProcess | None = None
    tick_id = contract.load_database().get_message_by_name(contract.SIM_TICK).frame_id
    watch = LoaderbusBus(str(sock))
    try:
        logger = [py, "-m", "loaderbus.cli", "log", "-o", str(log_path), *bus_args]
        operator = [py, "-m", "loaderbus.operator_cli", *bus_args, "--schedule", "lockstep"]
        plant = [py, "-m", "loaderbus.plant_cli", *bus_args, "--schedule", "lockstep"]
        with (
            running([*logger, "--ready-file", str(ready["log"])], env=env) as log_proc,
            running(
                [*operator, "--cycles", "1", "--ready-file", str(ready["op"])], env=env
            ) as op_proc,
        ):
            wait_until(
                lambda: ready["log"].exists() and ready["op"].exists(), 60, "logger, operator"
            )
            # the logger's stderr as it comes (it is not in the lock-step: the session may
            # end before its backoff brings it back, so the test waits for it below)
            assert log_proc.stderr is not None
            err_fd = log_proc.stderr.fileno()
            os.set_blocking(err_fd, False)
            said = bytearray()

            def logger_said(text: str) -> bool:
                with contextlib.suppress(BlockingIOError):
                    while chunk := os.read(err_fd, 65536):
                        said.extend(chunk)
                return text in said.decode(errors="replace")

            plant_argv = [*plant, "--duration", "300", "--lockstep-timeout", "60"]
            with running([*plant_argv, "--ready-file", str(ready["plant"])], env=env) as pl:
                ticks = 0

                def ticked(n: int) -> bool:
                    nonlocal ticks
                    # read what has come, but return as soon as there is enough: the
                    # plant may tick faster than we read
                    while ticks < n and (msg := watch.recv(0.05)) is not None:
                        ticks += msg.arbitration_id == tick_id
                    return ticks >= n

                wait_until(lambda: ticked(300), 120, "300 ticks")  # six simulated seconds in
                assert broker.process is not None
                broker.process.kill()  # SIGKILL: the bus is gone at once
                broker.process.wait()
                second = BrokerProcess(sock).start()
                wait_until(lambda: ticked(ticks + 100), 120, "ticks after the restart")
                wait_until(lambda: op_proc.poll() is not None, 240, "the operator's cycle")
                assert op_proc.returncode == 0, op_proc.communicate()[1]
                pl.send_signal(signal.SIGTERM)
                pl.wait(30)
            wait_until(lambda: logger_said("bus restored"), 60, "the logger back on the bus")
            os.set_blocking(err_fd, True)
            log_proc.send_signal(signal.SIGTERM)
            _, rest = log_proc.communicate(timeout=30)
            log_err = said.decode(errors="replace") + rest
        assert log_proc.returncode == 0, log_err
        assert "bus lost" in log_err and "bus restored" in log_err, log_err
        decoded = load_log(log_path)
        assert [e.event for e in decoded.events] == ["lost", "restored"], log_err
        summary = summarize(decoded)
        assert summary.totals.cycles_completed == 1
        # the gap is in the summary, placed in the session (six simulated seconds in or
        # later: the broker died after 300 ticks) and of a plausible length
        (gap,) = summary.link_gaps
        assert gap.at_s is not None and gap.at_s >= 300 * contract.tick_period_s() - 0.1
        assert gap.duration_s is not None and 0.0 < gap.duration_s < 120.0
        assert "bus link lost 1 time" in format_summary(summary)
        assert [e for e, _ in watch.link_events] == ["lost", "restored"]
    finally:
        watch.shutdown()
        broker.stop()
        if second is not None:
            second.stop()


def test_sigkill_of_loaderbus_run_leaves_nothing_running(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "loaderbus.cli", "run", "--cycles", "2", "-q", "--out", str(out)]
    before = {p.pid for p in descendants()}
    with running(cmd, env=python_env()) as proc:
        wait_until(lambda: (out / ".plant-ecu.ready").exists(), 120, "the session to start")
        mine = [p.pid for p in descendants() if p.pid not in before and p.pid != proc.pid]
        assert len(mine) >= 4, mine  # broker, logger, operator, plant
        sockets = list(runtime_dir().glob(f"run-{proc.pid}-*.sock"))
        assert sockets and all(listening(s) for s in sockets)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        wait_until(lambda: not any(alive(pid) for pid in mine), 20, "every child to end")
    assert not any(s.exists() for s in sockets)  # the broker cleaned its socket up
    # the logger stopped in order: its file is finalised, not just cut off
    assert load_log(out / "bus.mcap").complete


def test_ctrl_c_stops_a_run_in_order_with_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "loaderbus.cli", "run", "--cycles", "2", "-q", "--out", str(out)]
    with running(cmd, env=python_env()) as proc:
        wait_until(lambda: (out / ".plant-ecu.ready").exists(), 120, "the session to start")
        # a terminal's Ctrl-C goes to the whole foreground process group; the children
        # run in their own sessions, so only loaderbus run gets it
        os.killpg(os.getpgid(proc.pid), signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "Traceback" not in stdout
    assert "interrupted: the ECUs, then the logger, then the bus were stopped" in stdout
    assert load_log(out / "bus.mcap").complete
    for name in ("operator-ecu", "plant-ecu", "logger"):
        assert "Traceback" not in (out / f"{name}.log").read_text()


def test_a_dead_logger_stops_the_run_and_is_named(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "loaderbus.cli", "run", "--cycles", "4", "-q", "--out", str(out)]
    with running(cmd, env=python_env()) as proc:
        wait_until(lambda: (out / ".plant-ecu.ready").exists(), 120, "the session to start")
        logger = next(
            p for p in descendants() if "loaderbus.cli" in p.cmdline and " log " in p.cmdline
        )
        os.kill(logger.pid, signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "logger exited with code -9 during the session" in stdout
