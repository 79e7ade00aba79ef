"""hil.targets judges metrics with the issue's bounds (no simulation here)."""

from __future__ import annotations

from hil.targets import missed


def test_step_targets_named_when_missed():
    good = {"settling_time_s": 0.69, "overshoot_pct": 0.5, "steady_state_error_deg": 0.05}
    assert missed("step-0-40", good) == []
    bad = {"settling_time_s": None, "overshoot_pct": 0.51, "steady_state_error_deg": 0.0728}
    assert missed("step-0-40", bad) == ["settling<=0.70s", "overshoot<=0.5%", "sse<=0.05deg"]


def test_flap_settling_is_judged_against_the_bound():
    m = {"settling_time_s": 1.40, "bound_settling_time_s": 1.264, "overshoot_pct": 0.0}
    m["max_abs_angle_deg"] = 44.0  # must stay below 44°
    assert missed("step-m43-43", m) == ["settling<=1.1*bound", "max<44deg"]
    m.update(settling_time_s=1.39, max_abs_angle_deg=43.9)
    assert missed("step-m43-43", m) == []


def test_sine_zero_speed_and_park():
    assert missed("sine-26-9s", {"amplitude_deg": 25.89, "phase_lag_deg": 0.71}) == [
        "amplitude 26±0.1deg",
        "lag<=0.7deg",
    ]
    assert missed("zero-speed", {"overshoot_pct": 0.3, "max_abs_angle_deg": 44.0}) == []
    assert missed("park", {"steady_state_error_deg": 0.02, "overshoot_pct": 0.66}) == [
        "overshoot<=0.5%"
    ]
