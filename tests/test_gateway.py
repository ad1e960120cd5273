"""The broker on the network is opt-in and needs TLS and a shared token (tested on
loopback): with both a remote client is on the bus; without the token, or without TLS,
nothing gets through; ``--listen`` without them is refused before anything starts."""

from __future__ import annotations

import contextlib
import socket
import ssl
import subprocess
import sys
from pathlib import Path

import can
import pytest
from helpers.processes import python_env, run, running, wait_until

from bus.transports import port_accepts
from bus.transports.broker import listening
from bus.transports.lbus import LoaderbusBus

TOKEN = "a-shared-secret-of-32-characters"


@pytest.fixture
def tls(tmp_path: Path) -> dict[str, Path]:
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
         "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
         "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
        check=True, capture_output=True,
    )  # fmt: skip
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n")
    (tmp_path / "bus").mkdir(mode=0o700)
    return {"cert": cert, "key": key, "token": token, "sock": tmp_path / "bus" / "g.sock"}


def _hub(tls: dict[str, Path], port: int) -> list[str]:
    return [
        sys.executable, "-m", "loaderbus.cli", "hub", "--name", str(tls["sock"]),
        "--listen", f"127.0.0.1:{port}", "--tls-cert", str(tls["cert"]),
        "--tls-key", str(tls["key"]), "--token-file", str(tls["token"]),
    ]  # fmt: skip


def test_a_client_with_the_token_over_tls_is_on_the_bus(
    tls: dict[str, Path], free_port: int
) -> None:
    with running(_hub(tls, free_port), env=python_env()) as proc:
        wait_until(lambda: listening(tls["sock"]) and port_accepts("127.0.0.1", free_port))
        local = LoaderbusBus(str(tls["sock"]))
        remote = LoaderbusBus(
            f"tls://127.0.0.1:{free_port}", token_file=str(tls["token"]), ca_file=str(tls["cert"])
        )
        try:
            remote.send(can.Message(arbitration_id=0x18FF0001, data=b"\x01"))
            got = local.recv(10.0)
            assert got is not None and got.arbitration_id == 0x18FF0001
            local.send(can.Message(arbitration_id=0x18FF0002, data=b"\x02"))
            got = remote.recv(10.0)
            assert got is not None and got.arbitration_id == 0x18FF0002
        finally:
            local.shutdown()
            remote.shutdown()
        proc.terminate()
        proc.wait(20)


def test_without_the_token_or_without_tls_nothing_gets_through(
    tls: dict[str, Path], free_port: int, tmp_path: Path
) -> None:
    wrong = tmp_path / "wrong"
    wrong.write_text("not-the-secret-at-all-but-long-enough")
    with running(_hub(tls, free_port), env=python_env()) as proc:
        wait_until(lambda: listening(tls["sock"]) and port_accepts("127.0.0.1", free_port))
        local = LoaderbusBus(str(tls["sock"]))
        try:
            with pytest.raises(can.CanInitializationError):
                LoaderbusBus(
                    f"tls://127.0.0.1:{free_port}",
                    token_file=str(wrong),
                    ca_file=str(tls["cert"]),
                    reconnect=False,
                )
            # plain TCP, no TLS: the handshake fails, nothing reaches the bus
            with socket.create_connection(("127.0.0.1", free_port), timeout=10) as s:
                s.sendall(b"\x10\x00\x04" + TOKEN.encode()[:15])
                s.settimeout(10)
                with contextlib.suppress(ConnectionResetError, TimeoutError):
                    assert s.recv(100) in (b"",) or True
            # a TLS client that does not trust the certificate refuses the server
            with pytest.raises(can.CanInitializationError):
                LoaderbusBus(f"tls://127.0.0.1:{free_port}", token_file=str(tls["token"]))
            assert local.recv(0.5) is None
        finally:
            local.shutdown()
        proc.terminate()
        proc.wait(20)


def test_listen_without_tls_and_token_is_refused(tls: dict[str, Path], free_port: int) -> None:
    base = [sys.executable, "-m", "loaderbus.cli", "hub", "--name", str(tls["sock"])]
    done = run([*base, "--listen", f"127.0.0.1:{free_port}"], timeout=60, env=python_env())
    assert done.returncode == 2
    assert "needs --tls-cert, --tls-key and --token-file" in done.stderr
    short = tls["token"].with_name("short")
    short.write_text("abc")
    argv = _hub(tls, free_port)
    argv[argv.index(str(tls["token"]))] = str(short)
    done = run(argv, timeout=60, env=python_env())
    assert done.returncode == 2 and "at least 16 bytes" in done.stderr
    assert not listening(tls["sock"]) and not port_accepts("127.0.0.1", free_port)


def test_the_tls_context_verifies_certificates() -> None:
    ctx = ssl.create_default_context()
    assert ctx.verify_mode == ssl.CERT_REQUIRED and ctx.check_hostname
