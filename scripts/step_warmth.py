"""What goes cold between fin steps: ``law.step`` (MPC, DAQP) timed on one sample, 2 000
calls, with 1 ms of something else before each call (docs/benchmarks.md, "Back to back is
not how the service runs the step"). Run: ``taskset -c 1 python scripts/step_warmth.py``.
"""

from __future__ import annotations

import time

import numpy as np

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.controller_config import load_controller_config

PERF = time.perf_counter_ns


def _between(mode: str, big: list[int]) -> None:
    """1 ms of ``mode`` before the next call (nothing for ``hot``)."""
    if mode == "hot":
        return
    if mode == "sleep":  # the loop's clock: sleep to 150 µs before the deadline, then spin
        time.sleep(0.00085)
        end = PERF() + 150_000
    else:
        end = PERF() + 1_000_000
    a, one = np.zeros(20), np.ones(20)
    while PERF() < end:
        if mode == "python":
            sum(big)
        elif mode == "numpy":
            np.add(a, one, out=a)


def main() -> None:
    law = build_eso_mpc(load_controller_config(overrides=["mpc.solver.backend=daqp"]))
    law.reset(0.0, 0.0)
    big = list(range(20_000))
    for mode in ("hot", "spin", "sleep", "python", "numpy", "hot"):
        out = np.empty(2000)
        for k in range(out.size):
            _between(mode, big)
            t0 = PERF()
            law.step(0.0, 0.0, 0.0)
            out[k] = (PERF() - t0) / 1e3
        p50, p99 = np.percentile(out, 50), np.percentile(out, 99)
        print(f"{mode:7s} law.step p50 {p50:6.1f} µs  p99 {p99:6.1f} µs")


if __name__ == "__main__":
    main()
