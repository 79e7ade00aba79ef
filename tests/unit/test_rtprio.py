"""HIL nodes take SCHED_FIFO after their set-up, not through ``chrt`` at start-up.

Under ``chrt -f 30`` a CCU's interpreter start-up ran at real-time priority; the kernel's RT
throttling then stalled the CAN hub (SCHED_FIFO 50) for 121–122 ms each time a scenario began
(measured: four of four starts with chrt, none of four with the priority taken after set-up).
"""

from __future__ import annotations

import os
import subprocess
import threading
from pathlib import Path
from typing import Any

import pytest

from fincontroller.cliutil import fifo_priority
from hil import rig as rig_module
from hil.rig import HilRig
from hil.rtprio import raise_to_fifo


def _realtime_rig(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> HilRig:
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    r = HilRig(tmp_path / "rig", transport="serial")
    assert r.realtime
    return r


def test_the_ccu_is_started_without_chrt_and_raises_itself(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    r = _realtime_rig(tmp_path, monkeypatch)
    seen: list[list[str]] = []

    def fake_run(argv: list[str], **_kw: Any) -> subprocess.CompletedProcess[str]:
        seen.append(argv)
        return subprocess.CompletedProcess(argv, 0, "", "")

    monkeypatch.setattr(rig_module.subprocess, "run", fake_run)
    r.run_ccu("step-0-40")
    (argv,) = seen
    assert "chrt" not in argv[0]
    assert argv[argv.index("--fifo") + 1] == "30"


def test_the_plant_and_logger_are_started_without_chrt_and_raise_themselves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    r = _realtime_rig(tmp_path, monkeypatch)
    spawned: list[list[str]] = []

    def fake_popen(argv: list[str], **_kw: Any) -> object:
        spawned.append(argv)
        return object()

    monkeypatch.setattr(rig_module.subprocess, "Popen", fake_popen)
    r.start_plant()
    r.start_logger(tmp_path / "bus.asc")
    for argv, prio in zip(spawned, ("45", "20"), strict=True):
        assert "chrt" not in argv[0]
        assert argv[argv.index("--fifo") + 1] == prio


def test_raise_to_fifo_sets_the_calling_thread_or_says_why_not(capsys) -> None:
    result: dict[str, Any] = {}

    def probe() -> None:  # a thread of its own: the test process keeps its policy
        result["applied"] = raise_to_fifo(5, "probe")
        result["policy"] = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    if result["applied"]:
        assert result["policy"] == os.SCHED_FIFO
    else:  # not permitted here: reported, and the thread runs on as it was
        assert "probe: SCHED_FIFO 5 not applied" in capsys.readouterr().err
        assert result["policy"] == os.SCHED_OTHER
    assert raise_to_fifo(None, "probe") is False
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


@pytest.mark.parametrize("text", ["0", "100", "-1"])
def test_fifo_priority_range(text: str) -> None:
    import argparse

    with pytest.raises(argparse.ArgumentTypeError):
        fifo_priority(text)
    assert fifo_priority("30") == 30
