"""Nominal model (eq. 17–20)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from fincontroller.control.model import (
    PhysicalParams,
    continuous_model,
    discretise,
    eq17_coefficients,
    fin_model,
    no_load_rate_rad_s,
)

P = PhysicalParams(
    pump_flow_max_m3_s=130e-6 * 1460 / 60,
    swash_full_rad=math.radians(30.0),
    area_m2=9.606e-3,
    rocker_radius_m=0.3005,
    bulk_modulus_pa=0.7e9,
    line_volume_m3=3.5e-3,
    inertia_kg_m2=1000.0,
    leakage_m3_s_pa=1.1e-11,
)
TS = 0.005


def test_eq17_numbers():
    e = eq17_coefficients(P)
    kappa = 2 * 0.7e9 / 3.5e-3
    ar = 9.606e-3 * 0.3005
    assert e.a2 == pytest.approx(ar**2 * kappa / 1000.0)
    assert e.a3 == pytest.approx(1.1e-11 * kappa)
    assert e.b == pytest.approx(ar * P.flow_gain * kappa / 1000.0)
    # steady rate at full swash = pump flow / displacement: 1.0957 rad/s ≈ 63 °/s
    assert e.rate_gain * math.radians(30.0) == pytest.approx(1.0957, abs=1e-3)
    assert no_load_rate_rad_s(P, math.radians(30.0)) == pytest.approx(1.0957, abs=1e-3)
    assert no_load_rate_rad_s(P, math.radians(30.0), math.radians(40.0)) > 1.4
    assert 50.0 < e.hydraulic_frequency_rad_s < 70.0
    assert 0.0 < e.damping_ratio < 0.1


def test_euler_and_zoh():
    m = continuous_model(eq17_coefficients(P))
    de = discretise(m, TS, "euler")
    np.testing.assert_allclose(de.a, np.eye(3) + TS * m.a)
    np.testing.assert_allclose(de.b, TS * m.b)
    dz = discretise(m, TS, "zoh")
    np.testing.assert_allclose(dz.a, scipy.linalg.expm(m.a * TS), rtol=1e-12)
    with pytest.raises(ValueError):
        discretise(m, TS, "tustin")


def test_incremental_form_reproduces_the_absolute_model():
    e, inc = fin_model(P, TS)
    d = discretise(continuous_model(e), TS)
    rng = np.random.default_rng(0)
    n = 60
    u = rng.normal(scale=0.1, size=n)
    dist = rng.normal(scale=10.0, size=n)
    x = np.zeros((n + 1, 3))
    x[0] = [0.1, 0.2, -0.5]
    for k in range(n):
        x[k + 1] = d.a @ x[k] + d.b[:, 0] * u[k] + d.d[:, 0] * dist[k]
    y = x @ d.c.T
    for k in range(1, n - 1):
        xb = np.r_[x[k] - x[k - 1], y[k - 1]]
        xb1 = np.r_[x[k + 1] - x[k], y[k]]
        pred = inc.a @ xb + inc.b[:, 0] * (u[k] - u[k - 1]) + inc.d[:, 0] * (dist[k] - dist[k - 1])
        np.testing.assert_allclose(pred, xb1, atol=1e-12)
        np.testing.assert_allclose(inc.c @ xb, y[k], atol=1e-12)


def test_swashplate_lag_extension():
    e = eq17_coefficients(P)
    m = continuous_model(e, swash_tau_s=0.01)
    assert m.a.shape == (4, 4)
    # steady state: α_s = α_sr, and the fin rate per set-point equals eq. 17's rate gain
    x = np.linalg.solve(m.a[1:, 1:], -m.b[1:, 0])
    assert x[2] == pytest.approx(1.0)
    assert x[0] == pytest.approx(e.rate_gain)


def test_eq17_with_viscous_friction_is_the_physical_system_in_other_coordinates():
    """a2, a3 and K_fb with a viscous term, against the physical state space x = [α, α̇,
    Δp] (J·α̈ = A_e·R·Δp − b·α̇, (V/2β)·Δṗ = K_q·u − A_e·R·α̇ − C·Δp) written out here: the
    same eigenvalues and the same input-to-α̈ gain (every test used b = 0 before, so a
    dropped viscous term survived; a mutation review)."""
    import dataclasses

    p = dataclasses.replace(P, viscous_n_m_s_rad=5.0e4)
    e = eq17_coefficients(p)
    kappa = 2 * p.bulk_modulus_pa / p.line_volume_m3
    ar, j, c, bv = p.displacement_m3_rad, p.inertia_kg_m2, p.leakage_m3_s_pa, 5.0e4
    a_phys = np.array([[0.0, 1.0, 0.0], [0.0, -bv / j, ar / j], [0.0, -kappa * ar, -kappa * c]])
    b_phys = np.array([0.0, 0.0, kappa * p.flow_gain])
    m = continuous_model(e)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(m.a)),
                       np.sort_complex(np.linalg.eigvals(a_phys)), rtol=1e-9)  # fmt: skip
    # α̈ responds to u through A_e·R/J·Δp: the first Markov parameter of α̈ is K_fb
    assert (a_phys @ b_phys)[1] == pytest.approx(e.b, rel=1e-12)
    assert e.a3 == pytest.approx(c * kappa + bv / j) and e.a2 > ar**2 * kappa / j


@pytest.mark.parametrize("method", ["euler", "zoh"])
def test_the_disturbance_enters_the_discrete_model_as_the_input_scaled_by_1_over_kfb(method):
    """d enters ẋ3 with gain 1, u with K_fb: discretised, D_d = B_d/K_fb (Euler: Ts·D), so
    the compensation's Φ of eq. 29 is exactly 1/K_fb (a mutation review: D_d = D, i.e. a Φ
    200 times too large, failed no test)."""
    from fincontroller.control.mpc import CondensedMpc, MpcSpec

    e = eq17_coefficients(P)
    md = discretise(continuous_model(e), TS, method)
    assert np.allclose(md.d, md.b / e.b, rtol=1e-12, atol=0.0)
    if method == "euler":
        assert np.array_equal(md.d, TS * continuous_model(e).d)
    _, inc = fin_model(P, TS, method)
    spec = MpcSpec(horizon=5, q_angle=1e4, q_rate=1e2, r=1e3, p=1e3,
                   u_min=-0.5, u_max=0.5, du_min=-0.06, du_max=0.06)  # fmt: skip
    assert CondensedMpc(inc, spec).phi == pytest.approx(1.0 / e.b, rel=1e-9)
