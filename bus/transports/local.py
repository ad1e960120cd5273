"""The other interfaces loaderbus knows: ``virtual`` (one process), ``socketcan`` and
``udp_multicast``; what each needs said when it cannot be opened."""

from __future__ import annotations

from bus.transports.base import BusSpec, Provider


class VirtualProvider(Provider):
    """python-can's in-process bus: threads of one process; in order, never lossy."""

    interface = "virtual"
    in_process = True

    def may_be_physical(self, spec: BusSpec) -> bool:
        return False


class SocketcanProvider(Provider):
    """Linux SocketCAN: ``vcan0`` or a real ``can0`` (not on machines without the module)."""

    interface = "socketcan"

    def may_be_physical(self, spec: BusSpec) -> bool:
        return not str(spec.channel or "").startswith("vcan")  # vcan*: a virtual CAN device

    def open_hint(self, spec: BusSpec) -> str:
        return " (does the interface exist? `ip link show`; this kernel may lack SocketCAN)"


class MulticastProvider(Provider):
    """python-can's ``udp_multicast``: lossy under bursts, sends on whatever network
    interface the kernel picks; only safe inside a private network namespace."""

    interface = "udp_multicast"

    def open_hint(self, spec: BusSpec) -> str:
        return " (needs msgpack and a multicast route, e.g. inside a network namespace)"
