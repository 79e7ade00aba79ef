"""Stalls of the rig's own processes (plant node, CAN hub), reported and read back.

On a shared VM a rig process can lose the CPU for 100 ms and more (docs/hil.md). When the
plant node or the hub stalls that long, the sensor frames stop and the daemon's sensor
timeout is the right answer, not a fault of the daemon. Each rig process reports such a
stall as one stderr line (its log in the rig's folder); the HIL tests read them back to
tell a stalled rig from a failing daemon.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path

_LINE = re.compile(r"^(?P<who>[\w -]+): stalled (?P<ms>\d+) ms until t_mono=(?P<t>[\d.]+)$")


@dataclass(frozen=True)
class Stall:
    who: str
    ms: float
    end_mono: float  # time.monotonic() when the process ran again


def report_stall(who: str, seconds: float, end_mono: float) -> None:
    """One stderr line per stall, in the form :func:`read_stalls` parses."""
    print(f"{who}: stalled {seconds * 1e3:.0f} ms until t_mono={end_mono:.6f}",
          file=sys.stderr, flush=True)  # fmt: skip


def read_stalls(logs: list[Path], since_mono: float = 0.0, min_ms: float = 0.0) -> list[Stall]:
    """The stalls reported in ``logs`` that ended after ``since_mono`` and lasted ≥ ``min_ms``."""
    out: list[Stall] = []
    for path in logs:
        if not path.exists():
            continue
        for line in path.read_text(errors="replace").splitlines():
            m = _LINE.match(line.strip())
            if m is None:
                continue
            stall = Stall(m["who"], float(m["ms"]), float(m["t"]))
            if stall.end_mono >= since_mono and stall.ms >= min_ms:
                out.append(stall)
    return sorted(out, key=lambda s: s.end_mono)


#: A HIL run that misses its bounds does not count as a miss when the host starved the VM:
#: the host stole more than this share of all the VM's CPU time over the run (``/proc/stat``,
#: fincontroller/bench/host.py; idle time is in the denominator, as in ``vmstat``) ...
STEAL_VOID_FRACTION = 0.10
#: ... and a 1 s sleep-loop probe just before the run (``hil.jitter.measure``, before the rig
#: starts, so the code under test cannot move it) woke up later than this at its p99. A calm
#: host gives 0.07–0.15 ms; the bad phase of 2026-12-19 gave 0.9–2.1 ms, with per-second
#: samples of 22–29 % steal in one rig run, and 820–1290 daemon overruns in 4–6.5 s (docs/hil.md).
PROBE_VOID_P99_MS = 0.5


@dataclass(frozen=True)
class RigRun:
    """One HIL run as the step test judges it."""

    within_bounds: bool
    host_steal: float | None  # share of the CPU time the host stole over the run, 0…1
    probe_p99_ms: float | None  # sleep lateness p99 of the probe before the run


@dataclass(frozen=True)
class RunVerdict:
    """Outcome of a series of HIL runs: ``passed``, ``voided`` (every run missed on a starved
    host, see :func:`judge_runs`) or neither (a miss on a host that gave the CPU)."""

    passed: bool
    voided: bool
    reason: str


def starved(run: RigRun) -> bool:
    """The host starved the VM during ``run``: both signs, each above its limit."""
    return (
        run.host_steal is not None
        and run.host_steal > STEAL_VOID_FRACTION
        and run.probe_p99_ms is not None
        and run.probe_p99_ms > PROBE_VOID_P99_MS
    )


def judge_runs(runs: list[RigRun]) -> RunVerdict:
    """One run within bounds passes (even on a starved host). Without one, the series is
    voided only if every run was :func:`starved`; a single miss on a host that gave the CPU
    (or whose figures are unknown) fails it."""
    if any(r.within_bounds for r in runs):
        return RunVerdict(True, False, "a run within bounds")
    if runs and all(starved(r) for r in runs):
        figures = ", ".join(
            f"{100 * (r.host_steal or 0.0):.0f} % steal, probe p99 {r.probe_p99_ms:.2f} ms"
            for r in runs
        )
        return RunVerdict(
            False,
            True,
            f"every run missed on a starved host ({figures}; limits "
            f"{100 * STEAL_VOID_FRACTION:.0f} % and {PROBE_VOID_P99_MS} ms): no real-time floor",
        )
    if not runs:
        return RunVerdict(False, False, "no run")
    return RunVerdict(False, False, "a run missed on a host that was not starved")
