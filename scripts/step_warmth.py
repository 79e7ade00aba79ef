"""What goes cold between fin steps: ``law.step`` (MPC, DAQP) timed on one sample, 800 calls
per row, with a gap before each call (docs/benchmarks.md, "Back to back is not how the
service runs the step"). Run: ``taskset -c 1 python scripts/step_warmth.py``.

Rows: ``spin`` busy-waits the gap on the clock (a tiny footprint of our own), ``sleep``
sleeps it, ``evict`` reads 64 MiB before each call instead (our own eviction of every cache
level, whatever the host does). If ``spin`` grows with the gap towards ``evict``, something
outside this process evicts the step's code and data from the caches in that time.
"""

from __future__ import annotations

import time

import numpy as np

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.controller_config import load_controller_config

PERF = time.perf_counter_ns
CALLS = 800


def main() -> None:
    law = build_eso_mpc(load_controller_config(overrides=["mpc.solver.backend=daqp"]))
    law.reset(0.0, 0.0)
    big = np.random.default_rng(0).random(8 << 20)  # 64 MiB: twice this VM's L3
    rows = [("spin", 0), ("spin", 1000), ("spin", 5000), ("sleep", 1000), ("sleep", 5000)]
    for how, gap_us in [*rows, ("evict", 0)]:
        out = np.empty(CALLS)
        for k in range(CALLS):
            if how == "spin":
                end = PERF() + gap_us * 1000
                while PERF() < end:
                    pass
            elif how == "sleep":
                time.sleep(gap_us * 1e-6)
            else:
                big.sum()
            t0 = PERF()
            law.step(0.0, 0.0, 0.0)
            out[k] = (PERF() - t0) / 1e3
        p50, p90 = np.percentile(out, 50), np.percentile(out, 90)
        gap = f"{gap_us / 1000:g} ms" if how != "evict" else "64 MiB read"
        print(f"{how:5s} {gap:10s} law.step p50 {p50:6.1f} µs  p90 {p90:6.1f} µs", flush=True)


if __name__ == "__main__":
    main()
