"""``fin-hil demo``'s one repeat of a scenario after a trip or a failed run (fake rig)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.demo import _run_with_reset


class FakeRig:
    """Scripted outcomes of ``run_ccu``: a mode left behind, or an exception."""

    def __init__(self, outcomes: list[str | Exception]) -> None:
        self.outcomes = outcomes
        self.mode = "STANDBY"
        self.runs = 0
        self.resets = 0

    def status(self) -> dict:
        return {"mode": self.mode, "faults": ["over_travel"] if self.mode == "FAULT" else []}

    def finctl(self, *args: str) -> tuple[int, str]:
        assert args == ("reset",)
        self.resets += 1
        self.mode = "STANDBY"
        return 0, ""

    def wait_for(self, pred, timeout: float) -> dict:
        assert pred(self.status())
        return self.status()

    def run_ccu(self, name: str, show_progress: bool = False) -> Path:
        self.runs += 1
        out = self.outcomes.pop(0)
        if isinstance(out, Exception):
            raise out
        self.mode = out
        return Path(f"{name}-{self.runs}.npz")


def test_a_clean_run_is_not_repeated():
    rig = FakeRig(["ZERO_SPEED"])
    assert _run_with_reset(rig, "zero-speed") == Path("zero-speed-1.npz")
    assert rig.runs == 1 and rig.resets == 0


def test_a_trip_during_the_run_is_reset_and_repeated_once(capsys):
    rig = FakeRig(["FAULT", "ZERO_SPEED"])
    assert _run_with_reset(rig, "zero-speed") == Path("zero-speed-2.npz")
    assert rig.runs == 2 and rig.resets == 1
    assert "tripped during the run (over_travel); repeating" in capsys.readouterr().out


def test_the_last_attempt_is_kept_even_if_it_tripped():
    rig = FakeRig(["FAULT", "FAULT"])
    assert _run_with_reset(rig, "zero-speed") == Path("zero-speed-2.npz")
    assert rig.runs == 2 and rig.mode == "FAULT"  # left for the summary to show


def test_a_failed_run_is_repeated_and_a_second_failure_raised():
    rig = FakeRig([RuntimeError("no CCU"), "ZERO_SPEED"])
    assert _run_with_reset(rig, "park") == Path("park-2.npz")
    rig = FakeRig([RuntimeError("no CCU"), RuntimeError("still none")])
    with pytest.raises(RuntimeError, match="still none"):
        _run_with_reset(rig, "park")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scenarios", "step-0-40", "bogus"], "unknown scenario 'bogus'"),
        (["--controller", "lqr"], "--controller: unknown 'lqr'"),
    ],
)
def test_demo_refuses_bad_names_before_starting_the_rig(
    tmp_path: Path, args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: an unknown scenario was found only after bus, plant and daemon had started;
    an unknown controller was a RuntimeError traceback from the daemon's exit."""
    from hil.cli import main

    assert main(["demo", "--out", str(tmp_path / "demo"), *args]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()  # nothing was started or written


class _StoppingRig:
    """A rig whose processes end with the given exit codes (no scenario is run)."""

    def __init__(self, daemon_rc: int, plant_rc: int | None) -> None:
        self.daemon_rc, self.plant_rc = daemon_rc, plant_rc

    def __call__(self, *args: object, **kwargs: object) -> _StoppingRig:
        return self

    def __enter__(self) -> _StoppingRig:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def start_bus(self) -> None: ...
    def start_logger(self, path: Path) -> None: ...
    def start_plant(self) -> None: ...
    def start_daemon(self) -> None: ...

    def status(self) -> dict:
        return {"mode": "STANDBY", "authority": "REMOTE", "faults": []}

    def stop_plant(self) -> int | None:
        return self.plant_rc

    def stop_daemon(self) -> tuple[int, float]:
        return self.daemon_rc, 0.3

    def stop_logger(self) -> None: ...


@pytest.mark.parametrize(
    ("daemon_rc", "plant_rc", "expected"), [(0, 0, 0), (0, None, 0), (1, 0, 1), (0, -9, 1)]
)
def test_the_demo_fails_when_a_process_did_not_end_cleanly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
    daemon_rc: int, plant_rc: int | None, expected: int,
) -> None:  # fmt: skip
    """Before: the daemon's exit code was printed and the demo returned 0 whatever it was."""
    import argparse

    import hil.demo as demo

    monkeypatch.setattr(demo, "HilRig", _StoppingRig(daemon_rc, plant_rc))
    monkeypatch.setattr(demo, "load_plant_trace", lambda path: {})
    args = argparse.Namespace(
        out=str(tmp_path), scenarios=[], json=False, controller="pid1", transport="serial"
    )
    assert demo._demo(args, "pid1") == expected
    if expected:
        assert "fin-hil demo: " in capsys.readouterr().err


class _TrippingRig(_StoppingRig):
    """Every run of a scenario trips (over_travel); a reset clears it until the next run."""

    def __init__(self) -> None:
        super().__init__(0, 0)
        self.mode = "STANDBY"

    def status(self) -> dict:
        faults = ["over_travel"] if self.mode == "FAULT" else []
        return {"mode": self.mode, "authority": "REMOTE", "faults": faults,
                "loop": {"lateness_p99_us": 1.0, "lateness_max_since_start_us": 2.0}}  # fmt: skip

    def finctl(self, *args: str) -> tuple[int, str]:
        self.mode = "STANDBY"
        return 0, ""

    def wait_for(self, pred, timeout_s: float) -> dict:  # type: ignore[no-untyped-def]
        pred(self.status())
        return self.status()

    def run_ccu(self, name: str, show_progress: bool = False) -> Path:
        self.mode = "FAULT"
        return Path("unused.npz")


def _demo_of_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, name: str, rig: object, off: object,
    hil: dict,
) -> int:  # fmt: skip
    """``fin-hil demo`` of one scenario on ``rig``, the offline run ``off`` and HIL figures
    ``hil`` given: its exit code."""
    import argparse

    import hil.demo as demo

    monkeypatch.setattr(demo, "HilRig", lambda *a, **k: rig)
    monkeypatch.setattr(demo, "load_plant_trace", lambda path: {})
    monkeypatch.setattr(demo, "hil_metrics", lambda n, t, p: (hil, {}))
    monkeypatch.setattr(demo, "simulate", lambda n, controller: off)
    monkeypatch.setattr(demo, "_plot_hil", lambda *a: None)
    args = argparse.Namespace(
        out=str(tmp_path), scenarios=[name], json=False, controller="mpc", transport="serial"
    )
    return demo._demo(args, "mpc")


def test_the_demo_fails_when_the_controller_ends_in_fault_or_a_figure_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: only the processes' exit codes counted; a demo whose every run ended in FAULT
    with 12 % overshoot and no settling printed its table and returned 0."""
    import types

    off = types.SimpleNamespace(
        metrics={"settling_time_s": 0.665, "overshoot_pct": 0.19, "peak_deg": 40.1},
        scenario=types.SimpleNamespace(kind="step", description="0 -> 40"),
    )
    hil = {"settling_time_s": None, "overshoot_pct": 12.0, "peak_deg": 44.8,
           "plant_stall_max_ms": 3.0}  # fmt: skip
    assert _demo_of_one(monkeypatch, tmp_path, "step-0-40", _TrippingRig(), off, hil) == 1
    err = capsys.readouterr().err
    assert "the controller ended in FAULT in step-0-40 (over_travel)" in err
    assert "step-0-40: no settling time ±2 % from the HIL run" in err


class _HealthyRig(_TrippingRig):
    def run_ccu(self, name: str, show_progress: bool = False) -> Path:
        return Path("unused.npz")


def test_a_kind_without_rows_of_its_own_is_not_failed_for_their_missing_figures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`irregular` shows the step rows, which its metrics never fill: a healthy run must
    not fail for them (it did, for a moment, when missing figures were first judged)."""
    import types

    off = types.SimpleNamespace(
        metrics={}, scenario=types.SimpleNamespace(kind="irregular", description="sea")
    )
    hil = {"plant_stall_max_ms": 1.0}
    assert _demo_of_one(monkeypatch, tmp_path, "irregular", _HealthyRig(), off, hil) == 0
