"""SCHED_FIFO for a HIL node, taken after its set-up.

A node started under ``chrt -f`` runs its interpreter start-up (imports, a second or so of
CPU) at real-time priority. On this rig the CAN hub (SCHED_FIFO 50) then stalled 121–122 ms
each time a CCU was started under ``chrt -f 30``, and not once without it (docs/hil.md); the
likely mechanism, not traced further, is the kernel's RT throttling once the CPU's real-time
budget (``sched_rt_runtime_us``) is used up. The
nodes therefore start at normal priority and call :func:`raise_to_fifo` once they are set up,
right before their real-time loop.
"""

from __future__ import annotations

import os
import sys


def raise_to_fifo(priority: int | None, who: str) -> bool:
    """SCHED_FIFO ``priority`` for the calling process; a note on stderr where not permitted."""
    if priority is None:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:  # not root / no RLIMIT_RTPRIO, or not Linux
        print(f"{who}: SCHED_FIFO {priority} not applied ({exc})", file=sys.stderr, flush=True)
        return False
    return True
