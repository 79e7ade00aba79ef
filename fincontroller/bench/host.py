"""What the host takes from this VM: CPU steal time from ``/proc/stat``.

A hypervisor that runs other guests on this VM's physical CPUs shows as *steal* time (the
eighth field of the ``cpu`` line, in USER_HZ ticks). The benches print it; the HIL step test
voids a rig run during which the host stole a large share of the CPUs (docs/hil.md).
"""

from __future__ import annotations

from dataclasses import dataclass

PROC_STAT = "/proc/stat"


@dataclass(frozen=True, slots=True)
class CpuTicks:
    """Cumulative ticks of all CPUs: ``total`` (every state) and ``steal``."""

    total: int
    steal: int


def read_cpu_ticks(path: str = PROC_STAT) -> CpuTicks | None:
    """The ``cpu`` line of ``path`` summed; None where it cannot be read or has no steal field."""
    try:
        with open(path, encoding="ascii") as f:
            fields = f.readline().split()
        if fields[0] != "cpu":
            return None
        # user nice system idle iowait irq softirq steal [guest guest_nice]: guest time is
        # already counted in user/nice, so the total stops at steal
        values = [int(v) for v in fields[1:9]]
        return CpuTicks(total=sum(values), steal=values[7])
    except (OSError, IndexError, ValueError):
        return None


def steal_fraction(before: CpuTicks | None, after: CpuTicks | None) -> float | None:
    """Share of all CPU time between two readings that the host stole (0…1), or None."""
    if before is None or after is None:
        return None
    total = after.total - before.total
    if total <= 0:
        return None
    return max(0.0, (after.steal - before.steal) / total)  # ≥ 0 across a CPU hot-unplug
