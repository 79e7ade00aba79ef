"""A requested mlockall that the kernel refuses is reported as not applied, with the errno,
and with ``realtime.required`` the start is refused before the loop starts (valve neutral).

Root (as here) has CAP_IPC_LOCK, so the real call succeeds: libc's ``mlockall`` is replaced
by one that fails as it does without the capability and over RLIMIT_MEMLOCK (-1, errno
EPERM), everything else of libc is the real one.
"""

from __future__ import annotations

import ctypes
import errno

import pytest
import structlog

from fincontroller.runtime.rt import (
    RealtimeNotAppliedError,
    RtResult,
    apply_thread_settings,
    check_required,
)
from fincontroller.runtime.service import WARNING_EVENTS, Service
from fincontroller.service_config import RealtimeSection


class _LibcRefusingMlockall:
    """Real libc, except that ``mlockall`` fails with EPERM and records its flags."""

    def __init__(self, real: ctypes.CDLL) -> None:
        self._real = real
        self.calls: list[int] = []

    def mlockall(self, flags: int) -> int:
        self.calls.append(flags)
        ctypes.set_errno(errno.EPERM)
        return -1

    def __getattr__(self, name: str):
        return getattr(self._real, name)


@pytest.fixture
def refused(monkeypatch: pytest.MonkeyPatch) -> list[_LibcRefusingMlockall]:
    """ctypes.CDLL opens libraries as usual; each one opened comes with a refusing mlockall."""
    real_cdll = ctypes.CDLL
    opened: list[_LibcRefusingMlockall] = []

    def cdll(*args, **kwargs):
        opened.append(_LibcRefusingMlockall(real_cdll(*args, **kwargs)))
        return opened[-1]

    monkeypatch.setattr(ctypes, "CDLL", cdll)
    return opened


def test_a_refused_mlockall_is_reported_not_applied_with_its_errno(refused) -> None:
    """mlockall(MCL_CURRENT | MCL_FUTURE) returning -1: reported not applied, with the
    errno's name and text, and named by check_required when real time is required."""
    (r,) = apply_thread_settings(RealtimeSection(mlockall=True, gc_freeze=False))
    assert refused and refused[-1].calls == [1 | 2]  # MCL_CURRENT | MCL_FUTURE
    assert r == RtResult("mlockall", True, False, "EPERM: Operation not permitted")
    with pytest.raises(RealtimeNotAppliedError, match=r"not applied: mlockall=True \(EPERM"):
        check_required(RealtimeSection(mlockall=True, required=True), [r])


def test_no_libc_mlockall_is_reported_not_applied(monkeypatch: pytest.MonkeyPatch) -> None:
    """No libc to call mlockall in: not applied, and the detail says why."""

    def no_libc(*args, **kwargs):
        raise OSError("libc.so.6: cannot open shared object file")

    monkeypatch.setattr(ctypes, "CDLL", no_libc)
    (r,) = apply_thread_settings(RealtimeSection(mlockall=True, gc_freeze=False))
    assert r.setting == "mlockall" and not r.applied
    assert r.detail.startswith("libc mlockall unavailable: ")


def _service_start(required: bool) -> tuple[object, list[tuple[str, dict]], object]:
    """Service._rt_main (the loop thread's start) on an in-process rig, asked to stop at
    once: (the service, the loop's events, the rig)."""
    from fincontroller.service_config import controller_config

    try:
        from tests.unit.loop_rig import Rig
    except ModuleNotFoundError:
        from loop_rig import Rig  # type: ignore[no-redef]

    overrides = ["realtime.mlockall=true", "realtime.gc_freeze=false"]
    rig = Rig([*overrides, f"realtime.required={str(required).lower()}"])
    svc = Service(rig.cfg, controller_config(rig.cfg), structlog.get_logger("test"))
    svc.loop = rig.loop
    rig.loop.log.drain(lambda e, f: None)  # the rig's own set-up (its loop_start)
    rig.loop.request_stop()  # a loop that starts runs no tick: it shuts down at once
    svc._rt_main()
    rig.flush()
    events: list[tuple[str, dict]] = []
    rig.loop.log.drain(lambda e, f: events.append((e, f)))
    return svc, events, rig


def test_required_realtime_refuses_the_start_when_mlockall_is_refused(refused) -> None:
    """realtime.required: the loop thread logs realtime_not_applied (never
    realtime_applied), dies with RealtimeNotAppliedError before the loop starts, and
    leaves the valve neutral."""
    svc, events, rig = _service_start(required=True)
    try:
        names = [e for e, _ in events]
        (report,) = [f for e, f in events if e == "realtime_not_applied"]
        assert report["setting"] == "mlockall" and report["applied"] is False
        assert report["detail"].startswith("EPERM")
        assert "realtime_applied" not in names
        assert svc.rt_report == [report]  # what final_status reports as ``realtime``
        assert "realtime_not_applied" in WARNING_EVENTS  # logged at warning level
        assert isinstance(svc.loop_error, RealtimeNotAppliedError)
        assert "mlockall=True (EPERM" in str(svc.loop_error)
        assert "loop_start" not in names and "loop_crashed" in names  # never started
        assert rig.loop.ticks == 0 and svc.stop.is_set()
        assert rig.valve and all(v == (0, 0.0) for v in rig.valve)  # valve neutral
    finally:
        rig.close()


def test_not_required_a_refused_mlockall_is_a_warning_and_the_loop_starts(refused) -> None:
    """Without realtime.required the refusal is reported the same way and the loop runs."""
    svc, events, rig = _service_start(required=False)
    try:
        names = [e for e, _ in events]
        assert [f["setting"] for e, f in events if e == "realtime_not_applied"] == ["mlockall"]
        assert svc.loop_error is None
        assert "loop_start" in names and "loop_stopped" in names and "loop_crashed" not in names
    finally:
        rig.close()
