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
