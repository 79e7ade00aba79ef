"""Issue 3 targets for the ESO-based MPC, through ``hil.sim.simulate`` on the calibrated plant.

Every run has sensor noise on (0.02° on both sensors, seed 0) unless its name says otherwise
(``step-0-40`` is also run without noise, as the plain CLI command runs it) and uses the
controller's default configuration: the same defaults must serve every scenario and every plant
variant (bulk modulus 0.5–1.0 GPa, fin inertia ±20 %, pump leakage ×0.5–2). Cases that miss a
target with the defaults are marked ``xfail(strict=True)`` with the measured figure, so the
suite records the failure honestly and turns red if they start passing unnoticed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from hil.scenarios import Step, get_scenario
from hil.sim import simulate
from hil.targets import VARIANTS

NOISE = 0.02
# Measured with the committed defaults (seed 0, 0.02° noise); see docs/tuning.md.
KNOWN_MISSES = {
    ("step-0-40", "nominal"): "steady-state error 0.055° > 0.05° (stick-slip hunting)",
}
# Without sensor noise (no dither): the fin first sticks 0.16° short and every corrective
# break-away slips past the target by about the elastic slip (docs/tuning.md, "Stiction").
KNOWN_MISSES_NO_NOISE = {
    ("step-0-40", "nominal"): "steady-state error 0.094° > 0.05° (stick-slip hunting)",
}


def run(scenario: str, variant: str, noise: float | None = NOISE) -> dict:
    return simulate(scenario, "mpc", plant_overrides=VARIANTS[variant], noise_deg=noise).metrics


def cases(scenario: str, misses: dict = KNOWN_MISSES):
    out = []
    for v in VARIANTS:
        reason = misses.get((scenario, v))
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        out.append(pytest.param(v, marks=marks, id=v))
    return out


@pytest.mark.parametrize("variant", cases("step-0-40"))
def test_step_0_40(variant):
    m = run("step-0-40", variant)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 0.70
    assert m["overshoot_pct"] <= 0.5
    assert m["steady_state_error_deg"] <= 0.05


@pytest.mark.parametrize("variant", cases("step-0-40", KNOWN_MISSES_NO_NOISE))
def test_step_0_40_without_noise(variant):
    """As ``fin-hil sim step-0-40 --controller mpc`` runs it: no sensor noise to dither the
    bearing stiction."""
    m = run("step-0-40", variant, noise=None)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 0.70
    assert m["overshoot_pct"] <= 0.5
    assert m["steady_state_error_deg"] <= 0.05


@pytest.mark.parametrize("variant", cases("step-m43-43"))
def test_step_m43_43(variant):
    m = run("step-m43-43", variant)
    assert m["settling_time_s"] is not None
    assert m["settling_time_s"] <= 1.10 * m["bound_settling_time_s"]
    assert m["overshoot_pct"] <= 0.5
    assert m["max_abs_angle_deg"] < 44.0


@pytest.mark.parametrize("variant", cases("sine-26-9s"))
def test_sine_26_9s(variant):
    m = run("sine-26-9s", variant)
    assert abs(m["amplitude_deg"] - 26.0) <= 0.1
    assert m["phase_lag_deg"] <= 0.7


@pytest.mark.parametrize("variant", cases("zero-speed"))
def test_zero_speed_flapping(variant):
    m = run("zero-speed", variant)
    assert m["overshoot_pct"] <= 0.5
    assert m["max_abs_angle_deg"] <= 44.0


@pytest.mark.parametrize("variant", cases("park"))
def test_park(variant):
    m = run("park", variant)
    assert m["steady_state_error_deg"] <= 0.1
    assert m["overshoot_pct"] <= 0.5


@pytest.mark.parametrize("variant", cases("park", KNOWN_MISSES_NO_NOISE))
def test_park_without_noise(variant):
    """As ``fin-hil sim park --controller mpc`` runs it (no sensor noise)."""
    m = run("park", variant, noise=None)
    assert m["steady_state_error_deg"] <= 0.1
    assert m["overshoot_pct"] <= 0.5


@pytest.mark.parametrize("noise", [None, NOISE], ids=["no-noise", "noise"])
def test_park_at_double_leakage_needs_the_final_approach(noise):
    """The held-back final approach (``mpc.td.approach_*``) is what keeps ``park`` within
    0.5 % at pump leakage ×2: without it the braking shortfall of the model's leakage error
    carries the fin 0.8 % past the streamline (docs/tuning.md, "Final approach")."""
    off = load_controller_config(overrides=["mpc.td.approach_hold_back_deg=0"])
    plant = VARIANTS["leakage-x2"]
    m_off = simulate("park", "mpc", plant_overrides=plant, noise_deg=noise, controller_config=off)
    m_on = simulate("park", "mpc", plant_overrides=plant, noise_deg=noise).metrics
    assert m_off.metrics["overshoot_pct"] > 0.5
    assert m_on["overshoot_pct"] <= 0.5 and m_on["steady_state_error_deg"] <= 0.1


def test_park_final_approach_survives_a_small_set_point_change():
    """A 0.02° change of the set-point during the approach (jitter or re-quantisation of a
    held command) keeps the approach going: at pump leakage ×2 the fin stays within 0.5 %
    of the 30° move past 0° (before: the approach ended there and the fin overshot 0.74 %,
    as with the approach off)."""
    base = get_scenario("park")
    (move,) = base.steps
    for t_change in (0.3, 0.4, 0.5):
        sc = dataclasses.replace(base, name="park-jitter", steps=(move, Step(t_change, 0.0, 0.02)))
        r = simulate(sc, "mpc", plant_overrides=VARIANTS["leakage-x2"])
        fin_deg = np.degrees(r.trace["fin_rad"])
        overshoot_pct = max(0.0, -fin_deg.min()) / 30.0 * 100.0
        assert overshoot_pct <= 0.5, (t_change, overshoot_pct)
        assert abs(fin_deg[-1] - 0.02) <= 0.1


def test_table2_mpc_faster_than_both_pids_without_overshoot():
    """As ``fin-hil table2`` runs it (no sensor noise, default configurations)."""
    for sc in ("step-0-40", "step-m43-43"):
        mpc = simulate(sc, "mpc").metrics
        for pid in ("pid1", "pid2"):
            m = simulate(sc, pid).metrics
            assert mpc["settling_time_s"] < m["settling_time_s"], (sc, pid)
        assert mpc["overshoot_pct"] <= 0.5


@pytest.mark.parametrize("scenario", ["step-m43-43", "zero-speed"])
def test_no_solver_fallback_in_closed_loop(scenario):
    servo = build_fin_servo("mpc", load_controller_config())
    simulate(scenario, "mpc", servo=servo, noise_deg=NOISE)
    t = servo.telemetry
    assert t.qp_fallbacks == 0 and t.qp_failures_in_row == 0
