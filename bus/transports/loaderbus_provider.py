"""The ``loaderbus`` interface's provider: the broker is its server (the default bus)."""

from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import ClassVar

import can

from bus.transports.base import BusError, BusSpec, Provider, Server
from bus.transports.broker import DEFAULT_NAME, BrokerProcess, listening, runtime_dir, socket_path

_private = itertools.count()


class LoaderbusProvider(Provider):
    interface = "loaderbus"
    link_errors: ClassVar[tuple[type[BaseException], ...]] = (can.CanError, OSError)

    def default_channel(self) -> str:
        return DEFAULT_NAME

    def _path(self, spec: BusSpec) -> Path:
        try:
            return socket_path(spec.channel)
        except ValueError as exc:
            raise BusError(f"interface loaderbus: {exc}") from exc

    def check(self, spec: BusSpec) -> None:
        path = self._path(spec)
        if not listening(path):
            raise BusError(
                f"no loaderbus broker on {path} (interface loaderbus, channel "
                f"{spec.channel or DEFAULT_NAME}) — start one with `loaderbus hub` or "
                "give --start-hub"
            )

    def start_server(self, spec: BusSpec) -> Server | None:
        path = self._path(spec)
        if listening(path):
            return None
        return BrokerProcess(path).start()

    def private_server(self) -> tuple[Server, BusSpec]:
        path = runtime_dir() / f"run-{os.getpid()}-{next(_private)}.sock"
        broker = BrokerProcess(path).start()
        return broker, BusSpec(interface="loaderbus", channel=str(path), source="flag")

    def may_be_physical(self, spec: BusSpec) -> bool:
        return False  # the broker connects simulations only

    def lost_message(self, spec: BusSpec, exc: BaseException) -> str:
        return f"bus lost: loaderbus broker on {self._path(spec)}: {exc}"
