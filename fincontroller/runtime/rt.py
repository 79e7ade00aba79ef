"""Optional real-time settings: SCHED_FIFO, CPU affinity, mlockall, gc.freeze.

Each is applied only when configured, and each outcome is reported (applied, or why not —
typically ``EPERM`` without CAP_SYS_NICE / CAP_IPC_LOCK or an RLIMIT). Scheduling and
affinity are per thread on Linux: call :func:`apply_thread_settings` from the loop thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
from dataclasses import dataclass

from fincontroller.service_config import RealtimeSection

MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass(frozen=True)
class RtResult:
    setting: str
    requested: object
    applied: bool
    detail: str = ""

    def as_dict(self) -> dict[str, object]:
        return {
            "setting": self.setting,
            "requested": self.requested,
            "applied": self.applied,
            "detail": self.detail,
        }


class RealtimeNotAppliedError(RuntimeError):
    """``realtime.required`` and a requested setting could not be applied."""


def check_required(cfg: RealtimeSection, results: list[RtResult]) -> None:
    """Raise :class:`RealtimeNotAppliedError` naming every setting not applied, if required."""
    missing = [r for r in results if not r.applied]
    if cfg.required and missing:
        raise RealtimeNotAppliedError(
            "realtime.required: not applied: "
            + "; ".join(f"{r.setting}={r.requested!r} ({r.detail})" for r in missing)
        )


def _why(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    return f"{name}: {exc.strerror or exc}"


def apply_thread_settings(cfg: RealtimeSection) -> list[RtResult]:
    """SCHED_FIFO priority and CPU affinity for the calling thread, and mlockall."""
    out: list[RtResult] = []
    if cfg.sched_fifo_priority is not None:
        prio = cfg.sched_fifo_priority
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            out.append(RtResult("sched_fifo_priority", prio, True))
        except (OSError, AttributeError) as exc:
            detail = _why(exc) if isinstance(exc, OSError) else "not supported here"
            out.append(RtResult("sched_fifo_priority", prio, False, detail))
    if cfg.cpu_affinity is not None:
        cpus = sorted(set(cfg.cpu_affinity))
        try:
            os.sched_setaffinity(0, cpus)
            out.append(RtResult("cpu_affinity", cpus, True))
        except (OSError, AttributeError) as exc:
            detail = _why(exc) if isinstance(exc, OSError) else "not supported here"
            out.append(RtResult("cpu_affinity", cpus, False, detail))
    if cfg.mlockall:
        out.append(_mlockall())
    return out


def _mlockall() -> RtResult:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return RtResult("mlockall", True, False, f"libc mlockall unavailable: {exc}")
    if rc != 0:
        e = ctypes.get_errno()
        return RtResult("mlockall", True, False, f"{errno.errorcode.get(e, e)}: {os.strerror(e)}")
    return RtResult("mlockall", True, True)


def freeze_gc(cfg: RealtimeSection) -> RtResult | None:
    """After start-up: collect once, then move every object to the permanent generation."""
    if not cfg.gc_freeze:
        return None
    gc.collect()
    gc.freeze()
    return RtResult("gc_freeze", True, True, f"{gc.get_freeze_count()} objects frozen")
