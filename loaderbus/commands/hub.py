"""``loaderbus hub``: run the bus in the foreground (the broker, or a python-can-remote hub)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from bus.lifecycle import ChildProcess
from bus.priority import priority_argument
from bus.transports.broker import DEFAULT_NAME, BrokerProcess, socket_path
from bus.transports.gateway import MIN_TOKEN, GatewayProcess, parse_address, read_token
from bus.transports.hub import DEFAULT_PORT, Hub, HubError
from dbc.errors import BadInput
from loaderbus.command import OneLineParser, run_command, stop_on_signals

log = logging.getLogger(__name__)

#: One line for ``loaderbus --help``.
HELP = "run the bus (the loaderbus broker, or --remote a python-can-remote hub)"

#: The command's ``--help`` text.
DESCRIPTION = (
    "Run the bus that ECUs and tools on this machine connect to. By default the loaderbus "
    "broker on a Unix socket only you can reach (`-i loaderbus -c NAME`, the default "
    "interface); with --remote a python-can-remote hub on a TCP port (`-i remote -c "
    "ws://127.0.0.1:PORT/`), hardened: no files served, frames checked, sizes and "
    "connections bounded. Stops on SIGTERM or Ctrl-C; its log goes to stderr."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--name",
        "-c",
        "--channel",
        dest="name",
        default=DEFAULT_NAME,
        help=f"the bus: a name in your runtime directory or a socket path, what the "
        f"clients give as -c (default: {DEFAULT_NAME})",
    )
    net = parser.add_argument_group(
        "the network (opt-in)",
        "The broker listens on a Unix socket only you can reach. To let other machines "
        "on the bus, --listen with TLS and a shared token (all three or nothing); they "
        'connect with `-i loaderbus -c tls://HOST:PORT` and CAN_CONFIG=\'{"token_file": '
        '"...", "ca_file": "..."}\'.',
    )
    net.add_argument("--listen", metavar="HOST:PORT", help="also accept TLS clients here")
    net.add_argument("--tls-cert", type=Path, metavar="PEM", help="server certificate")
    net.add_argument("--tls-key", type=Path, metavar="PEM", help="its private key")
    net.add_argument(
        "--token-file",
        type=Path,
        metavar="FILE",
        help=f"the shared secret (at least {MIN_TOKEN} bytes) clients must present",
    )
    parser.add_argument(
        "--rt-priority",
        type=priority_argument,
        default=0,
        metavar="N",
        help="run the broker under SCHED_FIFO at priority N (1-99), beside ECUs started "
        "with the same flag, so that frames keep their timing while other processes load "
        "the cores; needs root or CAP_SYS_NICE (the broker only, not --remote)",
    )
    parser.add_argument(
        "--scheduling",
        choices=("batch", "normal"),
        default="batch",
        help="the broker's scheduling policy: batch (default, SCHED_BATCH: a woken broker "
        "does not preempt the sender, so bursts are forwarded in one read) or normal; "
        "--rt-priority overrides both",
    )
    parser.add_argument(
        "--no-ring",
        action="store_true",
        help="keep every client on the broker's socket: no shared ring of frames in "
        "memory (by default local clients share one, and a round trip skips the broker; "
        "docs/transports.md)",
    )
    remote = parser.add_argument_group("python-can-remote hub (--remote)")
    remote.add_argument(
        "--remote",
        action="store_true",
        help="run a python-can-remote hub instead (implied by --host or --port)",
    )
    remote.add_argument(
        "--host",
        default=None,
        help="address to listen on (default: 127.0.0.1; other addresses expose the bus "
        "to the network)",
    )
    remote.add_argument(
        "--port", type=int, default=None, help=f"TCP port (default: {DEFAULT_PORT})"
    )


def run(args: argparse.Namespace) -> int:
    """Start the bus, wait for SIGTERM/SIGINT or its death; exit code."""
    server: ChildProcess
    if args.remote or args.host is not None or args.port is not None:
        if args.rt_priority:
            raise BadInput("--rt-priority is for the loaderbus broker, not a --remote hub")
        if args.no_ring:
            raise BadInput("--no-ring is for the loaderbus broker, not a --remote hub")
        hub = Hub(args.host or "127.0.0.1", args.port or DEFAULT_PORT, stderr=sys.stderr.fileno())
        server, where = hub, f"{hub.channel} (-i remote -c {hub.channel})"
    else:
        try:
            path = socket_path(args.name)
        except ValueError as exc:
            raise BadInput(f"--name: {exc}") from exc
        rt = ["--rt-priority", str(args.rt_priority)] if args.rt_priority else []
        policy = ["--scheduling", args.scheduling, *(["--no-ring"] if args.no_ring else [])]
        server = BrokerProcess(path, output=sys.stderr.fileno(), options=["-v", *rt, *policy])
        where = f"{path} (-i loaderbus -c {args.name})"
    gateway = _gateway(args, server)
    with stop_on_signals() as stop:
        try:
            server.start()
            if gateway is not None:
                gateway.start()
                where += f" and TLS clients on {args.listen} (-c tls://{args.listen})"
            print(f"loaderbus hub: listening on {where}, pid {server.pid}", file=sys.stderr)
            sys.stderr.flush()
            while not stop.is_set():
                code = server.wait(0.2)
                if code is not None:
                    raise HubError(f"the {server.name} exited on its own (code {code})")
            log.info("signal %s: stopping the %s", stop.signum, server.name)
            return 0  # a stop asked for is a clean stop
        finally:
            if gateway is not None:
                gateway.stop()
            server.stop()


def _gateway(args: argparse.Namespace, server: ChildProcess) -> GatewayProcess | None:
    """The TLS gateway when --listen asks for one (TLS and a token, or nothing)."""
    given = [args.listen, args.tls_cert, args.tls_key, args.token_file]
    if not any(given):
        return None
    if not all(given):
        raise BadInput("--listen needs --tls-cert, --tls-key and --token-file (all four)")
    if not isinstance(server, BrokerProcess):
        raise BadInput("--listen serves the loaderbus broker, not a --remote hub")
    read_token(args.token_file)  # refuse a short or missing token before anything starts
    parse_address(args.listen)
    return GatewayProcess(
        args.listen, server.path, args.tls_cert, args.tls_key, args.token_file,
        output=sys.stderr.fileno(),
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="loaderbus hub", description=DESCRIPTION)
    add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    return run_command("loaderbus hub", run, build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
