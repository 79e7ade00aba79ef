"""Condensed MPC (eq. 23–29, 34–38): terminal weight, closed form, limits, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.model import PhysicalParams, fin_model
from fincontroller.control.mpc import CondensedMpc, MpcSolver, MpcSpec
from fincontroller.control.qp import QpSettings, make_backend

P = PhysicalParams(
    130e-6 * 1460 / 60, math.radians(30), 9.606e-3, 0.3005, 0.7e9, 3.5e-3, 1e3, 1.1e-11
)
TS = 0.005
DU = math.radians(750.0) * TS
UMAX = math.radians(30.0)


def make(n=12, **kw):
    spec = dict(horizon=n, q_angle=1e4, q_rate=3e2, r=30.0, p=30.0, u_min=-UMAX, u_max=UMAX)
    spec.update(du_min=-DU, du_max=DU)
    spec.update(kw)
    _e, model = fin_model(P, TS)
    return model, CondensedMpc(model, MpcSpec(**spec))


def test_terminal_weight_on_the_stabilisable_part():
    model, mpc = make()
    t = mpc.terminal
    assert t.controllable_dim == 4  # five incremental states, four degrees of freedom
    assert t.closed_loop_radius < 1.0
    assert t.riccati_residual < 1e-9
    # w = ℓᵀx̄ = Δx1 − Ts·y2 is invariant (ℓᵀĀ = ℓᵀ) and unreachable (ℓᵀB̄ = ℓᵀD̄ = 0);
    # S lives on the controllable subspace ker ℓᵀ and gives ℓ no weight
    ell = np.array([1.0, 0.0, 0.0, 0.0, -TS])
    ell /= np.linalg.norm(ell)
    np.testing.assert_allclose(ell @ model.a, ell, atol=1e-12)
    assert abs(ell @ model.b[:, 0]) < 1e-12 and abs(ell @ model.d[:, 0]) < 1e-12
    assert np.linalg.norm(t.s @ ell) < 1e-9 * np.linalg.norm(t.s)
    assert np.all(np.linalg.eigvalsh(mpc.H) > 0.0)
    assert np.all(np.linalg.eigvalsh(mpc.H_eta) > 0.0)


def brute_force_cost(model, mpc, xbar, xref, eta):
    """J of eq. 23 by explicit simulation of the incremental model (independent of H, g)."""
    n, nx = mpc.n, mpc.nx
    s = mpc.spec
    q = np.diag([s.q_angle, s.q_rate])
    x = xbar.copy()
    j = 0.0
    for m in range(n):
        x = model.a @ x + model.b[:, 0] * eta[m] + (model.d[:, 0] / mpc.phi) * eta[n + m]
        dx = x - xref[m * nx : (m + 1) * nx]
        if m < n - 1:
            e = model.c @ dx
            j += 0.5 * e @ q @ e
        else:
            j += 0.5 * dx @ mpc.terminal.s @ dx
        j += 0.5 * s.r * eta[m] ** 2 + 0.5 * s.p * eta[n + m] ** 2
    return j


def make_backend_for(name, mpc):
    return make_backend(name, mpc.H, mpc.T, mpc.g, *mpc.bounds(), QpSettings())


@pytest.mark.parametrize("r, p", [(30.0, 30.0), (10.0, 1000.0)])
def test_h_and_g_match_the_cost_and_equal_the_closed_form_when_nothing_binds(r, p):
    model, mpc = make(r=r, p=p)
    rng = np.random.default_rng(3)
    xbar = rng.normal(scale=1e-4, size=mpc.nx)
    xref = rng.normal(scale=1e-4, size=mpc.n * mpc.nx)
    nv = 2 * mpc.n  # η of eq. 24: the cost is written on the paper's full decision vector
    # recover H and g of the brute-force cost (it is quadratic: exact from a few evaluations)
    j0 = brute_force_cost(model, mpc, xbar, xref, np.zeros(nv))
    eye = np.eye(nv)
    jp = np.array([brute_force_cost(model, mpc, xbar, xref, eye[i]) for i in range(nv)])
    jm = np.array([brute_force_cost(model, mpc, xbar, xref, -eye[i]) for i in range(nv)])
    g_bf = (jp - jm) / 2.0
    mpc.update(xbar, xref, 0.0, 0.0)
    g_eta, _l, _u = mpc.eta_problem()
    np.testing.assert_allclose(g_eta, g_bf, rtol=1e-8, atol=1e-10 * np.abs(g_bf).max())
    np.testing.assert_allclose(np.diag(mpc.H_eta), jp + jm - 2 * j0, rtol=1e-7)
    backend = make_backend_for("proxqp", mpc)
    sv = MpcSolver(mpc, backend)
    assert sv.solve()
    assert sv.skipped  # nothing binds: the QP is skipped
    # the reduced solution is the closed form of the paper's unreduced QP
    eta_closed = -np.linalg.solve(mpc.H_eta, g_eta)
    scale = np.abs(eta_closed).max()
    np.testing.assert_allclose(mpc.eta_of(sv.eta), eta_closed, rtol=1e-8, atol=1e-10 * scale)
    # and a solver forced to run gives the same answer
    assert backend.solve(mpc.g, *mpc.bounds())
    np.testing.assert_allclose(mpc.eta_of(backend.x), eta_closed, atol=1e-8)


@pytest.mark.parametrize("backend_name", ["proxqp", "daqp"])
@pytest.mark.parametrize("u_prev", [0.0, 0.45, -0.5])
@pytest.mark.parametrize(("direction", "d_sign"), [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0)])
def test_respects_every_limit_when_they_bind(backend_name, u_prev, direction, d_sign):
    """Steps both ways, with the disturbance increment along or against them: the first
    move's bounds are shifted by Φ·d̂ (eq. 36–38), and dropping that shift passed when only
    a positive step with a positive d̂ was tested."""
    _model, mpc = make()
    n, nx = mpc.n, mpc.nx
    xbar = np.zeros(nx)
    xbar[3] = 0.0
    xref = np.zeros(n * nx)
    xref.reshape(n, nx)[:, 3] = 0.7 * direction  # a large step: everything wants to move
    dhat = 40.0 * d_sign  # and a disturbance increment to compensate
    mpc.update(xbar, xref, u_prev, dhat)
    sv = MpcSolver(mpc, make_backend_for(backend_name, mpc))
    assert sv.solve()
    assert not sv.skipped and not sv.last_fallback
    eta = mpc.eta_of(sv.eta)
    moves = eta[:n] + eta[n:]
    moves[0] -= mpc.phi * dhat  # applied increments w_j (eq. 27, 29)
    tol = 1e-7
    assert np.all(np.abs(moves) <= DU + tol)
    u = u_prev + np.cumsum(moves)
    assert np.all(np.abs(u) <= UMAX + tol)
    assert np.isclose(np.abs(u).max(), UMAX, atol=1e-6) or np.isclose(
        np.abs(moves).max(), DU, atol=1e-6
    )  # something really binds


class BrokenBackend:
    name = "broken"

    def __init__(self, mode):
        self.mode = mode
        self.x = np.zeros(1)
        self.iterations = 0

    def solve(self, g, lb, ub):
        if self.mode == "raise":
            raise RuntimeError("solver crashed")
        if self.mode == "nan":
            self.x = np.full(g.shape, np.nan)
            return True
        if self.mode == "infeasible":
            self.x = np.full(g.shape, 10.0)  # claims success with a violating answer
            return True
        self.x = np.zeros(g.shape)
        self.iterations = 200
        return False  # e.g. iteration cap reached


@pytest.mark.parametrize("mode", ["raise", "nan", "infeasible", "max_iter"])
def test_fallback_taken_and_counted_on_forced_failure(mode):
    _model, mpc = make()
    n, nx = mpc.n, mpc.nx
    xref = np.zeros(n * nx)
    xref.reshape(n, nx)[:, 3] = 0.7
    sv = MpcSolver(mpc, BrokenBackend(mode))
    for k in range(3):
        mpc.update(np.zeros(nx), xref, 0.0, 0.0)
        assert sv.solve() is False
        assert sv.last_fallback
        assert sv.fallbacks == k + 1
        assert sv.failures_in_row == k + 1
        np.testing.assert_array_equal(sv.eta, sv.eta_unc)
    # a step that needs no QP resets the streak but not the count
    mpc.update(np.zeros(nx), np.zeros(n * nx), 0.0, 0.0)
    assert sv.solve() and sv.skipped
    assert sv.failures_in_row == 0 and sv.fallbacks == 3
    # and so does a constrained step the solver answers (before, only a skipped one was
    # tested: scattered fallbacks between good solves could add up to a false solver trip)
    sv.backend = BrokenBackend(mode)
    mpc.update(np.zeros(nx), xref, 0.0, 0.0)
    assert sv.solve() is False and sv.failures_in_row == 1
    sv.backend = make_backend_for("daqp", mpc)
    mpc.update(np.zeros(nx), xref, 0.0, 0.0)
    assert sv.solve() and not sv.skipped
    assert sv.failures_in_row == 0 and sv.fallbacks == 4


@pytest.mark.parametrize("backend", ["proxqp", "daqp"])
def test_a_real_solver_at_its_iteration_cap_is_a_counted_fallback(backend):
    """The iteration cap is the 'over-budget' case: with max_iter 1 on a problem whose
    constraints bind, the solver reports no optimum and the clipped unconstrained move is
    used, counted. (Before, only a stub backend took this path: a backend that reported
    success regardless passed every test.)"""
    _model, mpc = make()
    n, nx = mpc.n, mpc.nx
    xref = np.zeros(n * nx)
    xref.reshape(n, nx)[:, 3] = 0.7
    mpc.update(np.zeros(nx), xref, 0.0, 0.0)
    capped = QpSettings(max_iter=1, max_iter_in=1)
    lo, hi = (b.copy() for b in mpc.bounds())
    be = make_backend(backend, mpc.H, mpc.T, mpc.g, lo, hi, capped)
    assert be.solve(mpc.g, lo, hi) is False  # the status, not only the residual check
    sv = MpcSolver(mpc, make_backend(backend, mpc.H, mpc.T, mpc.g, lo, hi, capped))
    assert sv.solve() is False and sv.last_fallback and not sv.skipped
    assert sv.fallbacks == 1 and sv.failures_in_row == 1
    np.testing.assert_array_equal(sv.eta, sv.eta_unc)


def test_terminal_weight_refuses_a_radius_of_one_to_rounding():
    """An angle weight of (almost) zero leaves the angle out of the cost: the Riccati gain's
    closed loop keeps an eigenvalue at 1 (0.9999999999999981 in floating point with q_angle
    0), which is no stabilising solution and is refused, not passed by ``< 1``."""
    with pytest.raises(ValueError, match="not stabilising"):
        make(q_angle=0.0)
    with pytest.raises(ValueError, match="not stabilising"):
        make(q_angle=1e-12)
    assert make(q_angle=1.0)[1].terminal.closed_loop_radius < 1.0 - 1e-6


def test_lagged_model_terminal_weight_and_closed_form():
    """With the swashplate lag in the model (x̄ ∈ R⁶, u = set-point) the same machinery holds."""
    _e, model = fin_model(P, TS, "zoh", swash_tau_s=0.010)
    spec = MpcSpec(12, 1e4, 3e2, 30.0, 30.0, -UMAX, UMAX, -DU, DU)
    mpc = CondensedMpc(model, spec, phi=1.0 / _e.b)
    assert mpc.nx == 6 and mpc.terminal.controllable_dim == 5
    assert mpc.terminal.closed_loop_radius < 1.0
    rng = np.random.default_rng(5)
    mpc.update(rng.normal(scale=1e-5, size=6), rng.normal(scale=1e-5, size=72), 0.0, 0.0)
    sv = MpcSolver(mpc, make_backend_for("daqp", mpc))
    assert sv.solve() and sv.skipped
    np.testing.assert_allclose(sv.eta, -np.linalg.solve(mpc.H, mpc.g), rtol=1e-9, atol=1e-14)
    g_eta, _l, _u = mpc.eta_problem()
    eta_closed = -np.linalg.solve(mpc.H_eta, g_eta)
    np.testing.assert_allclose(mpc.eta_of(sv.eta), eta_closed, rtol=1e-8, atol=1e-12)


def test_a_controllable_subspace_misjudged_by_rounding_is_refused() -> None:
    """At Ts = 0.1 ms the smallest controllable singular value fell below the rank tolerance:
    S was built on a 4-dimensional subspace that is not A-invariant (defect 2.2e-4), 28 % off
    the right one, and accepted. Now refused, naming the cause; 0.2–5 ms build as before."""
    from fincontroller.control.registry import build_fin_servo
    from fincontroller.controller_config import load_controller_config

    def build(ts: str) -> object:
        cfg = load_controller_config(overrides=[f"fin_loop_period_s={ts}", "base_tick_s=0.0001"])
        return build_fin_servo("mpc", cfg)

    build("0.0002")
    with pytest.raises(ValueError, match=r"controllable subspace .* could not be found reliably"):
        build("0.0001")
