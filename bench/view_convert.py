"""How long `loaderbus view` takes for a 10-minute log: prints seconds per stage.

The log is the synthetic V-cycle of tests/test_viz_derive.py repeated to 10 minutes of
simulated time (about 30 000 ticks, 400 000 frames), written with the project's MCAP writer.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_viz_derive import Log, Series, synthetic_log, write_synthetic_mcap

from bus.mcaplog.reader import load_log
from bus.viz import rerun_log

MINUTES = 10.0


def long_log(minutes: float) -> Log:
    one = synthetic_log()
    period = float(one.messages["VEHICLE_POSE"].t_s[-1]) + 0.02
    reps = int(np.ceil(minutes * 60.0 / period))
    msgs = {}
    for name, s in one.messages.items():
        t = np.concatenate([s.t_s + i * period for i in range(reps)])
        msgs[name] = Series(np.round(t, 9), {k: np.tile(v, reps) for k, v in s.signals.items()})
    return Log(one.dbc_text, one.config, msgs)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        mcap, rrd = Path(tmp) / "long.mcap", Path(tmp) / "long.rrd"
        t0 = time.perf_counter()
        write_synthetic_mcap(mcap, long_log(MINUTES))
        t1 = time.perf_counter()
        decoded = load_log(mcap)
        t2 = time.perf_counter()
        counts = rerun_log.write_rrd(decoded, rrd)
        t3 = time.perf_counter()
        frames = sum(s.t_s.size for s in decoded.messages.values())
        print(f"view_convert: {MINUTES:g} min log, {frames} frames, {len(counts)} entities")
        print(f"  write mcap (setup)  {t1 - t0:6.2f} s")
        print(f"  load_log            {t2 - t1:6.2f} s")
        print(f"  write_rrd           {t3 - t2:6.2f} s  ({rrd.stat().st_size / 1e6:.1f} MB)")
        print(f"  view total          {t3 - t1:6.2f} s")


if __name__ == "__main__":
    main()
