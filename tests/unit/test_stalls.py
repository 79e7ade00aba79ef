"""Rig stall reports (hil/stalls.py) and the HIL tests' rerun condition built on them."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from hil.node import PlantNode, load_node_config
from hil.stalls import Stall, read_stalls, report_stall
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


class _FakeClock:
    """Time that moves only when the node sleeps or ticks (1 ms a tick), plus set stalls."""

    def __init__(self) -> None:
        self.t = 1000.0
        self.stall_at: dict[int, float] = {}  # at the k-th tick: lose this many seconds
        self.ticks = 0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 1e-6)  # a real sleep always lets some time pass


def _node(clock: _FakeClock, duration_s: float, *overrides: str) -> PlantNode:
    cfg = load_node_config(
        None,
        [
            "can.interface=virtual",
            "can.channel=stall-test",
            f"node.duration_s={duration_s}",
            *overrides,
        ],
    )
    node = PlantNode(cfg)
    tick = node.tick

    def timed_tick(ticks: int) -> None:
        tick(ticks)
        clock.ticks += 1
        clock.t += clock.stall_at.pop(clock.ticks, 0.0)  # this process loses the CPU here

    node.tick = timed_tick  # type: ignore[method-assign]
    return node


def _stall_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if "stalled" in ln]


def read_stalls_from(err: str) -> list[Stall]:
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "plant.log"
        log.write_text(err)
        return read_stalls([log])


def test_plant_node_reports_its_own_stall(capsys: pytest.CaptureFixture[str]) -> None:
    clock = _FakeClock()
    clock.stall_at = {20: 0.120, 60: 0.030}  # one stall to report, one below 50 ms
    node = _node(clock, 0.25)
    try:
        node.run(lambda: False, clock=clock, sleep=clock.sleep)
    finally:
        node.bus.close()
    stalls = read_stalls_from(capsys.readouterr().err)
    assert [(s.who, s.ms) for s in stalls] == [("fin-hil plant", 120.0)], stalls
    assert stalls[0].end_mono == pytest.approx(1000.140, abs=1e-4)  # the 20th tick + 120 ms
    assert node.longest_freeze_ms >= 100  # the plant's time stood still meanwhile
    assert node.t_s == pytest.approx(0.25)


def test_plant_node_reports_a_stall_it_caught_up(capsys: pytest.CaptureFixture[str]) -> None:
    """A stall at least ``stall_report_ms`` long is reported even when it is shorter than the
    catch-up window (``max_catchup_ticks``), i.e. when the plant's time did not stand still."""
    clock = _FakeClock()
    clock.stall_at = {20: 0.0055}
    node = _node(clock, 0.1, "node.stall_report_ms=2", "node.max_catchup_ticks=10")
    try:
        node.run(lambda: False, clock=clock, sleep=clock.sleep)
    finally:
        node.bus.close()
    stalls = read_stalls_from(capsys.readouterr().err)
    assert [s.who for s in stalls] == ["fin-hil plant"] and stalls[0].ms >= 5.0, stalls
    assert node.longest_freeze_ms == 0  # caught up: the plant's time ran on


def test_plant_node_stopped_during_a_stall_reports_it(capsys: pytest.CaptureFixture[str]) -> None:
    clock = _FakeClock()
    clock.stall_at = {30: 0.200}  # stopped (SIGTERM) while this process had lost the CPU
    node = _node(clock, 10.0)
    try:
        node.run(lambda: clock.ticks >= 30, clock=clock, sleep=clock.sleep)
    finally:
        node.bus.close()
    lines = _stall_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("fin-hil plant: stalled 20"), lines


def _condition_with_log(folder: Path, line: str | None, start: float, failed_at: float) -> bool:
    a = hil_conftest._Attempt()
    a.nodeid, a.start, a.failed_at, a.dirs = "t::case", start, failed_at, [folder]
    hil_conftest._attempt = a  # restored by the test's monkeypatch
    if line is not None:
        (folder / "run0").mkdir()
        (folder / "run0" / "plant.log").write_text(line + "\n")
    return hil_conftest.rig_stalled(AssertionError("mode FAULT\n  more"))


def test_rerun_condition_needs_a_long_rig_stall_before_the_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hil_conftest, "_attempt", hil_conftest._Attempt())
    start, failed_at = 5000.0, 5010.0
    line = "fin-hil plant: stalled {ms} ms until t_mono={end:.6f}"
    cases = {
        "none": None,
        "long": line.format(ms=240, end=5005.0),
        "short": line.format(ms=60, end=5005.0),
        "before the attempt": line.format(ms=240, end=4990.0),
        "began before it": line.format(ms=240, end=5000.1),
        "after the failure": line.format(ms=240, end=5010.5),
        "hub, began just before the failure": "can-hub: "
        + line.split(": ", 1)[1].format(ms=300, end=5010.2),
    }
    got = {}
    for name, text in cases.items():
        (tmp_path / name).mkdir()
        got[name] = _condition_with_log(tmp_path / name, text, start, failed_at)
    assert got == {
        "none": False,
        "long": True,
        "short": False,
        "before the attempt": False,
        "began before it": False,
        "after the failure": False,
        "hub, began just before the failure": True,
    }
    assert hil_conftest._attempt.pending == (
        "t::case: 1 rig stall(s) ≥ 100 ms, longest can-hub 300 ms; "
        "the failure: AssertionError: mode FAULT more"
    )
    assert not hil_conftest.rig_stalled(None)  # asked after an attempt that passed


def test_hil_hooks_rerun_only_after_a_rig_stall_and_list_it(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The real marker, hooks and summary of tests/hil/conftest.py in a pytest run of its own
    (pytest-rerunfailures as installed)."""
    monkeypatch.setattr(hil_conftest, "_voided", [])  # the outer suite's summary untouched
    monkeypatch.setattr(hil_conftest, "_attempt", hil_conftest._Attempt())
    pytester.makeconftest(
        """
        from tests.hil.conftest import (
            _rig_attempt, pytest_runtest_logreport, pytest_runtest_makereport,
            pytest_runtest_setup, pytest_terminal_summary,
        )
        """
    )
    pytester.makepyfile(
        """
        import time
        import pytest
        from tests.hil.conftest import rerun_if_rig_stalled

        runs = {"stalled": 0, "broken": 0, "late": 0}

        def stall(folder, ms):  # a stall of the plant node that ends now
            (folder / "plant.log").write_text(
                f"fin-hil plant: stalled {ms} ms until t_mono={time.monotonic():.6f}\\n"
            )

        @rerun_if_rig_stalled
        def test_stalled_once(tmp_path):
            runs["stalled"] += 1
            if runs["stalled"] == 1:
                time.sleep(0.3)
                stall(tmp_path, 240)
                assert False, "sensor timeout"

        @rerun_if_rig_stalled
        def test_broken_without_a_stall():
            runs["broken"] += 1
            assert False

        @pytest.fixture
        def stall_after_the_failure(tmp_path):
            yield
            time.sleep(0.3)
            stall(tmp_path, 200)

        @rerun_if_rig_stalled
        def test_stall_after_the_failure(stall_after_the_failure):
            runs["late"] += 1
            assert False

        def test_counts():
            assert runs == {"stalled": 2, "broken": 1, "late": 1}
        """
    )
    result = pytester.runpytest_inprocess("-p", "rerunfailures", "-q")
    outcomes = result.parseoutcomes()
    assert (outcomes.get("passed"), outcomes.get("failed"), outcomes.get("rerun")) == (2, 2, 1)
    summary = [ln for ln in result.outlines if "rig stall(s)" in ln]
    assert len(summary) == 1, result.outlines
    assert "test_stalled_once: 1 rig stall(s) ≥ 100 ms, longest fin-hil plant 240 ms" in summary[0]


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


def test_a_run_within_bounds_passes_even_on_a_starved_host() -> None:
    from hil.stalls import RigRun, judge_runs

    verdict = judge_runs([RigRun(False, 0.3, 2.0), RigRun(True, 0.4, 2.0)])
    assert verdict.passed and not verdict.voided


def test_misses_are_voided_only_when_every_run_was_starved_on_both_signs() -> None:
    from hil.stalls import PROBE_VOID_P99_MS, STEAL_VOID_FRACTION, RigRun, judge_runs

    steal, late = STEAL_VOID_FRACTION + 0.05, PROBE_VOID_P99_MS + 1.0
    voided = judge_runs([RigRun(False, steal, late), RigRun(False, 0.29, 2.1)])
    assert not voided.passed and voided.voided
    assert "15 % steal" in voided.reason and "2.10 ms" in voided.reason
    # one run on a host that was not starved by either sign (or whose figure is unknown)
    # fails the series: steal alone could come from the code under test itself
    for calm in (
        RigRun(False, 0.0, late),
        RigRun(False, STEAL_VOID_FRACTION, late),
        RigRun(False, None, late),
        RigRun(False, steal, 0.07),
        RigRun(False, steal, PROBE_VOID_P99_MS),
        RigRun(False, steal, None),
    ):
        verdict = judge_runs([RigRun(False, steal, late), calm])
        assert not verdict.passed and not verdict.voided, calm
    assert not judge_runs([]).voided
