"""Rig stall reports (hil/stalls.py) and the HIL tests' rerun condition built on them."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hil.node import PlantNode, load_node_config
from hil.stalls import read_stalls, report_stall
from tests.hil import conftest as hil_conftest

pytest_plugins = ["pytester"]


def test_a_reported_stall_reads_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report_stall("can-hub", 0.1234, 1000.5)
    report_stall("fin-hil plant", 0.060, 1001.0)
    log = tmp_path / "hub.log"
    log.write_text("fin-hil plant: faults now [] at t=1.000\n" + capsys.readouterr().err)
    stalls = read_stalls([log, tmp_path / "missing.log"])
    assert [(s.who, s.ms, s.end_mono) for s in stalls] == [
        ("can-hub", 123.0, 1000.5),
        ("fin-hil plant", 60.0, 1001.0),
    ]
    assert [s.who for s in read_stalls([log], since_mono=1000.6)] == ["fin-hil plant"]
    assert [s.who for s in read_stalls([log], min_ms=100.0)] == ["can-hub"]


def test_plant_node_reports_its_own_stall(capsys: pytest.CaptureFixture[str]) -> None:
    cfg = load_node_config(
        None, ["can.interface=virtual", "can.channel=stall-test", "node.duration_s=0.25"]
    )
    node = PlantNode(cfg)
    tick = node.tick
    calls = [0]

    def slow_tick(ticks: int) -> None:
        calls[0] += 1
        if calls[0] == 20:
            time.sleep(0.12)  # this process loses the CPU for 120 ms
        tick(ticks)

    node.tick = slow_tick  # type: ignore[method-assign]
    t0 = time.monotonic()
    try:
        node.run(lambda: False)
    finally:
        node.bus.close()
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "stalled" in ln]
    assert len(lines) == 1, lines
    assert "fin-hil plant: stalled 1" in lines[0]  # 120… ms
    assert node.longest_freeze_ms >= 100  # the plant's time stood still meanwhile
    assert t0 < float(lines[0].rsplit("=", 1)[1]) < time.monotonic()


def _fail_with_log(folder: Path, line: str | None) -> bool:
    hil_conftest._attempt["start"] = time.monotonic() - 1.0
    hil_conftest._attempt["dirs"] = [folder]
    if line is not None:
        (folder / "run0").mkdir()
        (folder / "run0" / "plant.log").write_text(line + "\n")
    return hil_conftest.rig_stalled(AssertionError("mode FAULT"))


def test_rerun_condition_needs_a_long_rig_stall_during_the_test(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the suite's own record of voided runs (its terminal summary) stays untouched
    monkeypatch.setattr(hil_conftest, "_voided", [])
    monkeypatch.setattr(hil_conftest, "_attempt", {"start": 0.0, "dirs": []})
    now = time.monotonic()
    cases = {
        "none": None,
        "long": f"fin-hil plant: stalled 240 ms until t_mono={now:.6f}",
        "short": f"fin-hil plant: stalled 60 ms until t_mono={now:.6f}",
        "before": f"can-hub: stalled 240 ms until t_mono={now - 100:.6f}",
    }
    got = {}
    for name, line in cases.items():
        (tmp_path / name).mkdir()
        got[name] = _fail_with_log(tmp_path / name, line)
    assert got == {"none": False, "long": True, "short": False, "before": False}
    assert not hil_conftest.rig_stalled(None)  # asked before any failure
    assert len(hil_conftest._voided) == 1 and "fin-hil plant 240 ms" in hil_conftest._voided[0]


def test_marker_reruns_only_a_failure_after_a_rig_stall(pytester: pytest.Pytester) -> None:
    """The marker with this version of pytest-rerunfailures: the condition sees the error."""
    pytester.makepyfile(
        """
        import time
        import pytest

        runs = {"stalled": 0, "broken": 0}

        def stalled_once(error):
            return error is not None and runs["stalled"] == 1

        @pytest.mark.flaky(reruns=2, condition=stalled_once)
        def test_stalled():
            runs["stalled"] += 1
            assert runs["stalled"] > 1

        @pytest.mark.flaky(reruns=2, condition=lambda error: False)
        def test_broken():
            runs["broken"] += 1
            assert False
        """
    )
    result = pytester.runpytest_inprocess("-p", "rerunfailures", "-q")
    outcomes = result.parseoutcomes()
    assert (outcomes.get("passed"), outcomes.get("failed"), outcomes.get("rerun")) == (1, 1, 1)
