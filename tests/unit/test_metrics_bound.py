"""Metric functions on synthetic signals with known answers; the time-optimal bound."""

import math

import numpy as np
import pytest

from hil import metrics
from hil.bound import bound_settling_time_s
from hil.params import load_plant_params
from hil.scenarios import Scenario, Step, get_scenario
from hil.sim import scenario_metrics
from hil.targets import missed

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


def test_iae_and_steady_state_error():
    y = np.full_like(T, 1.0)
    assert metrics.iae(T, np.zeros_like(T), y) == pytest.approx(T[-1])
    assert metrics.steady_state_error(T, y, 1.5, 0.2) == pytest.approx(0.5)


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


# --- pins from a mutation review of hil/ (each kills a mutant the suite let through) ---


def test_settling_is_exact_on_a_coarse_grid() -> None:
    """The first sample after the last one outside the band (not that sample itself)."""
    t = np.arange(0, 1.0, 0.1)
    y = np.array([0, 0, 10, 20, 30, 39.5, 40.5, 40, 40, 40.0])
    assert metrics.settling_time(t, y, 0.1, 40, 40, 0.02) == pytest.approx(0.4)


def test_the_settling_band_is_of_the_step_not_of_the_target() -> None:
    t = np.arange(0, 1.0, 0.1)
    y = np.array([-43, -43, 0, 40, 42, 41.5, 41.5, 41.5, 41.5, 41.5])
    assert metrics.settling_time(t, y, 0.1, 43, 86, 0.02) == pytest.approx(0.3)


def test_a_response_already_in_its_band_settles_at_once() -> None:
    t = np.arange(0, 1, 0.01)
    assert metrics.settling_time(t, np.full_like(t, 40.0), 0.1, 40, 40, 0.02) == 0.0


def test_the_steady_state_error_is_that_of_the_mean_over_the_last_window() -> None:
    """5° before the window, a zero-mean ±0.1 square wave around the target in it: 0."""
    t = np.arange(0, 1, 0.001)
    y = np.where(t < 0.7, 5.0, 1.0 + 0.1 * np.sign(np.sin(2 * np.pi * 50 * t)))
    assert metrics.steady_state_error(t, y, 1.0, 0.2) == pytest.approx(0.0, abs=2e-3)


def test_a_phase_lead_is_a_negative_lag() -> None:
    t = np.arange(0, 9, 0.001)
    ref = np.sin(2 * np.pi * t / 9)
    y = np.sin(2 * np.pi * t / 9 + math.radians(2))
    assert metrics.phase_lag_deg(t, ref, y, 9.0) == pytest.approx(-2.0, abs=1e-6)


def test_the_bound_of_short_steps_by_hand() -> None:
    """Too short to reach the cruise rate: 2·√(D·T_r/v); between v·T_r and 2·v·T_r the
    cruise is reached: D/v + T_r (D the rod travel to the band's edge)."""
    p = load_plant_params()
    v = p.pump_max_flow_m3_s / p.cylinder_area_m2
    tr = p.swash_stroke_time_s / 2
    for to in (1.0, 2.0):
        d = p.rocker.arm_m * math.sin(math.radians(to * 0.98))
        assert bound_settling_time_s(p, 0, to) == pytest.approx(2 * math.sqrt(d * tr / v))
    d = p.rocker.arm_m * math.sin(math.radians(4 * 0.98))
    assert bound_settling_time_s(p, 0, 4) == pytest.approx(d / v + tr)


def test_flapping_metrics_report_the_worst_flap_from_the_true_angle() -> None:
    """Two flaps, the second overshooting by 1° of 20 (5 %): the worst is reported, peak
    −11°, from ``fin_rad`` (the trace carries no measured angle here)."""
    sc = Scenario(
        "x", "flapping", 4.0, 0.0, -10.0, "", steps=(Step(0.0, -10, 10), Step(2.0, 10, -10))
    )
    t = np.arange(0, 4, 0.001)
    y = np.where(t < 2, 10.0, -10.0)
    y[2500] = -11.0
    trace = {
        "t_s": t,
        "fin_rad": np.radians(y),
        "command_rad": np.radians(np.where(t < 2, 10.0, -10.0)),
    }
    extremes = {"max_abs_fin_rad": 0.2, "max_abs_swash_rad": 0.1, "max_pressure_pa": 1e6,
                "stop_contact_s": 0.0}  # fmt: skip
    m = scenario_metrics(sc, trace, load_plant_params(), extremes)
    assert m["overshoot_pct"] == pytest.approx(5.0) and m["peak_deg"] == -11.0


def test_the_scenarios_are_the_papers() -> None:
    z = get_scenario("zero-speed")
    assert [(s.from_deg, s.to_deg) for s in z.steps] == [(-43, 43), (43, -43)] * 3
    t = np.arange(0, 9, 0.001)
    peak = np.degrees(get_scenario("sine-26-9s").command_rad(t)).max()
    assert peak == pytest.approx(26.0, abs=1e-3)


def test_targets_just_beyond_their_thresholds_are_missed() -> None:
    assert missed("zero-speed", {"overshoot_pct": 0.0, "max_abs_angle_deg": 44.01}) == [
        "max<=44deg"
    ]
    assert missed("park", {"steady_state_error_deg": 0.11, "overshoot_pct": 0.0}) == [
        "error<=0.1deg"
    ]
