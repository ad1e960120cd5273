"""A multi-DTC DM1 in a log: the reader reassembles its BAM as a live receiver does.

A DM1 of two or more DTCs goes on the bus as a J1939 BAM (TP.CM_BAM, then TP.DT packets,
sent here by the project's own sender, ``bus.j1939.NetworkLayer``); the log holds the raw
TP frames. Read back (both decoders: the bulk one of ``load_log`` and the per-frame
``decode_frames``), each BAM is one DM1 sample at its last TP.DT with every DTC in its
payload, the same samples a live receiver (``tests/helpers/dm1.BusReader``: the network
layer and the codec) takes from the same frames; a BAM with a packet missing, one more
than T1 (750 ms) late, one never finished are counted, not decoded; single-frame DM1s
decode as before.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from helpers.dm1 import BusReader
from test_mcap_log import write_log

from bus import j1939
from bus.codec import Packer, Parser
from bus.mcaplog.reader import (
    DecodedLog,
    MessageSeries,
    database_from_text,
    decode_frames,
    iter_frames,
    load_log,
    read_contents,
    stored_dbc_text,
)
from bus.mcaplog.schema import RAW_TOPIC
from dbc import contract
from dbc.diagnostics import Dtc, Fault, dm1_faults, dm1_values

DB = contract.load_database()
NODES = ("ENGINE", "TRANSMISSION", "IMPLEMENT", "VEHICLE")
VEHICLE_FAULTS = [
    Dtc.CONTROLS_LOST.fault(3),
    Dtc.RECEIVER_COLLISION.fault(1),
    Dtc.MACHINE_IN_PILE.fault(7),
]
ENGINE_FAULTS = [Dtc.ENGINE_STALLED.fault(2), Fault(100, 1, 4), Fault(110, 0, 1)]
ONE_FAULT = {
    "DM1_VEHICLE": [Dtc.CONTROLS_LOST.fault(2)],
    "DM1_ENGINE": [Dtc.ENGINE_STALLED.fault(1)],
}
END_S = 9.0


def _dtcs(faults: Iterable[Fault]) -> list[tuple[int, int, int]]:
    return [(f.spn, f.fmi, f.occurrences) for f in faults]


def _zero(name: str) -> dict[str, Any]:
    m = DB.get_message_by_name(name)
    return {s.name: 0 for s in m.signals if s.name not in ("Checksum", "Counter")}


def bam(node: str, faults: list[Fault], t_s: float) -> list[can.Message]:
    """The frames of the DM1 of ``faults`` from ``node`` as our sender sends it at
    ``t_s``: a TP.CM_BAM, then the TP.DT packets 50 ms apart."""
    layer = j1939.NetworkLayer((node,), DB)
    out = layer.frames_of(Packer(DB), f"DM1_{node}", dm1_values(faults), t_s)
    assert len(out) == 1 and j1939.pgn_of(out[0].arbitration_id) == j1939.PGN_TP_CM
    for k in range(1, 100):
        out += layer.due(round(t_s + k * 0.01, 6))
    assert [j1939.pgn_of(f.arbitration_id) for f in out[1:]] == [j1939.PGN_TP_DT] * (len(out) - 1)
    return out


def _at(frame: can.Message, t_s: float) -> can.Message:
    frame.timestamp = t_s
    return frame


def session() -> tuple[list[can.Message], dict[str, list[float]]]:
    """Traffic of ``END_S`` seconds with BAMs good and broken, in bus order; and the
    times of the good BAMs' last TP.DT per DM1 message."""
    packer = Packer(DB)
    timed: list[tuple[float, can.Message]] = []
    for k in range(int(END_S / 0.02) + 1):  # EEC1 every 20 ms
        t = round(k * 0.02, 6)
        timed.append((t, packer.pack("EEC1", {**_zero("EEC1"), "EngineSpeed": 800 + k}, t)))
    for k in range(int(END_S)):  # single-frame DM1s, one DTC each, every second
        for name, when in (("DM1_VEHICLE", 0.3), ("DM1_ENGINE", 0.6)):
            t = k + when
            timed.append((t, packer.pack(name, dm1_values(ONE_FAULT[name]), t)))
    good: dict[str, list[float]] = {"DM1_VEHICLE": [], "DM1_ENGINE": []}
    # two BAMs at once, from two source addresses, packets interleaved
    for node, faults, t0 in (("VEHICLE", VEHICLE_FAULTS, 1.0), ("ENGINE", ENGINE_FAULTS, 1.02)):
        frames = bam(node, faults, t0)
        timed += [(f.timestamp, f) for f in frames]
        good[f"DM1_{node}"].append(frames[-1].timestamp)
    # a packet missing: the next is out of sequence
    missing = bam("VEHICLE", VEHICLE_FAULTS, 3.0)
    timed += [(f.timestamp, f) for f in missing if f is not missing[1]]
    # the last packet 800 ms after the one before (T1 is 750 ms)
    late = bam("ENGINE", ENGINE_FAULTS, 5.0)
    late[-1] = _at(late[-1], late[-2].timestamp + 0.8)
    timed += [(f.timestamp, f) for f in late]
    # the engine's next BAM is taken again
    again = bam("ENGINE", ENGINE_FAULTS[:2], 7.0)
    timed += [(f.timestamp, f) for f in again]
    good["DM1_ENGINE"].append(again[-1].timestamp)
    # never finished: the last packet does not come (long before the end; just before it)
    timed += [(f.timestamp, f) for f in bam("IMPLEMENT", VEHICLE_FAULTS, 7.5)[:-1]]
    timed += [(f.timestamp, f) for f in bam("TRANSMISSION", VEHICLE_FAULTS, END_S - 0.08)[:-1]]
    timed.sort(key=lambda tf: tf[0])
    return [f for _, f in timed], good


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[can.Message], dict]:
    frames, good = session()
    path = tmp_path_factory.mktemp("bam") / "bus.mcap"
    write_log(path, frames)
    return path, frames, good


def _samples(s: MessageSeries) -> list[tuple[float, list[tuple[int, int, int]]]]:
    return [(float(s.t_s[k]), _dtcs(dm1_faults(s.values(k), s.payload(k)))) for k in range(len(s))]


def _live(frames: list[can.Message], t0: float) -> dict[str, list[tuple[float, list]]]:
    """What a live receiver takes of the frames: per DM1 message, (time, DTCs)."""
    reader = BusReader(Parser(DB), DB)
    out: dict[str, list[tuple[float, list]]] = {}
    for f in frames:
        name = reader.update(round((f.timestamp - t0) * 1e9), f)
        if name is not None and name.startswith("DM1_"):
            out.setdefault(name, []).append(
                (round(f.timestamp - t0, 9), _dtcs(reader.faults(name)))
            )
    return out


def test_a_multi_dtc_dm1_reads_back_as_one_sample_with_every_dtc(logged: tuple) -> None:
    path, frames, good = logged
    log = load_log(path)
    t0 = frames[0].timestamp
    vehicle = log.messages["DM1_VEHICLE"]
    bams = sorted(vehicle.payloads)
    assert len(bams) == 1
    k = bams[0]
    assert float(vehicle.t_s[k]) == pytest.approx(good["DM1_VEHICLE"][0] - t0, abs=1e-9)
    assert int(vehicle.log_time_ns[k]) == round(good["DM1_VEHICLE"][0] * 1e9)
    assert _dtcs(dm1_faults(vehicle.values(k), vehicle.payload(k))) == [
        (int(Dtc.CONTROLS_LOST), Dtc.CONTROLS_LOST.fmi, 3),
        (int(Dtc.RECEIVER_COLLISION), Dtc.RECEIVER_COLLISION.fmi, 1),
        (int(Dtc.MACHINE_IN_PILE), Dtc.MACHINE_IN_PILE.fmi, 7),
    ]
    # its signals are the first DTC, as the DBC's frame defines it
    v = vehicle.values(k)
    assert v["DTC1_SPN_Low"] + (v["DTC1_SPN_High"] << 16) == int(Dtc.CONTROLS_LOST)
    assert v["DTC1_OccurrenceCount"] == 3
    engine = log.messages["DM1_ENGINE"]
    got = [
        (float(engine.t_s[i]), _dtcs(dm1_faults(engine.values(i), engine.payload(i))))
        for i in sorted(engine.payloads)
    ]
    assert got == [
        (pytest.approx(good["DM1_ENGINE"][0] - t0, abs=1e-9), _dtcs(ENGINE_FAULTS)),
        (pytest.approx(good["DM1_ENGINE"][1] - t0, abs=1e-9), _dtcs(ENGINE_FAULTS[:2])),
    ]


def test_broken_bams_are_counted_not_decoded(logged: tuple) -> None:
    path, frames, good = logged
    log = load_log(path)
    # good: the vehicle's, the engine's two; dropped: a packet missing, a packet late, one
    # whose last packet never came (T1 over by the end); unfinished: cut by the end
    assert log.transport.as_dict() == {"bam_received": 3, "bam_dropped": 3, "bam_unfinished": 1}
    t0 = frames[0].timestamp
    singles = {
        name: [round(k + when, 9) for k in range(int(END_S))]
        for name, when in (("DM1_VEHICLE", 0.3), ("DM1_ENGINE", 0.6))
    }
    for name in ("DM1_VEHICLE", "DM1_ENGINE"):
        want = sorted(singles[name] + [round(t - t0, 9) for t in good[name]])
        np.testing.assert_allclose(log.messages[name].t_s, want, atol=1e-9)
    for name in ("DM1_IMPLEMENT", "DM1_TRANSMISSION"):
        assert len(log.messages[name]) == 0


def test_single_frame_dm1s_decode_as_before(logged: tuple) -> None:
    path, frames, _ = logged
    log = load_log(path)
    dm1 = DB.get_message_by_name("DM1_VEHICLE")
    sent = [f for f in frames if contract.message_of_frame(DB, f.arbitration_id, True) is dm1]
    series = log.messages["DM1_VEHICLE"]
    singles = [k for k in range(len(series)) if series.payload(k) is None]
    assert len(singles) == len(sent) == int(END_S)
    for k, f in zip(singles, sent, strict=True):
        assert series.values(k) == dm1.decode(f.data, decode_choices=False, scaling=True)
        assert _dtcs(dm1_faults(series.values(k))) == _dtcs(ONE_FAULT["DM1_VEHICLE"])
    # and the raw frames are the frame table's, as they were: TP frames unknown, not taken
    table = log.frames
    tp = [
        i
        for i in range(len(table))
        if j1939.pgn_of(int(table.arbitration_id[i])) in (j1939.PGN_TP_CM, j1939.PGN_TP_DT)
    ]
    assert tp and all(table.name[i] == "" and not table.accepted[i] for i in tp)


def test_the_log_reads_as_a_live_receiver_takes_the_frames(logged: tuple) -> None:
    path, frames, _ = logged
    log = load_log(path)
    live = _live(frames, frames[0].timestamp)
    for name in ("DM1_VEHICLE", "DM1_ENGINE"):
        got = [(round(t, 9), dtcs) for t, dtcs in _samples(log.messages[name])]
        assert got == live[name], name


def _reference(path: Path) -> DecodedLog:
    """The per-frame decoder on the same raw frames and log times."""
    contents = read_contents(path, [RAW_TOPIC])
    times = [m.log_time for m in contents.messages]
    db = database_from_text(stored_dbc_text(contents))
    table, series = decode_frames(list(iter_frames(path)), db, times)
    return DecodedLog("", {}, table, series)


def test_both_decoders_reassemble_alike(logged: tuple) -> None:
    path, _, _ = logged
    got, want = load_log(path), _reference(path)
    assert got.transport == want.transport
    np.testing.assert_array_equal(got.frames.accepted, want.frames.accepted)
    for name, s in want.messages.items():
        g = got.messages[name]
        np.testing.assert_array_equal(g.t_s, s.t_s, err_msg=name)
        np.testing.assert_array_equal(g.log_time_ns, s.log_time_ns, err_msg=name)
        assert g.payloads == s.payloads, name
        for sig, values in s.signals.items():
            assert g.signals[sig].dtype == values.dtype, (name, sig)
            np.testing.assert_array_equal(g.signals[sig], values, err_msg=f"{name}.{sig}")


def test_t1_runs_on_simulated_time_as_in_a_lockstep_receiver(tmp_path: Path) -> None:
    """A plant running 20 times faster than real time: SIM_TICK every 1 ms of wall time,
    20 ms of simulated time. A BAM's packets go 50 ms apart in simulated time; one whose
    last packet is held back to tick 150, 47 ticks after the one before (940 ms simulated,
    47 ms wall), is dropped, as the lock-step receiver (which works in tick time) drops it."""
    packer = Packer(DB)
    layer = j1939.NetworkLayer(("VEHICLE",), DB)
    period = contract.tick_period_s(DB)
    frames: list[can.Message] = []
    held: can.Message | None = None
    done_at: list[float] = []
    for k in range(200):
        t_sim, t_wall = round(k * period, 9), k * 0.001
        out = []
        if k in (10, 100):
            out += layer.frames_of(packer, "DM1_VEHICLE", dm1_values(VEHICLE_FAULTS), t_sim)
        out += layer.due(t_sim)
        if k > 100 and any(
            f.data[0] == 2 and j1939.pgn_of(f.arbitration_id) == j1939.PGN_TP_DT for f in out
        ):
            held, out = out[0], []  # the second BAM's last packet: held back
        if k == 150 and held is not None:
            out.append(held)
        if k < 100 and any(
            f.data[0] == 2 and j1939.pgn_of(f.arbitration_id) == j1939.PGN_TP_DT for f in out
        ):
            done_at.append(k * period)
        frames += [_at(f, t_wall) for f in out]  # machine side: before its tick's SIM_TICK
        frames.append(packer.pack(contract.SIM_TICK, {"TickNumber": k, "SimTime": t_sim}, t_wall))
    path = tmp_path / "fast.mcap"
    write_log(path, frames)
    log = load_log(path)
    s = log.messages["DM1_VEHICLE"]
    assert log.transport.as_dict() == {"bam_received": 1, "bam_dropped": 1, "bam_unfinished": 0}
    assert len(s) == 1 and float(s.t_s[0]) == pytest.approx(done_at[0], abs=1e-9)
    assert _dtcs(dm1_faults(s.values(0), s.payload(0))) == _dtcs(VEHICLE_FAULTS)
    assert _reference(path).transport == log.transport


def test_a_log_without_bams_has_no_payloads(tmp_path: Path) -> None:
    packer = Packer(DB)
    frames = [
        packer.pack("DM1_ENGINE", dm1_values(ONE_FAULT["DM1_ENGINE"]), 0.1 * k) for k in range(5)
    ]
    path = tmp_path / "plain.mcap"
    write_log(path, frames)
    log = load_log(path)
    assert log.transport.as_dict() == {"bam_received": 0, "bam_dropped": 0, "bam_unfinished": 0}
    assert len(log.messages["DM1_ENGINE"]) == 5 and log.messages["DM1_ENGINE"].payloads == {}
