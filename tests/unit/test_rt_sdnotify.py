"""sd_notify over a datagram socket, and the real-time settings' reporting."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import socket
import threading
from pathlib import Path

from fincontroller.runtime.rt import apply_thread_settings, freeze_gc
from fincontroller.runtime.sdnotify import Notifier
from fincontroller.service_config import RealtimeSection


def test_notifier_sends_datagrams(tmp_path: Path) -> None:
    path = str(tmp_path / "n.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(2)
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_interval_s == 0.5  # a quarter of WatchdogSec
    assert n.ready("mode=INIT")
    assert srv.recv(1024) == b"READY=1\nSTATUS=mode=INIT\n"
    assert n.status("a\nb  c")
    assert srv.recv(1024) == b"STATUS=a b c\n"
    assert n.watchdog()
    assert srv.recv(1024) == b"WATCHDOG=1\n"
    assert n.stopping()
    assert srv.recv(1024) == b"STOPPING=1\n"
    srv.close()
    assert not n.status("gone")  # receiver gone: counted, not raised
    assert n.failures == 1 and n.last_error
    n.close()


def test_a_full_receiver_queue_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    """A manager that does not read: its queue fills (max_dgram_qlen) and a blocking send
    would hang the caller for good; each message it cannot take is dropped and counted."""
    path = str(tmp_path / "n.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    n = Notifier({"NOTIFY_SOCKET": path})
    results: list[bool] = []
    sender = threading.Thread(target=lambda: results.extend(n.watchdog() for _ in range(200)))
    sender.start()
    sender.join(timeout=5.0)
    hung = sender.is_alive()
    srv.close()  # a blocked sender (the old code) fails with the receiver gone: no hang here
    sender.join(timeout=5.0)
    assert not hung, "notify() blocked on a full receiver queue"
    assert len(results) == 200 and results[0] is True
    dropped = results.count(False)
    assert dropped > 0 and n.failures == dropped and n.sent == 200 - dropped
    n.close()


def test_abstract_namespace_and_absent_socket() -> None:
    name = f"fincontroller-test-{os.getpid()}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind("\0" + name)
    srv.settimeout(2)
    n = Notifier({"NOTIFY_SOCKET": "@" + name})
    assert n.ready()
    assert srv.recv(64) == b"READY=1\n"
    srv.close()
    off = Notifier({})
    assert not off.enabled and not off.ready() and off.watchdog_interval_s is None


def test_watchdog_for_another_pid_is_ignored() -> None:
    n = Notifier({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert n.watchdog_interval_s is None
    assert Notifier({"WATCHDOG_USEC": "x"}).watchdog_interval_s is None


def _in_thread(cfg: RealtimeSection, seen: dict | None = None) -> list:
    """``apply_thread_settings`` in a new thread; ``seen`` gets what the kernel then reports
    for that thread (its scheduling policy) and for the process (locked memory, kB)."""
    out: list = []

    def run() -> None:
        out.extend(apply_thread_settings(cfg))
        if seen is not None:
            seen["policy"] = os.sched_getscheduler(0)
            seen["vmlck_kb"] = _vmlck_kb()

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out


def _vmlck_kb() -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return 0


def test_each_setting_is_reported_applied_or_why_not() -> None:
    assert _in_thread(RealtimeSection(gc_freeze=False)) == []
    (bad,) = _in_thread(RealtimeSection(cpu_affinity=[4095], gc_freeze=False))
    assert bad.setting == "cpu_affinity" and not bad.applied and "EINVAL" in bad.detail
    seen: dict = {}
    (fifo,) = _in_thread(RealtimeSection(sched_fifo_priority=10, gc_freeze=False), seen)
    assert fifo.setting == "sched_fifo_priority"
    assert fifo.applied or "EPERM" in fifo.detail  # root, or unprivileged without RLIMIT_RTPRIO
    # a report of "applied" is checked against the kernel (before: trusted as reported)
    assert (seen["policy"] == os.SCHED_FIFO) is fifo.applied, (seen, fifo)
    (lock,) = _in_thread(RealtimeSection(mlockall=True, gc_freeze=False), seen)
    assert lock.setting == "mlockall" and (lock.applied or lock.detail)
    assert (seen["vmlck_kb"] > 0) is lock.applied, (seen, lock)
    if lock.applied:
        ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True).munlockall()
    assert freeze_gc(RealtimeSection(gc_freeze=False)) is None
    r = freeze_gc(RealtimeSection(gc_freeze=True))
    assert r is not None and r.applied and "frozen" in r.detail
    import gc

    gc.unfreeze()


def test_log_queue_bounds_counts_drops_and_stamps() -> None:
    from fincontroller.runtime.logqueue import LogQueue

    q = LogQueue(maxlen=2)
    for name in ("a", "b", "c"):
        q.put(name, {"n": name})
    out: list = []
    assert q.drain(lambda e, f: out.append((e, f)), stamp=True) == 2
    assert [e for e, _ in out] == ["b", "c"] and q.dropped == 1
    assert out[0][1]["n"] == "b" and out[0][1]["event_time"].endswith("Z")
    got: list = []
    q.start(lambda e, f: got.append(e), period_s=0.01)
    q.put("d", {})
    q.stop()
    assert got == ["d"]


def test_a_zero_watchdog_timeout_is_no_watchdog_and_every_missing_setting_is_named() -> None:
    """Pins from a mutation review: WATCHDOG_USEC=0 asks for nothing; ``check_required``
    names each setting that was not applied, and raises only with ``required``."""
    import pytest

    from fincontroller.runtime.rt import RealtimeNotAppliedError, RtResult, check_required
    from fincontroller.runtime.sdnotify import watchdog_usec

    assert watchdog_usec({"WATCHDOG_USEC": "0"}) is None
    results = [
        RtResult("cpu_affinity", [9], False, "EINVAL"),
        RtResult("sched_fifo_priority", 80, True),
        RtResult("mlockall", True, False, "EPERM"),
    ]
    with pytest.raises(RealtimeNotAppliedError, match=r"cpu_affinity=\[9\] \(EINVAL\); mlockall"):
        check_required(RealtimeSection(required=True), results)
    check_required(RealtimeSection(required=False), results)  # a warning only then
