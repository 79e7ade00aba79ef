"""Servo restarts (``hil.restart``): mid-motion after 30 ms of neutral valve, and on the 45°
stop after 600 ms, as the daemon restarts the servo on re-entering an active mode. Before
the rate was passed, the MPC restarted as if at rest: over 7 % overshoot on 0 → 40° and
0.47 s on the 45° stop on ±43°; restarted on the stop, it stayed there 1.97 s (PID1:
0.13 s)."""

from __future__ import annotations

import pytest

from hil.restart import CASES, run_case


@pytest.mark.parametrize("case", ["step-0-40@0.3", "step-0-40@0.5", "step-m43-43@1.0"])
def test_mpc_restarted_mid_motion_with_the_fins_rate_does_not_overshoot(case: str) -> None:
    m = run_case(CASES[case], "mpc")
    assert m["overshoot_pct"] <= 0.5 and m["limit_contact_s"] == 0.0, m
    assert m["max_abs_angle_deg"] < 44.0


def test_restarted_as_if_at_rest_it_overshoots() -> None:
    """The mechanism the rate removes (so the test above cannot pass for another reason)."""
    assert run_case(CASES["step-0-40@0.3"], "mpc", with_rate=False)["overshoot_pct"] > 5.0


@pytest.mark.parametrize("controller", ["mpc", "pid1"])
def test_restarted_on_the_stop_the_fin_comes_off_it(controller: str) -> None:
    m = run_case(CASES["on-stop@1.0+0.6"], controller)
    assert m["fin_at_restart_deg"] > 44.9  # the restart really is on the stop
    assert m["on_stop_ms"] <= 250, m["on_stop_ms"]
    assert abs(m["final_deg"] - 43.0) < 0.1 and m["min_after_restart_deg"] > 42.5
