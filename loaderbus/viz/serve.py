"""Serve a Rerun recording to the web viewer, bound where it says it is.

The viewer binary shipped with rerun-sdk hosts both the gRPC server and the web viewer
(``rerun --serve-web``); it is started as a child that dies with us, bound to
``127.0.0.1`` unless another address is asked for, and the addresses printed are the ones
the server itself reports once it listens (so ``--port 0`` works, and nothing printed
can differ from what is bound). The Python SDK's ``serve_grpc`` cannot be given a bind
address (it listens on every interface), which is why it is not used here.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from bus.lifecycle import ChildProcess
from loaderbus.viz.rerun_log import viewer_binary

#: Where a server listens unless asked otherwise.
DEFAULT_BIND = "127.0.0.1"
#: Rerun's own defaults for the gRPC server and the web viewer's HTTP port.
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090

_GRPC = re.compile(r"Listening for gRPC connections on (\S+?)\.?\s")
_WEB = re.compile(r"Hosting a web-viewer at (\S+) - connect at (\S+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@dataclass(frozen=True)
class Served:
    """What the running server reported: ``grpc`` is ``HOST:PORT``, ``web`` the viewer's
    page and ``open`` the page with the recording to open."""

    grpc: str
    web: str
    open: str


class WebViewer(ChildProcess):
    """``rerun --serve-web`` on one recording, as a child process."""

    name = "rerun web viewer"

    def __init__(
        self,
        rrd: str | Path,
        *,
        bind: str = DEFAULT_BIND,
        grpc_port: int = DEFAULT_GRPC_PORT,
        web_port: int = DEFAULT_WEB_PORT,
        start_timeout: float = 30.0,
    ) -> None:
        argv = [
            str(viewer_binary()),
            "--serve-web",
            "--bind",
            bind,
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
            str(rrd),
        ]
        env = dict(os.environ, RUST_LOG="info", RERUN_ANALYTICS="0", NO_COLOR="1")
        super().__init__(
            argv, ready=self._reported, start_timeout=start_timeout, env=env, foreign=True
        )
        self.served: Served | None = None

    def _reported(self) -> bool:
        text = _ANSI.sub("", self.output_tail(200))
        grpc, web = _GRPC.search(text), _WEB.search(text)
        if grpc is None or web is None:
            return False
        self.served = Served(grpc=grpc.group(1), web=web.group(1), open=web.group(2))
        return True


def serve(
    rrd: str | Path,
    *,
    bind: str = DEFAULT_BIND,
    grpc_port: int = DEFAULT_GRPC_PORT,
    web_port: int = DEFAULT_WEB_PORT,
) -> WebViewer:
    """Start serving ``rrd``; returns the running child, its addresses in ``.served``.

    Stop it with :meth:`WebViewer.stop` (it also ends when this process does).
    """
    if not Path(rrd).is_file():
        raise FileNotFoundError(f"{rrd}: no such recording")
    viewer = WebViewer(rrd, bind=bind, grpc_port=grpc_port, web_port=web_port)
    viewer.start()
    return viewer
