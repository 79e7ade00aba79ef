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
