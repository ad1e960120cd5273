"""``loaderbus dbc``: the bus contract as a table (text, Markdown for the README, JSON).

Every figure comes from the DBC through cantools; the README's description of the bus is
this command's ``--markdown`` output (``tests/test_readme_bus.py`` keeps them equal).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cantools import j1939
from cantools.database.can import Database, Message, Signal

from dbc.contract import bitrate, e2e_data_id, load_database, tick_period_s
from dbc.diagnostics import Dtc, dm1_message_of, fmi_number


@dataclass
class SignalRow:
    name: str
    start: int
    length: int
    byte_order: str  # "intel" | "motorola"
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str
    spn: int | None
    receivers: list[str]
    choices: dict[int, str]


@dataclass
class MessageRow:
    name: str
    frame_id: int
    id_hex: str
    pgn: int
    priority: int
    source_address: int
    senders: list[str]
    cycle_time_ms: int | None
    dlc: int
    e2e_data_id: int | None
    signals: list[SignalRow]


def _signal_row(sig: Signal) -> SignalRow:
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    return SignalRow(
        name=sig.name,
        start=sig.start,
        length=sig.length,
        byte_order="intel" if sig.byte_order == "little_endian" else "motorola",
        signed=bool(sig.is_signed),
        scale=sig.scale,
        offset=sig.offset,
        minimum=sig.minimum,
        maximum=sig.maximum,
        unit=sig.unit or "",
        spn=sig.spn or None,
        receivers=list(sig.receivers),
        choices=choices,
    )


def _message_row(msg: Message) -> MessageRow:
    fid = j1939.frame_id_unpack(msg.frame_id)
    data_id = e2e_data_id(msg)
    return MessageRow(
        name=msg.name,
        frame_id=msg.frame_id,
        id_hex=f"0x{msg.frame_id:08X}",
        pgn=j1939.pgn_from_frame_id(msg.frame_id),
        priority=fid.priority,
        source_address=fid.source_address,
        senders=list(msg.senders),
        cycle_time_ms=msg.cycle_time,
        dlc=msg.length,
        e2e_data_id=data_id or None,
        signals=[_signal_row(s) for s in msg.signals],
    )


def describe_contract(db: Database | None = None) -> list[MessageRow]:
    """Every message of the contract with its signals, in DBC order."""
    db = db or load_database()
    return [_message_row(m) for m in db.messages]


def _num(x: float | None) -> str:
    if x is None:
        return ""
    return f"{x:.12g}" if not float(x).is_integer() else str(int(x))


def _range(s: SignalRow) -> str:
    return f"{_num(s.minimum)}..{_num(s.maximum)}"


def _choices(s: SignalRow) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(s.choices.items()))


def _layout(s: SignalRow, sep: str = "|") -> str:
    sign = "-" if s.signed else "+"
    order = "" if s.byte_order == "intel" else " motorola"
    return f"{s.start}{sep}{s.length}{sign}{order}"


def _cycle(m: MessageRow) -> str:
    return str(m.cycle_time_ms) if m.cycle_time_ms else "-"


def _pgn(m: MessageRow) -> str:
    return f"{m.pgn} (0x{m.pgn:04X})"


def _table(header: list[str], rows: list[list[str]], indent: str = "") -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in
              enumerate(header)]  # fmt: skip
    fmt = indent + "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*header).rstrip(), indent + "  ".join("-" * w for w in widths)]
    out += [fmt.format(*r).rstrip() for r in rows]
    return out


MESSAGE_HEADER = ["message", "id", "PGN", "sender", "cycle ms", "DLC", "E2E data id"]
SIGNAL_HEADER = ["signal", "start|len", "scale", "offset", "range", "unit", "SPN", "receivers",
                 "values"]  # fmt: skip


def _message_cells(m: MessageRow) -> list[str]:
    e2e = "-" if m.e2e_data_id is None else f"0x{m.e2e_data_id:04X}"
    return [m.name, m.id_hex, _pgn(m), ",".join(m.senders), _cycle(m), str(m.dlc), e2e]


def _signal_cells(s: SignalRow, sep: str = "|") -> list[str]:
    return [
        s.name,
        _layout(s, sep),
        _num(s.scale),
        _num(s.offset),
        _range(s),
        s.unit,
        "" if s.spn is None else str(s.spn),
        ",".join(s.receivers),
        _choices(s),
    ]


def _preamble(db: Database) -> str:
    return (
        f"{len(db.messages)} messages, J1939 29-bit identifiers, "
        f"{bitrate(db) // 1000} kbit/s, tick {tick_period_s(db) * 1000:g} ms (SIM_TICK). "
        "Every receiver (the ECUs, the logger, replay) takes a message at any J1939 "
        "priority: frames are matched by PGN, destination and source address "
        "(`dbc.contract.frame_key`)."
    )


def render_text(db: Database | None = None) -> str:
    """The contract as plain-text tables: the messages, then each message's signals."""
    db = db or load_database()
    rows = describe_contract(db)
    lines = [_preamble(db), ""]
    lines += _table(MESSAGE_HEADER, [_message_cells(m) for m in rows])
    for m in rows:
        lines += ["", " ".join(_message_cells(m)[:6])]
        lines += _table(SIGNAL_HEADER, [_signal_cells(s) for s in m.signals], indent="  ")
    return "\n".join(lines) + "\n"


def _md_row(cells: list[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [_md_row(header), "|" + "|".join("---" for _ in header) + "|"] + [
        _md_row(r) for r in rows
    ]


def render_markdown(db: Database | None = None) -> str:
    """The contract as Markdown (the README's bus section)."""
    db = db or load_database()
    rows = describe_contract(db)
    lines = [
        "Generated from `dbc/wheel_loader.dbc` by `loaderbus dbc --markdown`; do not edit by hand.",
        "",
        _preamble(db) + " Start bits and lengths in DBC Intel (little-endian) notation; "
        "`+` unsigned, `-` signed. Protected messages carry an E2E Profile 1 CRC in byte 0 "
        "and an alive counter in the low nibble of byte 1.",
        "",
    ]
    lines += _md_table(MESSAGE_HEADER, [_message_cells(m) for m in rows])
    lines += ["", "#### Diagnostic trouble codes", ""]
    lines += [
        "Proprietary SPNs (J1939 range 520192-524287) in the DM1 of the node named, active "
        "while the condition lasts (`dbc/diagnostics.py`, `Dtc`).",
        "",
    ]
    lines += _md_table(DTC_HEADER, dtc_rows(db))
    for m in rows:
        lines += ["", f"#### {m.name}", ""]
        lines += _md_table(SIGNAL_HEADER, [_signal_cells(s) for s in m.signals])
    return "\n".join(lines) + "\n"


DTC_HEADER = ["SPN", "FMI", "in", "name", "meaning"]


def dtc_rows(db: Database) -> list[list[str]]:
    """One row per trouble code: SPN, FMI (number and name), DM1 message, name, meaning."""
    return [
        [
            str(int(d)),
            f"{fmi_number(d.fmi_name, db)} {d.fmi_name}",
            dm1_message_of(d.node),
            d.name,
            d.description,
        ]
        for d in Dtc
    ]


def render_json(db: Database | None = None) -> str:
    """The contract as JSON: a list of messages with their signals."""
    data: list[dict[str, Any]] = [asdict(m) for m in describe_contract(db)]
    return json.dumps(data, indent=2) + "\n"


#: The README's generated bus section sits between these markers.
README_BEGIN = "<!-- dbc:begin -->"
README_END = "<!-- dbc:end -->"


def readme_block(readme: str) -> str | None:
    """The text between the README's dbc markers (None when the markers are missing)."""
    start = readme.find(README_BEGIN)
    end = readme.find(README_END)
    if start < 0 or end < start:
        return None
    return readme[start + len(README_BEGIN) : end].strip("\n") + "\n"


def with_readme_block(readme: str, markdown: str) -> str:
    """``readme`` with the text between its dbc markers replaced by ``markdown``."""
    if readme_block(readme) is None:
        raise ValueError(f"README has no {README_BEGIN} ... {README_END} block")
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{markdown.rstrip()}\n{README_END}{tail}"


def run(args: argparse.Namespace) -> int:
    if args.write_readme:
        path = Path(args.write_readme)
        path.write_text(with_readme_block(path.read_text("utf-8"), render_markdown()), "utf-8")
        print(f"{path}: bus section regenerated")
        return 0
    if args.json:
        print(render_json(), end="")
    elif args.markdown:
        print(render_markdown(), end="")
    else:
        print(render_text(), end="")
    return 0


#: One line for ``loaderbus --help``.
HELP = "print the bus contract (messages, ids, PGNs, cycle times, signals)"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Print the DBC contract as a table: every message with its id, PGN, "
    "sender, cycle time and DLC, then its signals (layout, scaling, range, unit, SPN, "
    "receivers, value table)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--markdown", action="store_true", help="Markdown (the README's table)")
    fmt.add_argument("--json", action="store_true", help="JSON")
    fmt.add_argument(
        "--write-readme",
        metavar="README",
        help="regenerate the Markdown between the README's dbc:begin/dbc:end markers",
    )
