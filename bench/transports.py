"""The inter-process transports side by side: round trip, fan-out, a stalled client.

For each transport (the loaderbus broker ``-i loaderbus`` with its shared ring, the
default, and without it, every frame through the broker; the hardened python-can-remote
hub ``-i remote``; and, when pyzmq is installed, a ZeroMQ XSUB/XPUB proxy as a
reference), measured in the same run on this machine, through python-can's API where
there is one:

- round trip: one frame out, an echo process sends one back; p50 / p99 over --pings,
  back to back, and again with a 1 ms pause before each ping (the echo asleep when the
  ping comes, as a lock-step peer is while the other side computes);
- fan-out: one sender, four receiving processes; frames per second each received of
  --burst frames, and how many were lost;
- a stalled client: a fifth client that connects and never reads; do the four still
  get everything, and how fast (no client may stall the others). For the loaderbus
  broker, a python-can client as any other (on the ring) and, in a third run, a client
  on the socket, to which the broker forwards the ring's frames (the ring's worst case).

Usage: ``.venv/bin/python bench/transports.py [--pings 2000] [--burst 50000] [--placement]
[--json PATH]``;
prints a table and the transport issue's budgets for the default bus (T1 round trip at
most 100 µs, T2 at least 50 000 frames/s to four clients, T3 the same with a stalled
fifth client, nothing lost) and writes ``runs/bench/transports.json``. Run it on a quiet
machine: the figures are wall-clock. ``--placement`` adds the broker's round trip with the
processes pinned to each placement over two CPUs (what a wake-up across CPUs costs, the
reason the unpinned round trip comes out at either of two levels): the ring's two ends,
the socket-only broker's three processes; and the floor of a design with no process
between the two ends: a raw Unix socket pair, unpinned and pinned.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
from budget import Budget, add_json_argument, report

from bus.transports.broker import BrokerProcess
from bus.transports.hub import Hub, free_port

ROOT = Path(__file__).resolve().parents[1]

ECHO = r"""
import sys, can
bus = can.Bus(interface=sys.argv[1], channel=sys.argv[2])
print("ready", flush=True)
while True:
    m = bus.recv(1.0)
    if m is None:
        continue
    if m.arbitration_id == 0x1:
        break
    bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data))
bus.shutdown()
"""

COUNTER = r"""
import sys, time, can
bus = can.Bus(interface=sys.argv[1], channel=sys.argv[2])
n = int(sys.argv[3]); seen = 0; t0 = None
print("ready", flush=True)
deadline = time.monotonic() + 120
while seen < n and time.monotonic() < deadline:
    m = bus.recv(2.0)
    if m is None:
        if t0 is not None:
            break
        continue
    if t0 is None:
        t0 = time.perf_counter()
    seen += 1
t1 = time.perf_counter()
print(seen, (t1 - t0) if t0 else 0.0, flush=True)
bus.shutdown()
"""

STALLER = r"""
import socket, sys, time
sys.path.insert(0, sys.argv[3])
kind, channel = sys.argv[1], sys.argv[2]
if kind == "loaderbus-socket":  # a client on the broker's socket, not on its ring
    from bus.transports import wire
    s = socket.socket(socket.AF_UNIX); s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(channel); s.sendall(wire.hello("staller"))
else:
    import can
    b = can.Bus(interface=kind, channel=channel)
print("ready", flush=True)
time.sleep(600)
"""


def _spawn(code: str, *args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True, env=env
    )
    assert proc.stdout is not None
    proc.stdout.readline()  # "ready"
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


#: The pause before each ping of the second round trip measured: the echo asleep when
#: the ping comes, as a lock-step peer is while the other side computes.
ASLEEP_GAP_S = 0.001


def round_trip(
    interface: str,
    channel: str,
    pings: int,
    cpus: tuple[int, int] | None = None,
    gap_s: float = 0.0,
) -> dict[str, float]:
    """p50 and p99 of ``pings`` round trips; ``cpus``: pin this process (the sender) and
    the echo to these CPUs for the measurement; ``gap_s``: a pause before each ping (the
    echo asleep when it comes, as a lock-step peer is while the other side computes)."""
    echo = _spawn(ECHO, interface, channel)
    bus = can.Bus(interface=interface, channel=channel)
    mine = os.sched_getaffinity(0)
    if cpus is not None:
        os.sched_setaffinity(0, {cpus[0]})
        os.sched_setaffinity(echo.pid, {cpus[1]})
    try:
        msg = can.Message(arbitration_id=0x18FF0000, data=bytes(8))
        rtt = []
        for _ in range(pings):
            if gap_s:
                time.sleep(gap_s)
            t0 = time.perf_counter_ns()
            bus.send(msg)
            while True:
                got = bus.recv(5.0)
                if got is None:
                    raise RuntimeError("no echo")
                if got.arbitration_id == 0x18FF0001:
                    break
            rtt.append((time.perf_counter_ns() - t0) / 1000.0)
        bus.send(can.Message(arbitration_id=0x1, data=b""))
        rtt.sort()
        return {
            "rtt_p50_us": rtt[len(rtt) // 2],
            "rtt_p99_us": rtt[int(0.99 * len(rtt))],
        }
    finally:
        os.sched_setaffinity(0, mine)
        bus.shutdown()
        _stop(echo)


def placements(pings: int, ring: bool) -> list[dict[str, Any]]:
    """The broker's round trip with the sender, the echo and the broker each pinned to a
    CPU, for every placement over the first two CPUs: what a cross-CPU wake-up costs.
    On the ring the broker is on no frame's way (two wake-ups a round trip, both
    between the two ends); without it, four, each through the broker."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.sock"
        with BrokerProcess(path, options=[] if ring else ["--no-ring"]) as process:
            assert process.pid is not None
            sender = 0  # the mirror images (sender on CPU 1) measure the same
            hubs = (1,) if ring else (0, 1)
            for echo, hub in itertools.product((0, 1), hubs):
                os.sched_setaffinity(process.pid, {hub})
                r = round_trip("loaderbus", str(path), pings, (sender, echo))
                if ring:
                    crossings, wakeups = (sender != echo) * 2, 2
                else:
                    crossings, wakeups = (sender != hub) * 2 + (echo != hub) * 2, 4
                rows.append({"ring": ring, "sender": sender, "echo": echo, "broker": hub,
                             "cross_cpu_wakeups": crossings, "wakeups": wakeups, **r})  # fmt: skip
    return rows


PAIR_ECHO = r"""
import socket, sys
s = socket.socket(fileno=int(sys.argv[1]))
while True:
    d = s.recv(64)
    if not d or d[:1] == b"q":
        break
    s.sendall(d)
"""


def pair_round_trip(pings: int, cpus: tuple[int, int] | None) -> dict[str, float]:
    """The floor of any design with no process between the two ends: a raw 16-byte
    round trip over a Unix socket pair (no python-can, no broker), the two ends pinned
    to ``cpus`` (sender, echo) or, with None, where the scheduler puts them."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    echo = subprocess.Popen(
        [sys.executable, "-c", PAIR_ECHO, str(b.fileno())], pass_fds=[b.fileno()]
    )
    b.close()
    mine = os.sched_getaffinity(0)
    try:
        if cpus is not None:
            os.sched_setaffinity(0, {cpus[0]})
            os.sched_setaffinity(echo.pid, {cpus[1]})
        for _ in range(200):  # warm up (and the child's start)
            a.sendall(bytes(16))
            a.recv(64)
        rtt = []
        for _ in range(pings):
            t0 = time.perf_counter_ns()
            a.sendall(bytes(16))
            a.recv(64)
            rtt.append((time.perf_counter_ns() - t0) / 1000.0)
    finally:
        os.sched_setaffinity(0, mine)
        a.sendall(b"q")
        a.close()
        _stop(echo)
    rtt.sort()
    return {"rtt_p50_us": rtt[len(rtt) // 2], "rtt_p99_us": rtt[int(0.99 * len(rtt))]}


def fan_out(
    interface: str, channel: str, burst: int, staller: bool, staller_kind: str | None = None
) -> dict[str, float]:
    """One sender, four receiving processes, ``burst`` frames; ``staller``: beside a fifth
    client that never reads (of ``staller_kind``, default ``interface``)."""
    kind = staller_kind or interface
    stalled = _spawn(STALLER, kind, channel, str(ROOT)) if staller else None
    counters = [_spawn(COUNTER, interface, channel, str(burst)) for _ in range(4)]
    bus = can.Bus(interface=interface, channel=channel)
    try:
        t0 = time.perf_counter()
        for i in range(burst):
            bus.send(can.Message(arbitration_id=0x18FF0000 | (i & 0xFF), data=bytes(8)))
        send_s = time.perf_counter() - t0
        results = []
        for c in counters:
            assert c.stdout is not None
            seen, dt = c.stdout.readline().split()
            results.append((int(seen), float(dt)))
        rates = [n / dt if dt > 0 else 0.0 for n, dt in results]
        return {
            "send_fps": burst / send_s,
            "receive_fps_min": min(rates),
            "receive_fps_mean": statistics.mean(rates),
            "lost": sum(burst - n for n, _ in results),
        }
    finally:
        bus.shutdown()
        for c in counters:
            _stop(c)
        if stalled is not None:
            _stop(stalled)


@contextmanager
def broker() -> Iterator[tuple[str, str]]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.sock"
        with BrokerProcess(path):
            yield "loaderbus", str(path)


@contextmanager
def broker_without_ring() -> Iterator[tuple[str, str]]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.sock"
        with BrokerProcess(path, options=["--no-ring"]):
            yield "loaderbus", str(path)


@contextmanager
def hub() -> Iterator[tuple[str, str]]:
    with Hub("127.0.0.1", free_port()) as h:
        yield "remote", h.channel


def zmq_round_trip(pings: int) -> dict[str, float] | None:
    """A ZeroMQ XSUB/XPUB proxy over ipc://, two extra subscribers: raw pyzmq frames."""
    try:
        import zmq
    except ImportError:
        return None
    code = r"""
import sys, zmq
ctx = zmq.Context(); xs = ctx.socket(zmq.XSUB); xp = ctx.socket(zmq.XPUB)
xs.bind(sys.argv[1]); xp.bind(sys.argv[2]); print("ready", flush=True)
zmq.proxy(xs, xp)
"""
    echo = r"""
import sys, time, zmq
ctx = zmq.Context(); pub = ctx.socket(zmq.PUB); sub = ctx.socket(zmq.SUB)
pub.connect(sys.argv[1]); sub.connect(sys.argv[2]); sub.setsockopt(zmq.SUBSCRIBE, b"p")
time.sleep(0.3); print("ready", flush=True)
while True:
    m = sub.recv()
    if m == b"pstop":
        break
    pub.send(b"e" + m[1:])
"""
    with tempfile.TemporaryDirectory() as tmp:
        a, b = f"ipc://{tmp}/in", f"ipc://{tmp}/out"
        proxy = _spawn(code, a, b)
        peer = _spawn(echo, a, b)
        import zmq

        ctx = zmq.Context()
        pub, sub = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
        pub.connect(a)
        sub.connect(b)
        sub.setsockopt(zmq.SUBSCRIBE, b"e")
        time.sleep(0.5)
        rtt = []
        for _ in range(pings):
            t0 = time.perf_counter_ns()
            pub.send(b"p" + bytes(16))
            sub.recv()
            rtt.append((time.perf_counter_ns() - t0) / 1000.0)
        pub.send(b"pstop")
        ctx.destroy(linger=0)
        _stop(peer)
        _stop(proxy)
    rtt.sort()
    return {"rtt_p50_us": rtt[len(rtt) // 2], "rtt_p99_us": rtt[int(0.99 * len(rtt))]}


def measure(name: str, open_: Callable[[], Any], pings: int, burst: int) -> dict[str, Any]:
    with open_() as (interface, channel):
        out: dict[str, Any] = {"transport": name}
        out.update(round_trip(interface, channel, pings))
        asleep = round_trip(interface, channel, min(pings, 500), gap_s=ASLEEP_GAP_S)
        out.update({f"asleep_{k}": v for k, v in asleep.items()})
        out.update({f"fanout_{k}": v for k, v in fan_out(interface, channel, burst, False).items()})
        out.update({f"stalled_{k}": v for k, v in fan_out(interface, channel, burst, True).items()})
        if interface == "loaderbus":
            socket_stall = fan_out(interface, channel, burst, True, "loaderbus-socket")
            out.update({f"socket_stalled_{k}": v for k, v in socket_stall.items()})
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pings", type=int, default=2000)
    p.add_argument("--burst", type=int, default=50_000)
    p.add_argument(
        "--placement",
        action="store_true",
        help="also measure the broker's round trip with the sender, the echo and the "
        "broker pinned to each placement over two CPUs",
    )
    add_json_argument(p)
    args = p.parse_args(argv)
    rows = [
        measure("loaderbus broker (-i loaderbus)", broker, args.pings, args.burst),
        measure("loaderbus broker, --no-ring", broker_without_ring, args.pings, args.burst),
        measure("python-can-remote hub (-i remote)", hub, args.pings, args.burst),
    ]
    z = zmq_round_trip(args.pings)
    spread = args.placement and len(os.sched_getaffinity(0)) > 1
    pinned = [*placements(args.pings, True), *placements(args.pings, False)] if spread else []
    pairs = (
        [{"cpus": c, **pair_round_trip(args.pings, c)} for c in (None, (0, 0), (0, 1))]
        if spread
        else []
    )
    print(f"load average at the start: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
    head = (
        f"{'transport':36} {'rtt p50':>8} {'p99':>7} {'fan-out f/s':>12} {'lost':>6} "
        f"{'w/ stalled f/s':>15} {'lost':>6}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['transport']:36} {r['rtt_p50_us']:8.0f} {r['rtt_p99_us']:7.0f} "
            f"{r['fanout_receive_fps_min']:12.0f} {r['fanout_lost']:6d} "
            f"{r['stalled_receive_fps_min']:15.0f} {r['stalled_lost']:6d}"
        )
        print(
            f"{'  ... the echo asleep (1 ms pause)':36} {r['asleep_rtt_p50_us']:8.0f} "
            f"{r['asleep_rtt_p99_us']:7.0f}"
        )
        if "socket_stalled_receive_fps_min" in r:
            print(
                f"{'  ... the 5th on the socket':36} {'':8} {'':7} {'':12} {'':6} "
                f"{r['socket_stalled_receive_fps_min']:15.0f} {r['socket_stalled_lost']:6d}"
            )
    if z is not None:
        name = "zmq XSUB/XPUB proxy (raw, reference)"
        print(f"{name:36} {z['rtt_p50_us']:8.0f} {z['rtt_p99_us']:7.0f}")
    print("(round trip in µs; fan-out: the slowest of four receiving processes, frames/s)")
    if pinned:
        print("\nthe round trip pinned (CPU of the sender, the echo, the broker):")
        for r in pinned:
            how = "ring     " if r["ring"] else "no ring  "
            print(
                f"  {how}{r['sender']} {r['echo']} {r['broker']}  {r['cross_cpu_wakeups']} of "
                f"{r['wakeups']} wake-ups across CPUs: p50 {r['rtt_p50_us']:.0f} µs, "
                f"p99 {r['rtt_p99_us']:.0f} µs"
            )
    if pairs:
        print("a raw socket pair, no broker and no python-can (sender, echo CPUs):")
        for r in pairs:
            where = "unpinned" if r["cpus"] is None else "{} {}".format(*r["cpus"])
            print(f"  {where:8}  p50 {r['rtt_p50_us']:.0f} µs, p99 {r['rtt_p99_us']:.0f} µs")
    default = rows[0]
    lost = default["fanout_lost"] + default["stalled_lost"]
    budgets = [
        Budget("T1", "bus round trip through python-can's API, p50", default["rtt_p50_us"],
               100, "us", "lower", f"p99 {default['rtt_p99_us']:.0f} us"),
        Budget("T2", "fan-out to four receiving processes, the slowest",
               default["fanout_receive_fps_min"], 50_000, "frames/s", "higher",
               f"{default['fanout_lost']} lost"),
        Budget("T3", "the same beside a fifth client that never reads",
               default["stalled_receive_fps_min"], 50_000, "frames/s", "higher",
               f"{default['stalled_lost']} lost"),
        Budget("T4", "frames lost in both fan-outs", lost, 0, "frames", "lower"),
    ]  # fmt: skip
    report(
        "transports",
        budgets,
        {"rows": rows, "zmq": z, "placements": pinned, "pairs": pairs},
        args.json,
    )
    out = ROOT / "runs" / "bench"
    out.mkdir(parents=True, exist_ok=True)
    (out / "transports.json").write_text(
        json.dumps(
            {
                "rows": rows,
                "zmq": z,
                "placements": pinned,
                "pairs": pairs,
                "host": socket.gethostname(),
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
