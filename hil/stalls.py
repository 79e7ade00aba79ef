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


#: A HIL run during which the host stole more than this share of the VM's CPU time
#: (``/proc/stat``, fincontroller/bench/host.py) does not count as a miss: on 2026-12-19 a
#: phase of 22–29 % steal starved the daemon (820–1290 overruns in a 5 s run, docs/hil.md),
#: whatever the code. A calm host steals well under 1 %.
STEAL_VOID_FRACTION = 0.10


@dataclass(frozen=True)
class RunVerdict:
    """Outcome of a series of HIL runs: ``passed``, ``voided`` (every miss came with host steal
    above :data:`STEAL_VOID_FRACTION`) or neither (a miss on a host that gave the CPU)."""

    passed: bool
    voided: bool
    reason: str


def judge_runs(runs: list[tuple[bool, float | None]]) -> RunVerdict:
    """``runs``: (within bounds, host steal fraction or None) per run, in order.

    One run within bounds passes (a run may pass even on a starved host). Without one, the
    series is voided only if every run stole more than :data:`STEAL_VOID_FRACTION`; a single
    miss with the CPU given (or steal unknown) fails it.
    """
    if any(ok for ok, _ in runs):
        return RunVerdict(True, False, "a run within bounds")
    steals = [s for _, s in runs]
    if runs and all(s is not None and s > STEAL_VOID_FRACTION for s in steals):
        shares = ", ".join(f"{100 * s:.0f} %" for s in steals if s is not None)
        return RunVerdict(
            False,
            True,
            f"every run missed with the host stealing > {100 * STEAL_VOID_FRACTION:.0f} % of "
            f"the CPU time ({shares}): the host gave no real-time floor",
        )
    return RunVerdict(False, False, "a run missed with the CPU given to the VM")
