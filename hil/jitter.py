"""Measure this machine's wake-up lateness for a 1 kHz absolute-deadline loop.

    python -m hil.jitter [--seconds S] [--fifo PRIORITY]

Prints the lateness distribution (ms) of ``time.sleep`` to each 1 ms deadline (deadlines a
stall has passed are skipped and counted), and the CPU time a busy loop loses in gaps longer
than 2 ms (the virtual CPU taken away by the host, or a higher-priority task; the loop rests
a fifth of each second so as to stay inside the kernel's real-time budget) — the floor under
any real-time figure of the HIL rig on this machine.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fincontroller.cliutil import fifo_priority
from hil.rtprio import raise_to_fifo


def measure(
    seconds: float,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, float]:
    """Lateness [ms] of each tick of a 1 kHz absolute-deadline loop that skips the deadlines a
    stall has passed and counts them (``missed_deadlines``; the daemon's loop skips them too,
    after one catch-up tick): a catch-up tick is not a late wake-up (before 2026-12-19 each
    one counted as late)."""
    n = int(seconds * 1000)
    lat = []
    missed = 0
    t0 = clock()
    k = 0  # deadlines passed so far (run or missed)
    while k < n:
        deadline = t0 + (k + 1) * 0.001
        d = deadline - clock()
        if d > 0:
            sleep(d)
        now = clock()
        lat.append((now - deadline) * 1e3)
        passed = int((now - t0) / 0.001)  # deadlines at or before now
        k += 1
        if passed > k:
            missed += min(passed, n) - k
            k = passed
    a = np.array(lat)
    out = {f"p{p}": round(float(np.percentile(a, p)), 3) for p in (50, 99, 99.9)}
    out["max"] = round(float(a.max()), 3)
    for th in (1, 3, 10, 50):
        out[f"late_over_{th}ms_pct"] = round(100.0 * float((a > th).mean()), 3)
    out["ticks"] = len(lat)
    out["missed_deadlines"] = missed
    return out


def busy_gaps(
    seconds: float,
    busy_s: float = 0.8,
    rest_s: float = 0.2,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, float]:
    """Gaps > 2 ms seen by a busy loop reading the monotonic clock, at the process's policy.

    The loop is busy ``busy_s`` of every ``busy_s + rest_s`` and sleeps the rest: at SCHED_FIFO
    a loop busy for a whole second would use up the CPU's real-time budget
    (``sched_rt_runtime_us``, 95 % here) and the kernel's RT throttling would take the CPU
    away for the rest of the period (measured: 5 gaps of ~52 ms in 5 s, 4.96 % lost) — a gap
    of the measurement, not of the machine. Only the busy windows are measured.
    """
    gaps = []
    measured = 0.0
    stop = clock() + seconds
    while True:
        t = clock()
        if t >= stop:
            break
        end = min(t + busy_s, stop)
        start = t
        while t < end:
            now = clock()
            if now - t > 0.002:
                gaps.append(now - t)
            t = now
        measured += t - start
        if t < stop:
            sleep(rest_s)
    g = np.array(gaps) * 1e3
    return {
        "busy_gaps_over_2ms": len(gaps),
        "busy_lost_pct": round(float(g.sum()) / (measured * 10.0), 2) if measured else 0.0,
        "busy_gap_max_ms": round(float(g.max()), 1) if len(g) else 0.0,
    }


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m hil.jitter", description=__doc__)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--fifo", type=fifo_priority, default=None, help="SCHED_FIFO priority to try")
    args = p.parse_args()
    raise_to_fifo(args.fifo, "hil.jitter")  # not permitted: said, measured under SCHED_OTHER
    sleep_loop = measure(args.seconds)
    print(json.dumps({**sleep_loop, **busy_gaps(min(args.seconds, 5.0)), **_rt_budget()}))
    return 0


def _rt_budget() -> dict[str, float]:
    """The kernel's real-time budget: SCHED_FIFO tasks get this share of each period."""
    try:
        runtime = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
        period = int(Path("/proc/sys/kernel/sched_rt_period_us").read_text())
    except (OSError, ValueError):
        return {}
    return {"rt_budget_pct": round(100.0 * runtime / period, 1) if runtime >= 0 else 100.0}


if __name__ == "__main__":
    raise SystemExit(main())
