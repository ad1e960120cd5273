"""The operator's state machine drawn from its table (:mod:`operator_ecu.transitions`).

:func:`mermaid` renders a Mermaid ``stateDiagram-v2``; :func:`markdown` that diagram with
the table of edges and entry actions, the block ``docs/operator_fsm.md`` carries between
its markers (a test keeps it current). Regenerate it with::

    .venv/bin/python -m operator_ecu.diagram --write docs/operator_fsm.md

In the diagram an edge is labelled ``event / actions``; edges between the same two phases
with the same actions share one arrow (their events joined by commas). The waiting edges,
declared from every phase of the cycle and back to each, are drawn once, through a
``every phase of the cycle`` node, when they cover all of :data:`INTERRUPTIBLE`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from operator_ecu.phases import Phase
from operator_ecu.transitions import (
    INTERRUPTIBLE,
    MACHINE_STATE_LOST,
    MACHINE_STATE_RETURNED,
    TABLE,
    Edge,
    TransitionTable,
)

BEGIN = "<!-- operator-fsm:begin -->"
END = "<!-- operator-fsm:end -->"
#: The node that stands for every phase of the cycle.
ANY = "EVERY_PHASE"


def label(phase: Phase) -> str:
    """``P2A_TURN_LIMITED`` -> ``2a turn limited``."""
    if phase.value.startswith("P"):
        number, _, name = phase.value[1:].partition("_")
        return f"{number.lower()} {name.lower().replace('_', ' ')}"
    return phase.value.lower().replace("_", " ")


def _arrow(source: str, target: str, events: Sequence[str], e: Edge, note: str = "") -> str:
    text = ", ".join(events)
    if e.actions:
        text += " / " + ", ".join(e.actions)
    if e.internal:
        text += " (internal)"
    return f"    {source} --> {target} : {text}{note}"


def _grouped(table: TransitionTable) -> tuple[list[Edge], bool]:
    """The edges drawn one by one, and whether the waiting edges go through :data:`ANY`."""
    lost = {e.source for e in table.edges if e.event == MACHINE_STATE_LOST}
    back = {e.target for e in table.edges if e.event == MACHINE_STATE_RETURNED}
    compact = lost == back == set(INTERRUPTIBLE)
    special = (MACHINE_STATE_LOST, MACHINE_STATE_RETURNED)
    return [e for e in table.edges if not (compact and e.event in special)], compact


def mermaid(table: TransitionTable = TABLE) -> str:
    """The table as a Mermaid ``stateDiagram-v2``."""
    lines = ["stateDiagram-v2", f"    [*] --> {Phase.P0_INITIALISATION.value}"]
    for phase in Phase:
        lines.append(f"    {phase.value} : {label(phase)}")
        actions = table.on_entry.get(phase, ())
        if actions:
            lines.append(f"    {phase.value} : entry / {', '.join(actions)}")
    single, compact = _grouped(table)
    arrows: dict[tuple[Phase, Phase, tuple[str, ...], bool], list[Edge]] = {}
    for e in single:
        arrows.setdefault((e.source, e.target, e.actions, e.internal), []).append(e)
    for edges in arrows.values():
        first = edges[0]
        lines.append(
            _arrow(first.source.value, first.target.value, [e.event for e in edges], first)
        )
    if compact:
        waiting = Phase.WAITING_FOR_MACHINE
        lost = table.edge(INTERRUPTIBLE[0], MACHINE_STATE_LOST)
        back = table.edge(waiting, MACHINE_STATE_RETURNED, INTERRUPTIBLE[0])
        lines += [
            f'    state "every phase of the cycle (0 to 10)" as {ANY}',
            _arrow(ANY, waiting.value, [lost.event], lost),
            _arrow(waiting.value, ANY, [back.event], back, " (to the interrupted phase)"),
        ]
    for end in (Phase.FINISHED, Phase.NO_PROGRESS):
        if not table.edges_from(end):
            lines.append(f"    {end.value} --> [*]")
    return "\n".join(lines) + "\n"


def markdown(table: TransitionTable = TABLE) -> str:
    """The diagram and the tables of edges and entry actions, as Markdown."""
    out = ["```mermaid", mermaid(table).rstrip("\n"), "```", ""]
    out += [
        "| from | event | to | the operator perceives | actions |",
        "|---|---|---|---|---|",
    ]
    single, compact = _grouped(table)
    for e in single:
        actions = ", ".join([*e.actions, *(["internal: no entry actions"] if e.internal else [])])
        out.append(
            f"| {e.source.value} | `{e.event}` | {e.target.value} | {e.reason} | {actions} |"
        )
    if compact:
        lost = table.edge(INTERRUPTIBLE[0], MACHINE_STATE_LOST)
        back = table.edge(Phase.WAITING_FOR_MACHINE, MACHINE_STATE_RETURNED, INTERRUPTIBLE[0])
        out.append(
            f"| every phase of the cycle | `{lost.event}` | WAITING_FOR_MACHINE "
            f"| {lost.reason} | {', '.join(lost.actions)} |"
        )
        out.append(
            f"| WAITING_FOR_MACHINE | `{back.event}` | the interrupted phase "
            f"| {back.reason} | {', '.join(back.actions)} |"
        )
    out += ["", "| entering | entry actions |", "|---|---|"]
    out.append(f"| every phase | {', '.join(table.every_entry)} |")
    for phase, entry in table.on_entry.items():
        out.append(f"| {phase.value} | {', '.join(entry)} |")
    return "\n".join(out) + "\n"


def doc_block(text: str) -> str | None:
    """The text between the markers (None when they are missing)."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        return None
    return text[start + len(BEGIN) : end].strip("\n") + "\n"


def with_doc_block(text: str, block: str) -> str:
    """``text`` with the part between its markers replaced by ``block``."""
    if doc_block(text) is None:
        raise ValueError(f"no {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{block.rstrip()}\n{END}{tail}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m operator_ecu.diagram", description=__doc__.split("\n", 1)[0]
    )
    parser.add_argument("--write", metavar="PATH", help="regenerate the block in this file")
    parser.add_argument("--mermaid", action="store_true", help="the diagram only")
    args = parser.parse_args(argv)
    if args.write:
        path = Path(args.write)
        path.write_text(with_doc_block(path.read_text("utf-8"), markdown()), "utf-8")
        sys.stdout.write(f"{path}: operator state machine regenerated\n")
        return 0
    sys.stdout.write(mermaid() if args.mermaid else markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
