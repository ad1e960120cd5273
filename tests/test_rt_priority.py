"""``--rt-priority``: an ECU under SCHED_FIFO, as a hardware-in-the-loop rig runs it
(bus.priority, loaderbus.daemon)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from helpers.processes import descendants, python_env, run, running, wait_until

from bus import priority
from bus.transports.broker import BrokerProcess, listening


def test_a_priority_outside_1_to_99_is_refused() -> None:
    for bad in (0, 100, -3):
        with pytest.raises(ValueError, match=r"1\.\.99"):
            priority.set_realtime_priority(bad)


def test_a_refused_priority_says_what_would_allow_it(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(priority.PriorityError, match="CAP_SYS_NICE") as err:
        priority.set_realtime_priority(10)
    assert "ulimit -r" in str(err.value)


@pytest.mark.parametrize("value", ["0", "100", "high"])
def test_the_command_line_refuses_a_bad_priority_before_anything_starts(value: str) -> None:
    res = run([sys.executable, "-m", "loaderbus.plant_cli", "--rt-priority", value], timeout=60)
    assert res.returncode == 2
    assert "--rt-priority" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or os.geteuid() != 0,
    reason="SCHED_FIFO needs root or CAP_SYS_NICE",
)
@pytest.mark.parametrize("module", ["loaderbus.plant_cli", "loaderbus.operator_cli"])
def test_an_ecu_runs_its_ticks_under_sched_fifo(module: str, tmp_path: Path) -> None:
    ready = tmp_path / "ready"
    argv = [sys.executable, "-m", module, "-i", "virtual", "-c", "rt-test",
            "--schedule", "realtime", "--rt-priority", "7", "--ready-file", str(ready)]  # fmt: skip
    with running(argv) as proc:
        wait_until(lambda: ready.exists() or proc.poll() is not None, 60, "the ECU to start")
        assert proc.poll() is None, proc.communicate()
        assert os.sched_getscheduler(proc.pid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
        assert priority.realtime_priority(proc.pid) == 7
    assert priority.realtime_priority(os.getpid()) == 0  # the test itself untouched


@pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or os.geteuid() != 0,
    reason="SCHED_FIFO needs root or CAP_SYS_NICE",
)
def test_what_a_prioritised_process_starts_runs_under_the_normal_scheduler() -> None:
    code = (
        "import os, subprocess, sys\n"
        "from bus.priority import set_realtime_priority, realtime_priority\n"
        "set_realtime_priority(5)\n"
        "probe = 'import os; print(os.sched_getscheduler(0))'\n"
        "child = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True)\n"
        "print(realtime_priority(), child.stdout.strip())\n"
    )
    res = run([sys.executable, "-c", code], timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["5", str(os.SCHED_OTHER)]


def test_the_hub_refuses_a_priority_it_cannot_give_a_remote_hub() -> None:
    res = run(
        [sys.executable, "-m", "loaderbus.cli", "hub", "--remote", "--rt-priority", "5"],
        timeout=60,
    )
    assert res.returncode == 2
    assert "--rt-priority" in res.stderr and "--remote" in res.stderr
    assert "Traceback" not in res.stderr


def test_the_broker_refuses_a_bad_priority_as_the_ecus_do() -> None:
    res = run([sys.executable, "-m", "bus.transports.broker", "--rt-priority", "0"], timeout=60)
    assert res.returncode == 2 and "--rt-priority" in res.stderr


@pytest.mark.parametrize(
    ("options", "policy"),
    [((), "SCHED_BATCH"), (("--scheduling", "normal"), "SCHED_OTHER")],
    ids=["default", "normal"],
)
def test_the_broker_forwards_under_the_policy_it_is_given(
    options: tuple[str, ...], policy: str, tmp_path: Path
) -> None:
    """By default a woken broker does not preempt the sender that woke it (SCHED_BATCH),
    so bursts reach it in one read; --scheduling normal keeps the fair scheduler's."""
    with BrokerProcess(tmp_path / "b.sock", options=options) as broker:
        assert broker.pid is not None
        got = os.sched_getscheduler(broker.pid) & ~os.SCHED_RESET_ON_FORK
        assert got == getattr(os, policy)


@pytest.mark.skipif(
    not hasattr(os, "sched_setscheduler") or os.geteuid() != 0,
    reason="SCHED_FIFO needs root or CAP_SYS_NICE",
)
def test_the_broker_under_a_priority_forwards_under_sched_fifo(tmp_path: Path) -> None:
    with BrokerProcess(tmp_path / "b.sock", options=("--rt-priority", "6")) as broker:
        assert broker.pid is not None and priority.realtime_priority(broker.pid) == 6


@pytest.mark.parametrize(
    ("scheduling", "policy"), [("batch", "SCHED_BATCH"), ("normal", "SCHED_OTHER")]
)
def test_loaderbus_hub_gives_its_broker_the_policy_asked_for(
    scheduling: str, policy: str, tmp_path: Path
) -> None:
    sock = tmp_path / "hub.sock"
    argv = [sys.executable, "-m", "loaderbus.cli", "hub", "--name", str(sock),
            "--scheduling", scheduling]  # fmt: skip
    with running(argv, env=python_env()) as proc:
        wait_until(lambda: listening(sock) or proc.poll() is not None, 60, "the broker")
        assert proc.poll() is None, proc.communicate()
        (broker,) = [p for p in descendants(proc.pid) if "bus.transports.broker" in p.cmdline]
        assert os.sched_getscheduler(broker.pid) & ~os.SCHED_RESET_ON_FORK == getattr(os, policy)
