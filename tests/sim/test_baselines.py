"""Closed-loop baselines on the calibrated plant (docs/calibration.md), determinism, sensors."""

import math

import numpy as np
import pytest

from hil.scenarios import SCENARIOS, irregular_command_rad
from hil.sensors import AngleSensor
from hil.sim import METRIC_KEYS, simulate


@pytest.fixture(scope="module")
def runs():
    return {
        (c, s): simulate(s, c).metrics
        for c in ("pid1", "pid2")
        for s in ("step-0-40", "step-m43-43")
    }


def test_pid1_step_0_40_lands_in_the_calibration_window(runs):
    m = runs[("pid1", "step-0-40")]
    assert 0.9 <= m["settling_time_s"] <= 1.3
    assert m["overshoot_pct"] <= 0.5


def test_pid2_is_faster_than_pid1(runs):
    assert (
        runs[("pid2", "step-0-40")]["settling_time_s"]
        < runs[("pid1", "step-0-40")]["settling_time_s"]
    )


def test_no_pid_run_beats_the_time_optimal_bound(runs):
    for m in runs.values():
        assert m["settling_time_s"] > m["bound_settling_time_s"]


def test_pressures_stay_physical_in_every_scenario():
    for name in SCENARIOS:
        res = simulate(name, "pid1")
        p = np.concatenate([res.trace["p_a_pa"], res.trace["p_b_pa"]])
        assert p.min() >= 0.0
        assert p.max() < 14e6 + 1.2e6  # relief + its pressure override at full flow
        assert set(res.metrics) == set(METRIC_KEYS)
        assert all(v is None or isinstance(v, (int, float, str)) for v in res.metrics.values())


def test_runs_are_deterministic_and_the_seed_matters():
    a = simulate("step-0-40", "pid1", noise_deg=0.05, seed=3)
    b = simulate("step-0-40", "pid1", noise_deg=0.05, seed=3)
    c = simulate("step-0-40", "pid1", noise_deg=0.05, seed=4)
    assert np.array_equal(a.trace["fin_rad"], b.trace["fin_rad"])
    assert not np.array_equal(a.trace["fin_meas_rad"], c.trace["fin_meas_rad"])


def test_sine_metrics_on_the_last_period():
    m = simulate("sine-26-9s", "pid2").metrics
    assert 24.0 < m["amplitude_deg"] < 27.0
    assert 0.0 < m["phase_lag_deg"] < 20.0
    assert m["settling_time_s"] is None


def test_zero_speed_flapping_reports_the_worst_flap():
    m = simulate("zero-speed", "pid1").metrics
    assert m["settling_time_s"] is not None
    assert m["max_abs_angle_deg"] < 45.5


def test_irregular_command_is_seeded_scaled_and_clipped():
    t = np.arange(0, 600, 0.01)
    a = irregular_command_rad(t, 18.0, seed=1)
    b = irregular_command_rad(t, 18.0, seed=1)
    c = irregular_command_rad(t, 18.0, seed=2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    rms = math.degrees(float(np.sqrt(np.mean(a**2))))
    assert 10.5 < rms <= 12.01
    assert np.max(np.abs(a)) <= math.radians(43.0) + 1e-12


def test_sensor_quantises_delays_and_adds_seeded_noise():
    s = AngleSensor(0.01, 0.0, 2, np.random.default_rng(0))
    s.reset(0.0)
    out = [s.sample(x) for x in (0.123, 0.456, 0.789, 0.0)]
    assert out == [0.0, 0.0, pytest.approx(0.12), pytest.approx(0.46)]
    n1 = AngleSensor(0.0, 0.1, 0, np.random.default_rng(7))
    n2 = AngleSensor(0.0, 0.1, 0, np.random.default_rng(7))
    xs = [n1.sample(0.0) for _ in range(2000)]
    assert xs == [n2.sample(0.0) for _ in range(2000)]
    assert np.std(xs) == pytest.approx(0.1, rel=0.1)
