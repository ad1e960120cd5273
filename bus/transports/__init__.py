"""Opening a python-can bus the way python-can users expect, with a loaderbus default.

Where the bus comes from, highest precedence first:

1. command-line flags ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``
   (:func:`add_bus_arguments`, :func:`spec_from_args`);
2. python-can's environment variables ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``
   and ``CAN_CONFIG`` (JSON with any further keyword arguments);
3. python-can's configuration files (``~/can.conf``, ``/etc/can.conf``, ``~/.can``,
   ``~/.canrc``, section ``[default]``, read by :func:`can.util.load_file_config`);
4. the loaderbus default: interface ``loaderbus`` on the bus named ``default`` (a broker
   on a Unix socket in the user's runtime directory: ``loaderbus hub``, or
   ``--start-hub``).

A layer only contributes a channel, bitrate or extra keyword arguments when it names no
interface or the same interface as the one chosen, so ``-i virtual`` never inherits the
``can0`` channel of a ``socketcan`` entry in ``~/.canrc``.

Transports are providers registered by interface name (:data:`PROVIDERS`; the hooks are
:class:`bus.transports.base.Provider`): what to check before opening, a server to start
on demand (``--start-hub``), what a lost link looks like, how to close. The ones with
more than python-can's defaults (see ``docs/DESIGN.md`` and the README):

- ``loaderbus`` (default between processes): a broker (:mod:`bus.transports.broker`) on a
  Unix socket only the user can reach; one order of frames for every client, every frame
  checked, no client able to stall the others; clients reconnect when it restarts.
- ``virtual``: one process only (threads); frames are in order and never lost.
- ``remote``: python-can-remote's WebSocket protocol to a hub on 127.0.0.1 (the hardened
  :mod:`bus.transports.hub_server`, ``loaderbus hub --remote``); in order, lossless, a
  few hundred µs per round trip. If the hub dies, python-can-remote's ``shutdown()``
  raises ``OSError`` 107; :func:`close_bus` absorbs that.
- ``socketcan``: ``vcan0``/``can0`` on Linux machines with SocketCAN (not these ones).
- ``udp_multicast``: lossy under bursts, sends on whatever network interface the kernel
  picks, receives its own frames back; only safe inside a private network namespace
  with a multicast route on ``lo``.

Errors: :class:`BusError` (a :class:`can.CanInitializationError`) names the interface and
channel and says what to do; an unknown interface is a :class:`ValueError`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import weakref
from collections.abc import Mapping
from typing import Any

import can
import can.util

from bus.transports.base import SOURCES, BusError, BusLost, BusSpec, Provider, Server, port_accepts
from bus.transports.broker import DEFAULT_NAME
from bus.transports.faults import FaultyProvider
from bus.transports.loaderbus_provider import LoaderbusProvider
from bus.transports.local import MulticastProvider, SocketcanProvider, VirtualProvider
from bus.transports.remote import RemoteProvider, remote_address
from dbc.errors import BadInput

__all__ = [
    "DEFAULT_CHANNEL",
    "DEFAULT_INTERFACE",
    "LINK_ERRORS",
    "PROVIDERS",
    "SOURCES",
    "BusError",
    "BusLost",
    "BusSpec",
    "PhysicalBusRefused",
    "Provider",
    "Server",
    "add_bus_arguments",
    "add_interlock_argument",
    "check_interlock",
    "close_bus",
    "link_lost_message",
    "open_bus",
    "open_buses",
    "port_accepts",
    "private_server",
    "provider_for",
    "remote_address",
    "resolve_bus_spec",
    "spec_from_args",
    "start_server",
]

log = logging.getLogger(__name__)

#: Interface name -> what loaderbus knows about it.
PROVIDERS: dict[str, Provider] = {
    p.interface: p
    for p in (
        LoaderbusProvider(),
        RemoteProvider(),
        VirtualProvider(),
        SocketcanProvider(),
        MulticastProvider(),
    )
}
#: The loaderbus default transport between processes on one machine: the broker.
DEFAULT_INTERFACE = "loaderbus"
#: Its default channel: the bus named ``default`` in the user's runtime directory.
DEFAULT_CHANNEL = DEFAULT_NAME

_GENERIC = Provider()
_open_buses: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
#: The provider each open bus was opened through (by id; removed on close).
_providers: dict[int, Provider] = {}


def provider_for(interface: str) -> Provider:
    """The provider of ``interface`` (python-can's defaults when loaderbus has none)."""
    return PROVIDERS.get(interface, _GENERIC)


#: ``faulty`` wraps any other interface: it asks the others' providers.
PROVIDERS["faulty"] = FaultyProvider(provider_for)


#: What ``recv``/``send`` raise when the link is gone, over every provider:
#: ``except LINK_ERRORS``.
LINK_ERRORS: tuple[type[BaseException], ...] = tuple(
    dict.fromkeys(e for p in (_GENERIC, *PROVIDERS.values()) for e in p.link_errors)
)


def link_lost_message(spec: BusSpec, exc: BaseException) -> str:
    """One line saying which bus was lost and how: ``bus lost: hub at ws://... closed ...``.

    ``exc`` is what ``recv``/``send`` raised (one of :data:`LINK_ERRORS`).
    """
    return provider_for(spec.interface).lost_message(spec, exc)


def private_server() -> tuple[Server, BusSpec] | None:
    """A private server of the default transport for one session (``loaderbus run``
    without bus flags): a hub on a free loopback port. Stop it when done."""
    return provider_for(DEFAULT_INTERFACE).private_server()


class PhysicalBusRefused(BadInput):
    """A tool that moves a machine was pointed at what may be a physical bus."""


def check_interlock(spec: BusSpec, allowed: str | None, sends: str) -> None:
    """The interlock of tools that send machine controls or plant frames (``sends``
    says which): refuse, with one line, a bus that may have a real machine on it (any
    interface but the simulation-only ones, a ``vcan*`` channel or our own hub on this
    machine) unless ``allowed`` (``--physical-bus CHANNEL``) names its channel again."""
    if not provider_for(spec.interface).may_be_physical(spec):
        return
    channel = "" if spec.channel is None else str(spec.channel)
    if allowed is not None and allowed == channel:
        log.warning("--physical-bus %s: sending %s onto %s", channel, sends, spec.describe())
        return
    raise PhysicalBusRefused(
        f"refusing to send {sends} onto {spec.describe()} (interface from {spec.source}): it "
        f"may be a physical bus with a real machine on it; if a real machine may move, "
        f"say so with --physical-bus {channel or 'CHANNEL'}"
    )


def add_interlock_argument(parser: argparse.ArgumentParser) -> None:
    """``--physical-bus CHANNEL``: the only way past :func:`check_interlock`."""
    parser.add_argument(
        "--physical-bus",
        metavar="CHANNEL",
        help="allow sending onto a bus that may be physical (socketcan can0, a remote hub "
        "elsewhere, any hardware interface): name its channel again; a real machine may move",
    )


def start_server(spec: BusSpec) -> Server | None:
    """Start what ``spec`` needs if it is not running (a hub on a loopback address for
    ``remote``); None when nothing was started. Stop what it returns when done."""
    return provider_for(spec.interface).start_server(spec)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add python-can's usual ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``."""
    group = parser.add_argument_group(
        "CAN bus",
        "Which bus to use. Unset values come from CAN_INTERFACE / CAN_CHANNEL / "
        "CAN_BITRATE / CAN_CONFIG, then ~/.canrc or can.conf ([default] section), then "
        f"the loaderbus default: interface {DEFAULT_INTERFACE!r}, channel {DEFAULT_CHANNEL!r} "
        "(a broker started by `loaderbus hub`, or on demand with --start-hub).",
    )
    group.add_argument(
        "-i",
        "--interface",
        choices=sorted(can.VALID_INTERFACES),
        metavar="INTERFACE",
        help=f"python-can interface, e.g. loaderbus, remote, virtual, socketcan "
        f"(default: {DEFAULT_INTERFACE})",
    )
    group.add_argument(
        "-c",
        "--channel",
        help="channel: a bus name or socket path for loaderbus (default: "
        f"{DEFAULT_CHANNEL}), ws://127.0.0.1:PORT/ for remote, vcan0 for socketcan",
    )
    group.add_argument(
        "-b",
        "--bitrate",
        type=int,
        help="bitrate in bit/s for real interfaces (default: the interface's own; "
        "the DBC documents its bitrate, see `loaderbus dbc`)",
    )


def _cast(value: Any) -> Any:
    return can.util.cast_from_string(value) if isinstance(value, str) else value


def _environment_layer() -> dict[str, Any]:
    try:
        layer: dict[str, Any] = dict(json.loads(os.environ.get("CAN_CONFIG", "{}")))
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise ValueError(f"CAN_CONFIG is not a JSON object: {exc}") from exc
    for key, var in (("interface", "CAN_INTERFACE"), ("channel", "CAN_CHANNEL")):
        if os.environ.get(var):
            layer[key] = os.environ[var]
    if os.environ.get("CAN_BITRATE"):
        layer["bitrate"] = os.environ["CAN_BITRATE"]
    return layer


def _file_layer(context: str | None) -> dict[str, Any]:
    layer: dict[str, Any] = {}
    if context:
        layer.update(can.util.load_file_config(section=context))
    for key, value in can.util.load_file_config().items():
        layer.setdefault(key, value)
    return layer


def _normalise(layer: Mapping[str, Any]) -> dict[str, Any]:
    out = {k: _cast(v) for k, v in layer.items() if v is not None and v != ""}
    if "bustype" in out:
        out.setdefault("interface", out["bustype"])
        del out["bustype"]
    if "interface" in out:
        out["interface"] = str(out["interface"])
    return out


def resolve_bus_spec(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    *,
    context: str | None = None,
) -> BusSpec:
    """Resolve the bus: flags > environment > config files > the default broker.

    A channel that is a hub's URL (``ws://...``) given without an interface means the
    ``remote`` interface. ``context`` selects a named section of the configuration files
    (python-can's ``config_context``), tried before ``[default]``.
    """
    flags = {"interface": interface, "channel": channel, "bitrate": bitrate}
    layers = [
        ("flag", _normalise(flags)),
        ("environment", _normalise(_environment_layer())),
        ("config file", _normalise(_file_layer(context))),
        ("default", {"interface": DEFAULT_INTERFACE, "channel": DEFAULT_CHANNEL}),
    ]
    chosen, source = next((lay["interface"], name) for name, lay in layers if "interface" in lay)
    named = next((lay["channel"] for _, lay in layers[:3] if "channel" in lay), None)
    if source == "default" and str(named).startswith(("ws://", "wss://")):
        chosen = "remote"  # a hub's URL and no interface: python-can-remote is meant
        layers[3] = ("default", {"interface": "remote"})
    if chosen not in can.VALID_INTERFACES:
        raise ValueError(
            f"unknown CAN interface {chosen!r} (from {source}); "
            f"choose one of: {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    merged: dict[str, Any] = {}
    for _name, layer in layers:
        if layer.get("interface", chosen) != chosen:
            continue
        for key, value in layer.items():
            merged.setdefault(key, value)
    merged.pop("interface")
    chan = merged.pop("channel", None)
    if chan is None:
        chan = provider_for(chosen).default_channel()
    rate = merged.pop("bitrate", None)
    if rate is not None:
        try:
            rate = int(rate)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"bitrate must be an integer in bit/s, got {rate!r}") from exc
    return BusSpec(
        interface=chosen,
        channel=chan,
        bitrate=rate,
        kwargs=merged,
        source=source,
    )


def spec_from_args(args: argparse.Namespace) -> BusSpec:
    """The :class:`BusSpec` for parsed arguments of a parser given :func:`add_bus_arguments`."""
    return resolve_bus_spec(
        getattr(args, "interface", None),
        getattr(args, "channel", None),
        getattr(args, "bitrate", None),
    )


def open_bus(spec: BusSpec, **kwargs: Any) -> can.BusABC:
    """Open the bus described by ``spec``; ``kwargs`` override the spec's extra arguments.

    Raises :class:`BusError` with the interface, channel and a remedy when it fails.
    """
    provider = provider_for(spec.interface)
    options: dict[str, Any] = {**spec.kwargs, **kwargs}
    if spec.bitrate is not None:
        options.setdefault("bitrate", spec.bitrate)
    provider.check(spec)
    try:
        bus = can.Bus(interface=spec.interface, channel=spec.channel, ignore_config=True, **options)
    except BusError:
        raise
    except Exception as exc:
        hint = provider.open_hint(spec)
        raise BusError(f"cannot open CAN bus {spec.describe()}: {exc}{hint}") from exc
    _open_buses.add(bus)
    _providers[id(bus)] = provider
    log.debug("opened bus %s", spec.describe())
    return bus


def close_bus(bus: can.BusABC | None) -> None:
    """Shut ``bus`` down; never raises (a dead hub makes python-can-remote raise OSError)."""
    if bus is None:
        return
    provider = _providers.pop(id(bus), None) or _provider_of(bus)
    try:
        provider.close(bus)
    except Exception as exc:  # the peer is gone; nothing left to do but free our side
        log.debug("bus %s shut down with %r (peer already gone?)", bus.channel_info, exc)
        try:
            can.BusABC.shutdown(bus)  # mark it shut down, stop periodic tasks
        except Exception as inner:
            log.debug("base shutdown of %s failed: %r", bus.channel_info, inner)
    _open_buses.discard(bus)


def _provider_of(bus: can.BusABC) -> Provider:
    """The provider of a bus not opened by :func:`open_bus` (guessed from its class)."""
    module = type(bus).__module__
    return next(
        (
            p
            for name, p in PROVIDERS.items()
            if module.startswith((f"can_{name}", f"can.interfaces.{name}"))
        ),
        _GENERIC,
    )


def open_buses() -> list[can.BusABC]:
    """Buses opened by :func:`open_bus` in this process and not yet shut down."""
    return [b for b in list(_open_buses) if not getattr(b, "_is_shutdown", True)]
