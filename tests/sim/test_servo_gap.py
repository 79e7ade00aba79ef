"""A stall of the controller itself in an offline step (``python -m hil.servo_gap``)."""

from __future__ import annotations

import pytest

from hil.servo_gap import departure_deg


@pytest.mark.parametrize(("t0_s", "gap_ms"), [(0.35, 20), (0.35, 50), (0.6, 20)])
def test_after_a_stall_in_the_run_the_fin_rejoins_the_gap_free_run(
    t0_s: float, gap_ms: float
) -> None:
    """The servo misses ``gap_ms`` of base ticks during the 0 → 40° run (the valve keeps its
    last current), then goes on: within 0.1 s after the gap the fin stays within 0.05° of
    the run without a gap (measured 0.006, 0.026 and 0.020°). Before the law was kept on
    time across the gap (planner, observer, stacked reference) it was 0.85, 1.13 and
    0.88° off: the plan had fallen behind by the gap."""
    dep, m = departure_deg("step-0-40", "mpc", t0_s, gap_ms, 0.1)
    assert dep < 0.05, dep
    assert m["overshoot_pct"] <= 0.5


@pytest.mark.parametrize("gap_ms", [20, 50])
def test_after_a_stall_in_a_sine_the_plan_follows_the_moving_command(gap_ms: float) -> None:
    """A stall in the middle of ``sine-26-9s``: the command streams on meanwhile. Within
    0.3 s after the gap the fin stays within 0.05° of the gap-free run (0.013 and 0.034°).
    Before, skip() planned with the newest command, so a stall's whole change counted as one
    step's and was taken for a set-point jump (0.17 and 0.16° off); before skip() existed,
    0.19 and 0.36°."""
    dep, _ = departure_deg("sine-26-9s", "mpc", 19.0, gap_ms, 0.3)
    assert dep < 0.05, dep
