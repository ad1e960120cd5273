"""A study's pool worker: ``python -m loaderbus.study.worker``.

Reads one task per line on stdin (JSON, :mod:`loaderbus.study.runner`), runs it and
writes its result as one JSON line on stdout, until stdin closes. Anything else the
session prints goes to stderr, so stdout carries only results. Started by
:class:`loaderbus.study.executors.PoolExecutor`; dies with it (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import json
import os
import sys

from bus import lifecycle
from loaderbus.study import runner


def main() -> int:
    lifecycle.die_with_parent()
    results = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints go to stderr
    for line in sys.stdin.buffer:
        if not line.strip():
            continue
        result = runner.run_task(json.loads(line))
        results.write(json.dumps(result, separators=(",", ":")).encode("utf-8") + b"\n")
        results.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
