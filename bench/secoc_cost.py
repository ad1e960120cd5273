"""What the authenticated mode (``bus/secoc.py``, ``--secoc-key``) costs per frame.

Prints: microseconds per authenticate (the sender: MAC and authenticator frame) and per
verify (the receiver: the authenticator kept, then the frame checked), the median over
many frames; the frames and bus load it adds per second at the DBC's bit rate for each
sending node (from the DBC's cycle times of the authenticated groups); and the wall time
of a lock-step :func:`loaderbus.session.run_session` with and without a key.

Bits per frame: a 29-bit data frame of n bytes is 67 + 8 n bits with the 3-bit interframe
space (131 for 8 bytes); bit stuffing touches its first 54 + 8 n bits, at worst one bit
in four after the first (29 for 8 bytes, 160 in all); the load below adds a typical 10 %
of the stuffable bits (12 for 8 bytes, 143 in all) and states the worst case too.

    .venv/bin/python bench/secoc_cost.py [--frames 20000] [--sim-s 20] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from collections.abc import Sequence

from bus.codec import Packer
from bus.secoc import Authenticator, Verifier, cmac
from dbc import contract
from dbc.signals import controls_to_messages
from dbc.vectors import Controls
from dbc.workplace import load_values
from loaderbus.session import run_session
from operator_ecu.params import load_operator
from plant_ecu.params import load_machine

KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
#: The share of the stuffable bits taken as stuff bits (a typical figure, not a bound).
TYPICAL_STUFFING = 0.10


def frame_bits(dlc: int, stuffing: float | None = TYPICAL_STUFFING) -> float:
    """Bits on the bus of a 29-bit data frame of ``dlc`` bytes, interframe space included;
    ``stuffing`` as a share of the stuffable bits, None for the worst case."""
    stuffable = 54 + 8 * dlc  # SOF, identifier, control, data, CRC
    stuff = (stuffable - 1) // 4 if stuffing is None else stuffing * stuffable
    return 67 + 8 * dlc + stuff


def per_frame_us(frames: int) -> tuple[float, float, float]:
    """Median microseconds: authenticate, verify (authenticator and frame), one CMAC."""
    db = contract.load_database()
    tx = Packer(db)
    signer = Authenticator(KEY, tx)
    verifier = Verifier(KEY, db, max_age_ns=10**9)
    values = controls_to_messages(Controls(throttle=0.4, lift=0.2))["MACHINE_CONTROLS"]
    sign_ns, verify_ns = [], []
    for i in range(frames):
        frame = tx.pack("MACHINE_CONTROLS", values)
        t0 = time.perf_counter_ns()
        auth = signer.authenticate(frame)
        t1 = time.perf_counter_ns()
        assert auth is not None
        verifier.check(i, auth)
        ok = verifier.check(i, frame)
        t2 = time.perf_counter_ns()
        assert ok.parse, ok
        sign_ns.append(t1 - t0)
        verify_ns.append(t2 - t1)
    data = bytes(18)  # the primitive alone, for scale: data id, frame, freshness
    mac_ns = []
    for _ in range(frames):
        t0 = time.perf_counter_ns()
        cmac(KEY, data)
        mac_ns.append(time.perf_counter_ns() - t0)

    def us(ns: list[int]) -> float:
        return statistics.median(ns) / 1000

    return us(sign_ns), us(verify_ns), us(mac_ns)


def bus_load() -> tuple[int, list[tuple[str, list[str], float, float, float]], float, float]:
    """Per sending node: its authenticated groups, frames/s added, load added (typical
    and worst-case stuffing), and the whole bus's load without and with the mode."""
    db = contract.load_database()
    bitrate = int(db.dbc.attributes["Baudrate"].value) if db.dbc is not None else 250_000
    groups: dict[str, list[str]] = defaultdict(list)
    rate: dict[str, float] = defaultdict(float)
    for m in contract.authenticated_messages(db):
        node = m.senders[0]
        groups[node].append(m.name)
        rate[node] += 1000 / (m.cycle_time or 0)  # authenticated groups are cyclic
    auth_len = {}
    for node in groups:
        auth = contract.authenticator_of(node, db)
        assert auth is not None, node
        auth_len[node] = auth.length
    rows = [
        (
            node,
            groups[node],
            rate[node],
            rate[node] * frame_bits(auth_len[node]) / bitrate,
            rate[node] * frame_bits(auth_len[node], None) / bitrate,
        )
        for node in groups
    ]
    base = sum(
        1000 / (m.cycle_time or 0) * frame_bits(m.length) for m in contract.cyclic_messages(db)
    )
    added = sum(r[2] * frame_bits(auth_len[r[0]]) for r in rows)
    return bitrate, rows, base / bitrate, (base + added) / bitrate


def session_wall_s(sim_s: float, key: bytes | None, repeat: int) -> tuple[float, int]:
    """The best wall time of ``repeat`` lock-step sessions of ``sim_s``, and its frames."""
    best, frames = float("inf"), 0
    for _ in range(repeat):
        r = run_session(
            load_machine(),
            load_operator(),
            load_values(),
            cycles=1000,
            max_sim_time_s=sim_s,
            secoc_key=key,
        )
        assert r.plant.auth_failed == r.operator.auth_failed == 0
        if r.wall_time_s < best:
            best, frames = r.wall_time_s, len(r.frames)
    return best, frames


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=20_000, help="frames timed (default 20000)")
    p.add_argument("--sim-s", type=float, default=20.0, help="session length, simulated s")
    p.add_argument("--repeat", type=int, default=3, help="sessions per mode, best kept")
    args = p.parse_args(argv)

    sign, verify, mac = per_frame_us(args.frames)
    print(f"per protected frame (median of {args.frames}):")
    print(f"  authenticate (CMAC + authenticator frame) {sign:7.1f} us")
    print(f"  verify (authenticator kept, frame checked) {verify:7.1f} us")
    print(f"  one AES-128-CMAC of 18 bytes alone         {mac:7.1f} us")

    bitrate, rows, base, keyed = bus_load()
    print(
        f"\nadded on the bus at {bitrate // 1000} kbit/s (8-byte 29-bit frame: "
        f"{frame_bits(8, 0):.0f} bits + ~{frame_bits(8) - frame_bits(8, 0):.0f} stuff bits "
        f"typical, {frame_bits(8, None):.0f} bits worst case):"
    )
    for node, names, fps, load, worst in rows:
        print(
            f"  {node:<10} +{fps:5.0f} frames/s  +{100 * load:4.1f} % load "
            f"(worst {100 * worst:4.1f} %)  for {', '.join(names)}"
        )
    print(f"  bus load of the cyclic frames: {100 * base:.1f} % without, {100 * keyed:.1f} % with")

    plain, n_plain = session_wall_s(args.sim_s, None, args.repeat)
    secured, n_keyed = session_wall_s(args.sim_s, KEY, args.repeat)
    print(f"\nlock-step session of {args.sim_s:g} simulated s (best of {args.repeat}):")
    print(f"  without key {plain:6.2f} s wall, {n_plain} frames")
    print(
        f"  with key    {secured:6.2f} s wall, {n_keyed} frames "
        f"({secured / plain:.2f}x, +{1e6 * (secured - plain) / (n_keyed - n_plain):.1f} us "
        "per authenticator frame)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
