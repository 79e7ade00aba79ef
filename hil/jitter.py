"""Measure this machine's wake-up lateness for a 1 kHz absolute-deadline loop.

    python -m hil.jitter [--seconds S] [--fifo PRIORITY]

Prints the lateness distribution (ms) of ``time.sleep`` to each 1 ms deadline, and the CPU
time a busy loop loses in gaps longer than 2 ms (the virtual CPU taken away by the host) —
the floor under any real-time figure of the HIL rig on this machine.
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


def busy_gaps(seconds: float) -> dict[str, float]:
    """Gaps > 2 ms seen by a busy loop reading the monotonic clock."""
    gaps = []
    t = time.monotonic()
    end = t + seconds
    while t < end:
        now = time.monotonic()
        if now - t > 0.002:
            gaps.append(now - t)
        t = now
    g = np.array(gaps) * 1e3
    return {
        "busy_gaps_over_2ms": len(gaps),
        "busy_lost_pct": round(float(g.sum()) / (seconds * 10.0), 2),
        "busy_gap_max_ms": round(float(g.max()), 1) if len(g) else 0.0,
    }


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
    print(json.dumps({**measure(args.seconds), **busy_gaps(min(args.seconds, 5.0))}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
