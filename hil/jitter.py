"""Measure this machine's wake-up lateness for a 1 kHz absolute-deadline loop.

    python -m hil.jitter [--seconds S] [--fifo PRIORITY]

Prints the lateness distribution (ms) of ``time.sleep`` to each 1 ms deadline — the floor
under any real-time figure of the HIL rig on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def measure(seconds: float) -> dict[str, float]:
    n = int(seconds * 1000)
    lat = np.empty(n)
    t0 = time.monotonic()
    for k in range(n):
        deadline = t0 + (k + 1) * 0.001
        d = deadline - time.monotonic()
        if d > 0:
            time.sleep(d)
        lat[k] = (time.monotonic() - deadline) * 1e3
    out = {f"p{p}": round(float(np.percentile(lat, p)), 3) for p in (50, 99, 99.9)}
    out["max"] = round(float(lat.max()), 3)
    for th in (1, 3, 10, 50):
        out[f"late_over_{th}ms_pct"] = round(100.0 * float((lat > th).mean()), 3)
    return out


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m hil.jitter", description=__doc__)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority to try")
    args = p.parse_args()
    if args.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
        except PermissionError:
            print("SCHED_FIFO not permitted; measuring under SCHED_OTHER")
    print(json.dumps(measure(args.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
