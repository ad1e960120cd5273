"""Bus self-test: two processes exchange every DBC message through the codec.

The *main* side (``loaderbus selftest``) starts a hub when the bus is the default remote
one and none runs, then starts the *echo* side as a second process
(``python -m loaderbus.selftest --echo``; for the one-process ``virtual`` interface, a thread).
The two talk only through the bus, in the lock-step vocabulary of the DBC::

    handshake   main: SIM_TICK(0) every 0.1 s       echo: SIM_TICK_ACK(0)
    round k     main: every message but SIM_TICK,   echo: checks what it got, then
    (k=1..R)          then SIM_TICK(k)                    every message but SIM_TICK_ACK,
                                                          then SIM_TICK_ACK(k)
                main: checks what it got
    ping k      main: SIM_TICK(k)                   echo: SIM_TICK_ACK(k)
    (k>R)       round trip = send -> ACK received

The values of round k are a pure function of the DBC, the message and k
(:func:`round_values`): round 1 puts every signal at its minimum, round 2 at its
maximum, later rounds at seeded pseudo-random in-range raw values, so each side knows
what the other must have sent and checks it exactly. Both sides also require zero CRC,
counter, length and range faults in their parser. The echo exits when its stdin closes
(the main side's end, or its death), on SIGTERM/SIGINT, or after ``--idle-timeout``
seconds without a frame; it prints its parser statistics as one JSON line.

Parser time is the tick's simulated time (``k x T``), never the wall clock; only the
round-trip measurement reads a clock.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO, Any

import can
import numpy as np

from bus.codec import Packer, Parser, Value, message_codecs
from bus.lifecycle import child_env, die_with_parent
from bus.transports import (
    BusError,
    BusSpec,
    Server,
    add_bus_arguments,
    close_bus,
    open_bus,
    spec_from_args,
    start_server,
)
from dbc import contract
from dbc.errors import RunError
from loaderbus.command import OneLineParser, stop_on_signals

log = logging.getLogger(__name__)

#: The tick number signal of SIM_TICK and SIM_TICK_ACK.
TICK = "TickNumber"
#: The simulated time signal of SIM_TICK.
SIM_TIME = "SimTime"
#: Parser faults that fail the self-test.
FAULT_KINDS = ("bad_length", "bad_crc", "bad_counter", "out_of_range")

DEFAULT_ROUNDS = 3
DEFAULT_PINGS = 1000
DEFAULT_TIMEOUT_S = 10.0


class SelftestError(RunError, RuntimeError):
    """The self-test failed; the message says where."""


# --- what each round carries ---------------------------------------------------------------


def round_values(name: str, k: int, db: Any = None) -> dict[str, Value]:
    """The data-signal values of message ``name`` in round ``k`` (k >= 1), as decoded.

    Round 1: every raw value at its minimum; round 2: at its maximum; later: seeded
    pseudo-random in [min, max]. Values are the codec's own decoding of those raw values
    (VAL names for enums), so a correct pack/unpack returns them exactly.
    """
    codec = message_codecs(db or contract.load_database())[name]
    rng = random.Random(f"{name}:{k}")
    out: dict[str, Value] = {}
    for sc in codec.signals:
        if k == 1:
            raw = sc.raw_lo
        elif k == 2:
            raw = sc.raw_hi
        else:
            raw = rng.randint(sc.raw_lo, sc.raw_hi)
        out[sc.name] = sc.to_phys(raw)
    return out


def batch_names(exclude: str, db: Any = None) -> list[str]:
    """Every DBC message but ``exclude`` (the sender's own terminator), in DBC order."""
    return [m.name for m in (db or contract.load_database()).messages if m.name != exclude]


def check_batch(
    got: Mapping[str, Mapping[str, Value]], names: list[str], k: int, db: Any = None
) -> list[str]:
    """Differences between the received round-``k`` messages and what was sent."""
    problems = []
    for name in names:
        if name not in got:
            problems.append(f"round {k}: {name} not received")
            continue
        want = round_values(name, k, db)
        for sig, value in want.items():
            if got[name].get(sig) != value:
                problems.append(f"round {k}: {name}.{sig} = {got[name].get(sig)!r}, sent {value!r}")
    for name in set(got) - set(names):
        problems.append(f"round {k}: unexpected {name}")
    return problems


def parser_faults(parser: Parser) -> dict[str, int]:
    """Fault counts (only kinds that occurred)."""
    total = parser.stats.total
    return {k: total[k] for k in (*FAULT_KINDS, "unknown_id") if total[k]}


# --- the echo side ---------------------------------------------------------------------------


def run_echo(
    bus: can.BusABC,
    rounds: int,
    stop: threading.Event,
    idle_timeout: float = 30.0,
) -> dict[str, Any]:
    """Answer the main side until ``stop`` is set or nothing arrives for ``idle_timeout`` s.

    Returns ``{"ok": bool, "problems": [...], "faults": {...}, "acks": n}``. Stops early
    (ok False) when a round's check fails; then it does not acknowledge that round.
    """
    db = contract.load_database()
    packer, parser = Packer(db), Parser(db)
    tick_ns = round(contract.tick_period_s(db) * 1e9)
    ack_batch = batch_names(contract.SIM_TICK_ACK, db)
    expect = batch_names(contract.SIM_TICK, db)
    tick_codec = message_codecs(db)[contract.SIM_TICK]
    time_tolerance = tick_codec.signals[tick_codec.index[SIM_TIME]].resolution() / 2 + 1e-9
    got: dict[str, dict[str, Value]] = {}
    problems: list[str] = []
    acks = 0
    t_ns = 0
    last = time.monotonic()
    while not stop.is_set():
        msg = bus.recv(0.1)
        if msg is None:
            if time.monotonic() - last > idle_timeout:
                problems.append(f"echo: nothing received for {idle_timeout:g} s")
                break
            continue
        last = time.monotonic()
        name = parser.update(t_ns, msg)
        if name is None:
            continue
        if name != contract.SIM_TICK:
            got[name] = dict(parser.values(name))
            continue
        k = int(parser.values(name)[TICK])
        t_ns = k * tick_ns
        if 1 <= k <= rounds:
            found = check_batch(got, expect, k, db)
            sim_time = float(parser.values(name)[SIM_TIME])
            if abs(sim_time - t_ns / 1e9) > time_tolerance:
                found.append(f"round {k}: SIM_TICK.SimTime {sim_time} for tick {k}")
            if found:
                problems += found
                break
            for n in ack_batch:
                bus.send(packer.pack(n, round_values(n, k, db)))
        got.clear()
        bus.send(packer.pack(contract.SIM_TICK_ACK, {TICK: k}))
        acks += 1
    faults = parser_faults(parser)
    if faults:
        problems.append(f"echo parser faults: {faults}")
    return {"ok": not problems, "problems": problems, "faults": faults, "acks": acks}


def _echo_main(args: argparse.Namespace) -> int:
    die_with_parent()
    with stop_on_signals() as stop:
        return _echo(args, stop)


def _echo(args: argparse.Namespace, stop: threading.Event) -> int:
    def watch_stdin() -> None:
        with contextlib.suppress(OSError, ValueError):
            sys.stdin.read()
        stop.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    try:
        bus = open_bus(spec_from_args(args))
    except (BusError, ValueError) as exc:
        print(json.dumps({"ok": False, "problems": [f"echo: {exc}"]}), flush=True)
        return 2
    try:
        result = run_echo(bus, args.rounds, stop, args.idle_timeout)
    finally:
        close_bus(bus)
    print(json.dumps(result), flush=True)
    return 0 if result["ok"] else 1


# --- the main side ---------------------------------------------------------------------------


@dataclass
class SelftestResult:
    """What the self-test did and measured."""

    bus: str
    rounds: int
    messages_sent: list[str]
    messages_received: list[str]
    rtt_us: np.ndarray = field(repr=False)
    hub_started: bool = False
    echo: dict[str, Any] = field(default_factory=dict)

    def percentiles(self) -> dict[str, float]:
        """Round-trip p50/p90/p99/max in µs."""
        r = self.rtt_us
        return {
            "p50": float(np.percentile(r, 50)),
            "p90": float(np.percentile(r, 90)),
            "p99": float(np.percentile(r, 99)),
            "max": float(r.max()),
        }


class _Echo:
    """The echo side: a child process, or a thread for the in-process virtual bus."""

    def __init__(self, spec: BusSpec, rounds: int, idle_timeout: float) -> None:
        self.spec = spec
        self.proc: subprocess.Popen[str] | None = None
        self.thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._result: dict[str, Any] = {}
        self._err: IO[str] | None = None
        self.rounds = rounds
        self.idle_timeout = idle_timeout

    def start(self) -> None:
        if self.spec.interface == "virtual":
            bus = open_bus(self.spec)

            def target() -> None:
                try:
                    self._result = run_echo(bus, self.rounds, self._stop, self.idle_timeout)
                finally:
                    close_bus(bus)

            self.thread = threading.Thread(target=target, name="selftest-echo", daemon=True)
            self.thread.start()
            return
        cmd = [sys.executable, "-m", "loaderbus.selftest", "--echo", "-i", self.spec.interface]
        if self.spec.channel is not None:
            cmd += ["-c", str(self.spec.channel)]
        if self.spec.bitrate is not None:
            cmd += ["-b", str(self.spec.bitrate)]
        cmd += ["--rounds", str(self.rounds), "--idle-timeout", str(self.idle_timeout)]
        env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
        if self.spec.kwargs:
            env["CAN_CONFIG"] = json.dumps({**self.spec.kwargs, "interface": self.spec.interface})
        self._err = tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
            env=child_env(env),  # it dies with us (bus.lifecycle)
            start_new_session=True,
        )

    def alive(self) -> bool:
        if self.proc is not None:
            return self.proc.poll() is None
        return self.thread is not None and self.thread.is_alive()

    def stop(self, grace: float = 5.0) -> dict[str, Any]:
        """End the echo side (stdin closed / event set) and return its result."""
        self._stop.set()
        if self.thread is not None:
            self.thread.join(grace)
            return self._result or {"ok": False, "problems": ["echo thread did not finish"]}
        proc = self.proc
        if proc is None:
            return {}
        out = ""
        try:
            out, _ = proc.communicate(timeout=grace)  # closes stdin: the echo's cue
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                out, _ = proc.communicate(timeout=grace)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
        except ValueError:  # already communicated
            proc.wait()
        lines = [ln for ln in (out or "").splitlines() if ln.startswith("{")]
        result: dict[str, Any] = json.loads(lines[-1]) if lines else {}
        result["exit_code"] = proc.returncode
        stderr = self.stderr()
        if stderr:
            result["stderr"] = stderr
        if self._err is not None:
            self._err.close()
            self._err = None
        return result

    def stderr(self) -> str:
        if self._err is None:
            return ""
        self._err.flush()
        self._err.seek(0)
        return self._err.read()[-4000:]


def run_selftest(
    spec: BusSpec,
    *,
    pings: int = DEFAULT_PINGS,
    rounds: int = DEFAULT_ROUNDS,
    timeout: float = DEFAULT_TIMEOUT_S,
    progress: Callable[[str], None] | None = None,
) -> SelftestResult:
    """Run the self-test on ``spec``; raises :class:`SelftestError` on any failure.

    Every child (hub, echo) is stopped before it returns or raises.
    """
    say = progress or (lambda _text: None)
    if rounds < 2:
        raise ValueError("rounds must be >= 2 (minimum and maximum of every signal)")
    db = contract.load_database()
    hub: Server | None = start_server(spec)
    if hub is not None:
        say(f"started a {hub.describe()}")
    echo = _Echo(spec, rounds, idle_timeout=max(3 * timeout, 5.0))
    bus: can.BusABC | None = None
    failure: str | None = None
    echo_result: dict[str, Any] = {}
    try:
        bus = open_bus(spec)
        echo.start()
        result = _drive(bus, echo, db, pings, rounds, timeout, say)
        result.hub_started = hub is not None
    except (BusError, SelftestError) as exc:
        failure = str(exc)
    finally:
        echo_result = echo.stop()
        close_bus(bus)
        if hub is not None:
            hub.stop()
    echo_problems = list(echo_result.get("problems", []))
    if echo_result.get("exit_code") not in (None, 0) and not echo_problems:
        echo_problems.append(f"echo exited with code {echo_result['exit_code']}")
    if failure is not None or echo_problems:
        parts = [p for p in [failure, *echo_problems] if p]
        detail = echo_result.get("stderr", "")
        if detail:
            parts.append("echo stderr:\n" + detail.strip())
        raise SelftestError("\n".join(parts))
    result.echo = echo_result
    return result


def _drive(
    bus: can.BusABC,
    echo: _Echo,
    db: Any,
    pings: int,
    rounds: int,
    timeout: float,
    say: Callable[[str], None],
) -> SelftestResult:
    driver = _Driver(bus, echo, db, timeout)
    driver.handshake()
    say("echo side connected")
    sent, expect = driver.exchange(rounds)
    say(f"{rounds} rounds: {len(sent) + 1} messages each way verified")
    rtt = driver.pings(pings, first=rounds + 1)
    faults = parser_faults(driver.parser)
    if faults:
        raise SelftestError(f"main parser faults: {faults}")
    return SelftestResult(
        bus=str(bus.channel_info),
        rounds=rounds,
        messages_sent=[*sent, contract.SIM_TICK],
        messages_received=[*expect, contract.SIM_TICK_ACK],
        rtt_us=rtt,
    )


class _Driver:
    """The main side of the self-test: SIM_TICK(k) out, the echo's batch and ACK(k) back."""

    def __init__(self, bus: can.BusABC, echo: _Echo, db: Any, timeout: float) -> None:
        self.bus, self.echo, self.db, self.timeout = bus, echo, db, timeout
        self.packer, self.parser = Packer(db), Parser(db)
        self.tick_s = contract.tick_period_s(db)
        self.tick_ns = round(self.tick_s * 1e9)
        self.t_ns = 0

    def tick_frame(self, k: int) -> can.Message:
        return self.packer.pack(contract.SIM_TICK, {TICK: k, SIM_TIME: k * self.tick_s})

    def wait_ack(self, k: int, deadline: float, got: dict[str, dict[str, Value]] | None) -> bool:
        """Feed frames to the parser until ACK(k) arrives (True) or ``deadline`` passes;
        other messages go into ``got``."""
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is None:
                if not self.echo.alive():
                    raise SelftestError("the echo side ended early")
                continue
            name = self.parser.update(self.t_ns, msg)
            if name == contract.SIM_TICK_ACK:
                if int(self.parser.values(name)[TICK]) == k:
                    return True
            elif name is not None and got is not None:
                got[name] = dict(self.parser.values(name))
        return False

    def handshake(self) -> None:
        """Repeat SIM_TICK(0) until the echo answers (it may still be starting)."""
        deadline = time.monotonic() + self.timeout
        while True:
            self.bus.send(self.tick_frame(0))
            if self.wait_ack(0, min(deadline, time.monotonic() + 0.1), None):
                return
            if time.monotonic() >= deadline:
                raise SelftestError(f"no answer from the echo side within {self.timeout:g} s")

    def exchange(self, rounds: int) -> tuple[list[str], list[str]]:
        """Every message both ways, ``rounds`` times, checked exactly."""
        sent = batch_names(contract.SIM_TICK, self.db)
        expect = batch_names(contract.SIM_TICK_ACK, self.db)
        for k in range(1, rounds + 1):
            self.t_ns = k * self.tick_ns
            for name in sent:
                self.bus.send(self.packer.pack(name, round_values(name, k, self.db)))
            self.bus.send(self.tick_frame(k))
            got: dict[str, dict[str, Value]] = {}
            if not self.wait_ack(k, time.monotonic() + self.timeout, got):
                raise SelftestError(f"round {k}: no SIM_TICK_ACK({k}) within {self.timeout:g} s")
            problems = check_batch(got, expect, k, self.db)
            if problems:
                raise SelftestError("\n".join(problems))
        return sent, expect

    def pings(self, n: int, first: int) -> np.ndarray:
        """Round trips SIM_TICK -> SIM_TICK_ACK, microseconds."""
        rtt = np.empty(n, dtype=np.float64)
        for i in range(n):
            k = first + i
            self.t_ns = k * self.tick_ns
            frame = self.tick_frame(k)
            t0 = time.perf_counter_ns()
            self.bus.send(frame)
            if not self.wait_ack(k, time.monotonic() + self.timeout, None):
                raise SelftestError(f"ping {i}: no SIM_TICK_ACK({k}) within {self.timeout:g} s")
            rtt[i] = (time.perf_counter_ns() - t0) / 1000.0
        return rtt


# --- command line (the echo entry point; `loaderbus selftest` is loaderbus.commands.selftest) ----


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="python -m loaderbus.selftest", description="Echo side of `loaderbus selftest`."
    )
    parser.add_argument("--echo", action="store_true", required=True, help="run the echo side")
    parser.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS)
    parser.add_argument(
        "--idle-timeout", type=float, default=30.0, help="exit after this many s without frames"
    )
    add_bus_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    return _echo_main(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
