"""Metric functions on synthetic signals with known answers; the time-optimal bound."""

import math

import numpy as np
import pytest

from hil import metrics
from hil.bound import bound_settling_time_s
from hil.params import load_plant_params

T = np.arange(0.0, 5.0, 0.001)


def test_first_order_step_settling_time():
    tau = 0.2
    y = np.where(T >= 1.0, 40 * (1 - np.exp(-(T - 1.0) / tau)), 0.0)
    ts = metrics.settling_time(T, y, 1.0, 40.0, 40.0, 0.02)
    assert ts == pytest.approx(tau * math.log(50), abs=2e-3)
    ts5 = metrics.settling_time(T, y, 1.0, 40.0, 40.0, 0.05)
    assert ts5 == pytest.approx(tau * math.log(20), abs=2e-3)
    assert metrics.overshoot_pct(y, 0.0, 40.0) == 0.0


def test_second_order_overshoot():
    zeta, wn = 0.5, 10.0
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * T) * np.sin(wd * T + phi) / math.sqrt(1 - zeta**2)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert metrics.overshoot_pct(y, 0.0, 1.0) == pytest.approx(expected, rel=1e-3)
    assert metrics.peak(y, 0.0, 1.0) == pytest.approx(1 + expected / 100, rel=1e-4)


def test_negative_step_overshoot_and_peak():
    y = np.concatenate([np.linspace(43, -44, 100), np.full(100, -43.0)])
    assert metrics.overshoot_pct(y, 43.0, -43.0) == pytest.approx(100 / 86)
    assert metrics.peak(y, 43.0, -43.0) == -44.0


def test_unsettled_is_none():
    y = np.where(T > 1, 40 + 5 * np.sin(10 * T), 0.0)
    assert metrics.settling_time(T, y, 1.0, 40.0, 40.0, 0.02) is None


def test_sine_fit_amplitude_and_lag():
    period = 9.0
    ref = 26 * np.sin(2 * math.pi * T / period)
    y = 25.5 * np.sin(2 * math.pi * T / period - math.radians(3.0)) + 0.1
    amp, _, offset = metrics.sine_fit(T, y, period)
    assert amp == pytest.approx(25.5, abs=1e-6)
    assert offset == pytest.approx(0.1, abs=1e-6)
    assert metrics.phase_lag_deg(T, ref, y, period) == pytest.approx(3.0, abs=1e-6)


def test_iae_and_steady_state_error_and_contact():
    y = np.full_like(T, 1.0)
    assert metrics.iae(T, np.zeros_like(T), y) == pytest.approx(T[-1])
    assert metrics.steady_state_error(T, y, 1.5, 0.2) == pytest.approx(0.5)
    z = np.where((T > 1) & (T < 1.5), 45.5, 0.0)
    assert metrics.contact_time(T, z, 45.0) == pytest.approx(0.5, abs=2e-3)


def test_bound_by_hand_for_the_paper_steps():
    p = load_plant_params()
    v = 130e-6 * 1460 / 60 / 9.606e-3  # m/s of piston at full pump flow
    t_ramp = p.swash_stroke_time_s / 2
    d = 0.3005 * math.sin(math.radians(39.2))
    assert bound_settling_time_s(p, 0, 40) == pytest.approx(d / v + t_ramp, rel=1e-3)
    d2 = 0.3005 * (math.sin(math.radians(43 - 1.72)) + math.sin(math.radians(43)))
    assert bound_settling_time_s(p, -43, 43) == pytest.approx(d2 / v + t_ramp, rel=1e-3)
    # design.md §4: 0.61–0.64 s and 1.25–1.28 s for a 60–100 ms swashplate stroke.
    assert 0.60 <= bound_settling_time_s(p, 0, 40) <= 0.64
    assert 1.25 <= bound_settling_time_s(p, -43, 43) <= 1.28


def test_bound_short_step_never_reaches_full_swash_and_grows_with_parameters():
    p = load_plant_params()
    short = bound_settling_time_s(p, 0, 1)
    assert short < 0.1
    slow = load_plant_params(["pump.speed_rpm=1000"])
    assert bound_settling_time_s(slow, 0, 40) > bound_settling_time_s(p, 0, 40)
    assert bound_settling_time_s(p, 10, 10) == 0.0
    assert bound_settling_time_s(p, 40, 0) == pytest.approx(bound_settling_time_s(p, -40, 0))


@pytest.mark.parametrize(
    ("from_deg", "to_deg", "message"),
    [
        (0, 180, "to_deg: 180"),  # sin is not monotonic past 90°: no rocker displacement
        (-91, 0, "from_deg: -91"),
        (math.nan, 10, "from_deg: nan"),
        (0, math.inf, "to_deg: inf"),
    ],
)
def test_bound_refuses_angles_the_geometry_cannot_have(from_deg, to_deg, message):
    with pytest.raises(ValueError, match=message):
        bound_settling_time_s(load_plant_params(), from_deg, to_deg)


def test_check_step_angles_refuses_beyond_the_stop():
    from hil.bound import check_step_angles

    p = load_plant_params()
    check_step_angles(p, a=45.0, b=-45.0)  # the stop itself is reachable
    with pytest.raises(ValueError, match=r"--to: 45\.5° is beyond the mechanical stop at ±45°"):
        check_step_angles(p, **{"--from": 0.0, "--to": 45.5})
    with pytest.raises(ValueError, match="x: expected a finite angle in degrees, got nan"):
        check_step_angles(p, x=math.nan)
