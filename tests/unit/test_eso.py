"""fal (eq. 32) and the nonlinear ESO (eq. 30–31)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.eso import NonlinearEso, fal, fal_exponents

# nominal eq. 17 coefficients of the fin loop (see model.py)
A2, A3, B = 1666.5, 2.2, 3487.9
TS = 0.005


@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.85, 1.0])
@pytest.mark.parametrize("delta", [1e-3, 0.1, 1.0, 7.0])
def test_fal_continuous_at_delta(alpha, delta):
    for s in (1.0, -1.0):
        inside = fal(s * delta, alpha, delta)
        just_out = fal(s * delta * (1 + 1e-12), alpha, delta)
        assert inside == pytest.approx(s * delta**alpha, rel=1e-12)
        assert just_out == pytest.approx(inside, rel=1e-9)


def test_fal_branches_and_oddness():
    assert fal(0.0, 0.5, 0.1) == 0.0
    assert fal(0.05, 0.5, 0.1) == pytest.approx(0.05 / 0.1**0.5)
    assert fal(4.0, 0.5, 0.1) == pytest.approx(2.0)
    assert fal(-4.0, 0.5, 0.1) == pytest.approx(-2.0)
    with pytest.raises(ValueError):
        fal(1.0, 0.5, 0.0)


@pytest.mark.parametrize(
    ("alpha", "delta"), [(2.0, 1.0), (-1.0, 1e-300), (0.0, 1.0), (math.nan, 1.0), (0.5, math.inf)]
)
def test_fal_refuses_exponents_outside_0_1_and_a_delta_that_is_not_finite(alpha, delta):
    """Before: OverflowError / ZeroDivisionError, or a silent answer (alpha NaN gave e)."""
    with pytest.raises(ValueError, match="0 < alpha <= 1"):
        fal(0.5, alpha, delta)


def test_fal_nan_in_nan_out():
    assert math.isnan(fal(math.nan, 0.5, 1.0))


def test_eso_refuses_non_finite_settings():
    for kw in ({"theta": math.nan}, {"lam": math.inf}, {"k": (4.0, math.nan, 4.0, 1.0)}):
        with pytest.raises(ValueError, match="finite"):
            make_eso(**kw)


def test_exponents():
    assert fal_exponents(0.9) == pytest.approx((0.9, 0.8, 0.7, 0.6))


def make_eso(**kw):
    args = {"theta": 60.0, "k": (4.0, 6.0, 4.0, 1.0), "gamma": 0.95, "lam": 1.0, "ts": TS}
    args.update(kw)
    return NonlinearEso(A2, A3, B, **args)


def test_error_matrix_is_theta_scaled_m_k():
    eso = make_eso(lam=1.0, theta=50.0)
    m = eso.error_matrix
    # with a2 = a3 = 0 the polynomial is θ-scaled (s + 1)^4: the roots are −θ
    m0 = m.copy()
    m0[2, 1] = m0[2, 2] = 0.0
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(m0).real), -50.0, rtol=1e-3)
    assert np.max(np.linalg.eigvals(m).real) < 0.0


def test_refuses_unstable_gains():
    with pytest.raises(ValueError):
        make_eso(k=(4.0, -6.0, 4.0, 1.0))
    with pytest.raises(ValueError):
        make_eso(theta=1000.0)  # Euler step unstable at Ts = 5 ms


def simulate_plant(eso, d_of_t, u_of_t, seconds, x0=(0.1, 0.0, 0.0), sub=50, split=False):
    """Integrate ẋ3 = −a3x3 − a2x2 + b·u + d(t) finely (RK-free small Euler substeps)."""
    x = np.array(x0, dtype=float)
    h = TS / sub
    n = round(seconds / TS)
    err_d, err_x2 = np.empty(n), np.empty(n)
    u_prev = u_of_t(0.0)
    for k in range(n):
        t = k * TS
        u = u_of_t(t)
        if split:  # the law's order: predict over the last period, then correct
            eso.predict(u_prev)
            eso.correct(x[0])
            u_prev = u
        else:
            eso.update(x[0], u)
        for i in range(sub):
            ti = t + i * h
            dx3 = -A3 * x[2] - A2 * x[1] + B * u + d_of_t(ti)
            x = x + h * np.array([x[1], x[2], dx3])
        err_d[k] = eso.d - d_of_t(t + TS)
        err_x2[k] = eso.x2 - x[1]
    return err_d, err_x2


def u_profile(t):
    # a swashplate move, then held: at steady state the Euler ESO has no discretisation error
    return 0.05 * math.sin(3.0 * t) if t < 0.5 else 0.05 * math.sin(1.5)


def test_update_is_euler_only():
    """Before, update() ran the Euler step under 'zoh' too, so a zoh case of the test
    below checked the Euler path twice (the zoh prediction is tested in the law's order:
    test_predict_correct_order_converges_too)."""
    with pytest.raises(ValueError, match="predict"):
        make_eso(discretisation="zoh").update(0.1, 0.0)


@pytest.mark.parametrize("gamma", [0.95, 1.0])
def test_converges_to_constant_disturbance(gamma):
    eso = make_eso(gamma=gamma)
    eso.reset(0.1, 0.0)
    d0 = 150.0  # rad/s³, ≈ 2.5° of swashplate equivalent
    err_d, err_x2 = simulate_plant(eso, lambda t: d0, u_profile, 6.0)
    tail = slice(-200, None)  # last second
    assert np.max(np.abs(err_d[tail])) < 0.01 * d0
    assert np.max(np.abs(err_x2[tail])) < 1e-3
    assert abs(err_d[0]) > 0.5 * d0  # it really started wrong


def test_tracks_ramp_disturbance_with_the_predicted_lag():
    eso = make_eso(gamma=1.0)  # linear zone everywhere: compare with the analytic lag
    eso.reset(0.1, 0.0)
    slope = 100.0  # rad/s³ per s
    err_d, _ = simulate_plant(eso, lambda t: slope * t, u_profile, 4.0)
    # steady state of ε̇ = Mε + [0, 0, 0, ḋ]: ε = −M⁻¹[0, 0, 0, ḋ]; the ESO error in d is −ε4
    eps = -np.linalg.solve(eso.error_matrix, np.array([0.0, 0.0, 0.0, slope]))
    predicted = -eps[3]
    tail = err_d[-100:]
    assert abs(predicted) < 0.05 * slope * 4.0  # small compared with the disturbance itself
    assert np.max(np.abs(tail - predicted)) < 0.05 * abs(predicted) + 0.5


@pytest.mark.parametrize("disc", ["euler", "zoh"])
def test_predict_correct_order_converges_too(disc):
    eso = make_eso(gamma=0.95, discretisation=disc)
    eso.reset(0.1, 0.0)
    d0 = -120.0
    # predict with the input of the period just ended (held), correct with y(k)
    err_d, err_x2 = simulate_plant(eso, lambda t: d0, u_profile, 6.0, split=True)
    assert np.max(np.abs(err_d[-200:])) < 0.01 * abs(d0)
    assert np.max(np.abs(err_x2[-200:])) < 1e-3


@pytest.mark.parametrize("error", [1e-9, 0.3])  # inside and outside fal's linear zone
def test_one_correction_applies_eq30s_theta_scaled_gains(error: float) -> None:
    """One ``correct()`` on an angle error e: E = θ³e, and the states move by
    Ts·k_i·fal(E, α_i, λ)·θ^(i−3) (x̂1 /θ², x̂2 /θ, x̂3 ×1, d̂ ×θ): the θ reading of
    eq. 30 pinned per state (a mutation review: x̂3's gain divided by θ failed no test;
    the convergence tests alone did not tell)."""
    from fincontroller.control.eso_mpc import build_eso_mpc
    from fincontroller.controller_config import load_controller_config

    mc = load_controller_config().mpc
    eso = build_eso_mpc(load_controller_config()).eso
    eso.reset(0.0)
    th, lam, ts = eso.theta, eso.lam, eso.ts
    big_e = th**3 * error
    alphas = fal_exponents(mc.eso.gamma)
    k = mc.eso.k
    eso.correct(error)
    moved = (eso.x1, eso.x2, eso.x3, eso.d)
    for i, (dx, ki, ai) in enumerate(zip(moved, k, alphas, strict=True)):
        assert dx == pytest.approx(ts * ki * fal(big_e, ai, lam) * th ** (i - 2), rel=1e-12)
