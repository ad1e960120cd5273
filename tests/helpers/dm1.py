"""DM1 as a J1939 receiver reads it off the bus: one frame for one DTC, a BAM (TP.CM and
TP.DT, reassembled) for several. Tests that judge faults from the bus use this, so that
two faults at once are not missed."""

from __future__ import annotations

import can
from cantools.database.can import Database

from bus.codec import Parser
from bus.j1939 import NetworkLayer, is_network_frame
from dbc.diagnostics import Fault, dm1_faults


class BusReader:
    """Feeds a bus's frames to ``parser``, a BAM's group reassembled first."""

    def __init__(self, parser: Parser, db: Database) -> None:
        self.parser = parser
        self.network = NetworkLayer((), db)

    def update(self, t_ns: int, msg: can.Message) -> str | None:
        if not is_network_frame(msg):
            return self.parser.update(t_ns, msg)
        name = None
        for source, pgn, payload in self.network.on_frame(msg, t_ns / 1e9).received:
            whole = self.network.delivered(source, pgn, payload, t_ns / 1e9)
            if whole is not None:
                name = self.parser.update(t_ns, whole)
        return name

    def faults(self, dm1: str) -> list[Fault]:
        """Every active fault of the DM1 message ``dm1`` last received."""
        return dm1_faults(self.parser.values(dm1), self.parser.payload(dm1))
