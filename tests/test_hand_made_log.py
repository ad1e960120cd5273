"""A log made with the README's "daemons by hand" recipe is verifiable: the logger runs
without ``--config``, the plant with its own ``--set``, and the plant ticks on after the
operator has left. ``replay --verify`` checks it against the built-in defaults (which
here are not what the plant ran: a divergence) or against the plant's own options (bit
for bit), up to the last tick the operator answered."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from helpers.processes import python_env, run, running, wait_until

from bus.transports.broker import BrokerProcess

PLANT_SET = "chassis.operating_mass=27000"  # the packaged machine: 24 800 kg


def _record_by_hand(tmp_path: Path) -> Path:
    (tmp_path / "bus").mkdir(mode=0o700)
    sock = tmp_path / "bus" / "s.sock"
    bus = ["-i", "loaderbus", "-c", str(sock)]
    py, env = sys.executable, python_env()
    log_path = tmp_path / "session.mcap"
    ready = {n: tmp_path / f"{n}.ready" for n in ("log", "op")}
    with BrokerProcess(sock):
        logger = [py, "-m", "loaderbus.cli", "log", "-o", str(log_path), *bus]
        operator = [py, "-m", "loaderbus.operator_cli", *bus, "--schedule", "lockstep"]
        plant = [py, "-m", "loaderbus.plant_cli", *bus, "--schedule", "lockstep"]
        with (
            running([*logger, "--ready-file", str(ready["log"])], env=env) as log_proc,
            running([*operator, "--duration", "6", "--ready-file", str(ready["op"])]) as op,
        ):
            wait_until(lambda: all(r.exists() for r in ready.values()), 60, "logger, operator")
            # the operator leaves after 6 s; the plant waits 1 s for it, then ticks alone
            argv = [*plant, "--duration", "9", "--lockstep-timeout", "1", "--set", PLANT_SET]
            result = run(argv, timeout=240, env=env)
            assert result.returncode == 0, result.stderr
            assert op.wait(60) == 0, op.communicate()[1]
            log_proc.send_signal(signal.SIGTERM)
            _, err = log_proc.communicate(timeout=30)
            assert log_proc.returncode == 0, err
    return log_path


def test_a_hand_made_log_verifies_against_the_plants_own_options(tmp_path: Path) -> None:
    log_path = _record_by_hand(tmp_path)
    verify = [sys.executable, "-m", "loaderbus.cli", "replay", "--verify", str(log_path)]
    # no configuration in the log: the built-in machine, which is not the one that ran
    result = run(verify, timeout=240)
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stdout.startswith("DIVERGED after "), result.stdout
    assert "the plant configured from the built-in defaults" in result.stdout
    # the plant's own options: bit for bit, up to the last tick the operator answered
    result = run([*verify, "--set", PLANT_SET], timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    line = result.stdout.strip()
    assert line.startswith("identical: ") and "the plant configured from the command line" in line
    compared = int(line.split(" over ", 1)[1].split(" ticks", 1)[0])
    assert 300 <= compared <= 302, line  # the operator ran 6 s: 300 ticks (and a last one)
    assert "later ticks, run without it, not compared" in line
    assert "Traceback" not in result.stderr
