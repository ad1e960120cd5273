"""``loaderbus view --serve`` listens where it says it does: 127.0.0.1 by default."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from loaderbus.viz import rerun_log, serve

GOLDEN_LOG = Path(__file__).parent / "data" / "golden" / "lockstep_2s.mcap"


def _connects(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=2.0):
            return True
    except OSError:
        return False


def _port(hostport: str) -> tuple[str, int]:
    host, _, port = hostport.rpartition(":")
    return host, int(port)


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from bus.mcaplog.reader import load_log

    out = tmp_path_factory.mktemp("serve") / "golden.rrd"
    rerun_log.write_rrd(load_log(GOLDEN_LOG), out)
    return out


def test_serves_on_loopback_only_and_reports_the_bound_ports(rrd: Path) -> None:
    viewer = serve.serve(rrd, grpc_port=0, web_port=0)
    try:
        served = viewer.served
        assert served is not None
        host, grpc_port = _port(served.grpc)
        assert host == "127.0.0.1"
        web_host, web_port = _port(served.web.removeprefix("http://").rstrip("/"))
        assert web_host == "127.0.0.1"
        assert _connects("127.0.0.1", grpc_port) and _connects("127.0.0.1", web_port)
        # bound to 127.0.0.1 itself, not to every interface: another loopback address
        # of this host is refused
        assert not _connects("127.0.0.2", grpc_port)
        assert not _connects("127.0.0.2", web_port)
    finally:
        viewer.stop()
    assert not viewer.running()


def test_a_missing_recording_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such recording"):
        serve.serve(tmp_path / "none.rrd")


def test_the_command_prints_what_it_binds_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "loaderbus.cli", "view", str(GOLDEN_LOG),
         "--rrd", str(tmp_path / "g.rrd"), "--serve", "--port", "0", "--web-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        assert "serving" in line, line
        grpc = line.split(" on ", 1)[1].split(" ", 1)[0]
        host, port = _port(grpc)
        assert host == "127.0.0.1" and _connects(host, port)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0  # a service: stopping it is a clean end
        assert not _connects(host, port)  # the viewer child went with it
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
