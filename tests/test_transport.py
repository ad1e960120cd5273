"""bus.transports: where the bus comes from, opening and closing it, frames between processes."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from can_remote.websocket import WebsocketClosed
from helpers.peer import frame
from helpers.processes import ROOT, python_env, running

from bus import transports
from bus.transports import (
    DEFAULT_CHANNEL,
    LINK_ERRORS,
    BusError,
    BusSpec,
    add_bus_arguments,
    close_bus,
    open_bus,
    open_buses,
    remote_address,
    resolve_bus_spec,
    spec_from_args,
)
from bus.transports.base import Provider
from bus.transports.hub import Hub
from bus.transports.remote import DEFAULT_CHANNEL as REMOTE_CHANNEL

PEER = str(ROOT / "tests" / "helpers" / "peer.py")


@pytest.fixture
def clean_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No CAN_* variables, HOME in a temporary folder (returned) without config files."""
    for var in list(os.environ):
        if var.startswith("CAN_"):
            monkeypatch.delenv(var)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf exists on this machine and would take part")
    return home


def write_canrc(home: Path, text: str) -> None:
    (home / ".canrc").write_text(text)


# --- precedence ---------------------------------------------------------------------------


def test_default_is_the_loaderbus_broker(clean_config: Path) -> None:
    spec = resolve_bus_spec()
    assert (spec.interface, spec.channel, spec.bitrate) == ("loaderbus", "default", None)
    assert spec.source == "default"
    assert DEFAULT_CHANNEL == "default"


def test_remote_defaults_to_the_hub_on_loopback(clean_config: Path) -> None:
    spec = resolve_bus_spec("remote")
    assert (spec.interface, spec.channel) == ("remote", REMOTE_CHANNEL)
    assert remote_address(spec) == ("127.0.0.1", 54701)


def test_canrc_is_used_when_nothing_else_is_set(clean_config: Path) -> None:
    write_canrc(
        clean_config, "[default]\ninterface = socketcan\nchannel = can0\nbitrate = 500000\n"
    )
    spec = resolve_bus_spec()
    assert (spec.interface, spec.channel, spec.bitrate) == ("socketcan", "can0", 500000)
    assert spec.source == "config file"


def test_environment_beats_canrc_and_does_not_inherit_its_channel(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_canrc(
        clean_config, "[default]\ninterface = socketcan\nchannel = can0\nbitrate = 500000\n"
    )
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    spec = resolve_bus_spec()
    assert spec.interface == "virtual"
    assert spec.source == "environment"
    # can0 and 500 kbit/s belong to the socketcan entry, not to the virtual bus
    assert spec.channel is None
    assert spec.bitrate is None


def test_environment_channel_and_bitrate_fill_in_under_the_canrc_interface(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_canrc(clean_config, "[default]\ninterface = socketcan\nchannel = can0\n")
    monkeypatch.setenv("CAN_CHANNEL", "vcan3")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    spec = resolve_bus_spec()
    assert (spec.interface, spec.channel, spec.bitrate) == ("socketcan", "vcan3", 250000)


def test_flags_beat_environment_and_canrc(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_canrc(clean_config, "[default]\ninterface = socketcan\nchannel = can0\n")
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "env-channel")
    spec = resolve_bus_spec("remote", "ws://127.0.0.1:1234/", 125000)
    assert (spec.interface, spec.channel, spec.bitrate) == (
        "remote",
        "ws://127.0.0.1:1234/",
        125000,
    )
    assert spec.source == "flag"


def test_flag_interface_alone_takes_the_default_hub_channel(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    assert resolve_bus_spec("remote").channel == REMOTE_CHANNEL
    monkeypatch.setenv("CAN_CHANNEL", "ws://127.0.0.1:4321/")
    # the environment names another interface, so its channel is not taken either
    assert resolve_bus_spec("remote").channel == REMOTE_CHANNEL


def test_can_config_json_passes_extra_arguments(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"interface": "virtual", "rx_queue_size": 7}))
    spec = resolve_bus_spec()
    assert spec.interface == "virtual"
    assert dict(spec.kwargs) == {"rx_queue_size": 7}


def test_named_canrc_section_comes_before_default(clean_config: Path) -> None:
    write_canrc(
        clean_config,
        "[default]\ninterface = socketcan\nchannel = can0\n\n"
        "[bench]\ninterface = virtual\nchannel = bench-bus\n",
    )
    assert resolve_bus_spec(context="bench").channel == "bench-bus"
    assert resolve_bus_spec().channel == "can0"


def test_unknown_interface_names_itself_and_its_source(
    clean_config: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "carrier-pigeon")
    with pytest.raises(ValueError, match=r"carrier-pigeon.*environment"):
        resolve_bus_spec()


def test_command_line_flags(clean_config: Path) -> None:
    parser = argparse.ArgumentParser(prog="x")
    add_bus_arguments(parser)
    args = parser.parse_args(["-i", "virtual", "-c", "bus7", "-b", "250000"])
    assert spec_from_args(args) == BusSpec("virtual", "bus7", 250000, {}, "flag")
    assert spec_from_args(parser.parse_args([])).channel == DEFAULT_CHANNEL
    text = parser.format_help()
    assert "--interface" in text and "--channel" in text and "--bitrate" in text
    assert DEFAULT_CHANNEL in text and "CAN_INTERFACE" in text and ".canrc" in text


# --- open and close -----------------------------------------------------------------------


def test_virtual_buses_in_one_process_see_each_other() -> None:
    spec = BusSpec("virtual", f"t-{uuid.uuid4()}")
    a, b = open_bus(spec), open_bus(spec)
    try:
        sent = frame("a", 3)
        a.send(sent)
        got = b.recv(1.0)
        assert got is not None
        assert (got.arbitration_id, bytes(got.data)) == (sent.arbitration_id, bytes(sent.data))
        assert a.recv(0.0) is None  # no own messages by default
    finally:
        close_bus(a)
        close_bus(b)
    assert open_buses() == []


def test_remote_without_hub_says_how_to_start_one(free_port: int) -> None:
    spec = BusSpec("remote", f"ws://127.0.0.1:{free_port}/")
    with pytest.raises(BusError) as info:
        open_bus(spec)
    text = str(info.value)
    assert f"ws://127.0.0.1:{free_port}/" in text and "loaderbus hub" in text
    assert isinstance(info.value, can.CanError)


def test_failing_interface_names_interface_and_channel() -> None:
    spec = BusSpec("socketcan", "loaderbus-no-such-if0")
    with pytest.raises(BusError, match=r"socketcan on loaderbus-no-such-if0"):
        open_bus(spec)


def test_close_bus_after_the_hub_died_does_not_raise(hub: Hub) -> None:
    bus = open_bus(hub.spec)
    hub.stop()
    with pytest.raises(LINK_ERRORS):  # what an ECU loop has to catch
        for _ in range(3):
            bus.recv(0.5)
            bus.send(frame("x", 0))
    close_bus(bus)  # python-can-remote's own shutdown raises OSError 107 here
    close_bus(bus)  # and twice is fine
    close_bus(None)
    assert open_buses() == []


def test_remote_frames_go_through_the_hub_in_order(hub: Hub) -> None:
    a, b = open_bus(hub.spec), open_bus(hub.spec)
    try:
        sent = [frame("x", i) for i in range(50)]
        for f in sent:
            a.send(f)
        got = [b.recv(2.0) for _ in sent]
        assert [(g.arbitration_id, bytes(g.data)) for g in got if g is not None] == [
            (f.arbitration_id, bytes(f.data)) for f in sent
        ]
        assert all(g is not None and g.is_extended_id for g in got)
    finally:
        close_bus(a)
        close_bus(b)


# --- two separate processes ---------------------------------------------------------------


@contextlib.contextmanager
def peers(
    bus_args: list[str], count: int, prefix: list[str] | None = None
) -> Iterator[tuple[subprocess.Popen[str], subprocess.Popen[str]]]:
    pre = prefix or []
    cmd = [*pre, sys.executable, PEER]
    with (
        running([*cmd, "alpha", "beta", str(count), *bus_args], env=python_env()) as a,
        running([*cmd, "beta", "alpha", str(count), *bus_args], env=python_env()) as b,
    ):
        yield a, b


def exchange(a: subprocess.Popen[str], b: subprocess.Popen[str]) -> list[dict[str, object]]:
    """Wait for both peers to be ready, let them go, return their JSON results."""
    for p in (a, b):
        assert p.stdout is not None
        line = p.stdout.readline().strip()
        if line != "ready":
            _, err = p.communicate(timeout=10)
            pytest.fail(f"peer did not get ready: {line!r}\n{err}")
    results = []
    outs = []
    for p in (a, b):
        assert p.stdin is not None
        p.stdin.write("go\n")
        p.stdin.flush()
    for p in (a, b):
        out, err = p.communicate(timeout=60)
        outs.append((p.returncode, out, err))
    for code, out, err in outs:
        assert code == 0, f"peer failed ({code}):\n{out}\n{err}"
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results


def expected_from(name: str, count: int) -> list[list[object]]:
    return [[f.arbitration_id, bytes(f.data).hex()] for f in (frame(name, i) for i in range(count))]


def test_two_processes_exchange_frames_over_the_default_transport(hub: Hub) -> None:
    count = 200
    with peers(["-i", "remote", "-c", hub.channel], count) as (a, b):
        res_a, res_b = exchange(a, b)
    assert res_a["received"] == expected_from("beta", count)
    assert res_b["received"] == expected_from("alpha", count)
    assert res_a["own"] == res_b["own"] == 0  # the hub does not echo a sender's frames


@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(), reason="needs SocketCAN with vcan0")
def test_two_processes_over_socketcan_vcan0() -> None:
    count = 100
    with peers(["-i", "socketcan", "-c", "vcan0"], count) as (a, b):
        res_a, res_b = exchange(a, b)
    assert res_a["received"] == expected_from("beta", count)
    assert res_b["received"] == expected_from("alpha", count)


@contextlib.contextmanager
def network_namespace() -> Iterator[str]:
    """A private network namespace with multicast routed on its loopback; deleted after."""
    if os.geteuid() != 0:
        pytest.skip("creating a network namespace needs root")
    name = f"loaderbus-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    add = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if add.returncode != 0:
        pytest.skip(f"ip netns add failed: {add.stderr.strip()}")
    try:
        for cmd in (
            ["ip", "link", "set", "lo", "up"],
            ["ip", "route", "add", "239.0.0.0/8", "dev", "lo"],
            ["ip", "-6", "route", "add", "local", "ff00::/8", "dev", "lo", "table", "local"],
        ):
            done = subprocess.run(
                ["ip", "netns", "exec", name, *cmd], capture_output=True, text=True
            )
            if done.returncode != 0:
                pytest.skip(f"{' '.join(cmd)} in the namespace failed: {done.stderr.strip()}")
        yield name
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def test_two_processes_over_udp_multicast_inside_a_namespace() -> None:
    pytest.importorskip("msgpack")
    count = 50  # small: udp_multicast loses frames in bursts
    with network_namespace() as ns:
        with peers(
            ["-i", "udp_multicast", "-c", "239.74.163.2"],
            count,
            prefix=["ip", "netns", "exec", ns],
        ) as (a, b):
            res_a, res_b = exchange(a, b)
        assert res_a["received"] == expected_from("beta", count)
        assert res_b["received"] == expected_from("alpha", count)
    assert ns not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


# --- the provider registry ------------------------------------------------------------------


def test_providers_are_found_by_interface_name() -> None:

    assert transports.provider_for("remote").default_channel() == REMOTE_CHANNEL
    assert transports.provider_for("loaderbus").default_channel() == DEFAULT_CHANNEL
    assert transports.provider_for("virtual").in_process
    generic = transports.provider_for("pcan")  # one loaderbus has no provider for
    assert type(generic) is Provider and generic.start_server(BusSpec("pcan")) is None
    # every provider's link errors are caught by LINK_ERRORS
    for p in transports.PROVIDERS.values():
        assert set(p.link_errors) <= set(transports.LINK_ERRORS)


def test_a_lost_link_is_said_by_its_provider() -> None:

    hub = BusSpec("remote", "ws://127.0.0.1:1234/")
    assert (
        transports.link_lost_message(hub, WebsocketClosed(1006, "gone"))
        == "bus lost: hub at ws://127.0.0.1:1234/ closed the connection"
    )
    assert transports.link_lost_message(BusSpec("socketcan", "can0"), OSError("down")) == (
        "bus lost: socketcan on can0: down"
    )
