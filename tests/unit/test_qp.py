"""QP backends agree with an independent exact solver (quadprog) over a closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.eso_mpc import build_eso_mpc, physical_params
from fincontroller.control.model import eq17_coefficients
from fincontroller.control.qp import QpSettings, QuadprogReference, make_backend
from fincontroller.controller_config import load_controller_config


def closed_loop(backend: str, steps: int = 160):
    """The law against its own nominal model (fine Euler), a step that saturates everything;
    every QP the law hands its backend is also solved by quadprog, unreduced (eq. 24)."""
    cfg = load_controller_config()
    law = build_eso_mpc(cfg, backend=backend)
    ref = QuadprogReference(law.mpc.H_eta, law.mpc.L_eta)  # the paper's unreduced QP
    e = eq17_coefficients(physical_params(cfg))
    x = np.zeros(3)
    law.reset(0.0, 0.0)
    diffs, solved = [], 0
    sw = 0.0
    for k in range(steps):
        cmd = math.radians(40.0) if k >= 2 else 0.0
        sp = law.step(cmd, x[0], sw)
        sv = law.solver
        if not sv.skipped:
            assert not sv.last_fallback
            assert ref.solve(*law.mpc.eta_problem())
            diffs.append(np.max(np.abs(law.mpc.eta_of(sv.eta) - ref.x)))
            solved += 1
        for j in range(50):
            if j and j % 10 == 0:  # the base ticks between fin steps, as FinServo gives them
                law.observe(x[0], sw)
            sw += (sp - sw) * 1e-4 / 0.010  # swashplate loop ≈ first-order lag, 10 ms
            x = x + 1e-4 * np.array([x[1], x[2], -e.a3 * x[2] - e.a2 * x[1] + e.b * sw])
    return np.array(diffs), solved


@pytest.mark.parametrize("backend", ["proxqp", "daqp"])
def test_backends_match_quadprog_over_a_closed_loop(backend):
    diffs, solved = closed_loop(backend)
    assert solved >= 20  # the constraints really bound for a good part of the run
    assert diffs.max() <= 1e-6


def test_unknown_backend():
    h = np.eye(2)
    with pytest.raises(ValueError):
        make_backend("osqp", h, h, np.zeros(2), -np.ones(4), np.ones(4), QpSettings())


def test_proxqp_builds_a_fresh_qp_after_a_non_finite_result() -> None:
    """A non-finite answer would warm-start, and corrupt, every later solve: the next solve
    builds the QP afresh (counted) and matches the reference (a mutation review: no unit
    test drove the backend to a non-finite result)."""
    law = build_eso_mpc(load_controller_config(overrides=["mpc.solver.backend=proxqp"]))
    mpc = law.mpc
    n = mpc.n
    be = make_backend("proxqp", mpc.H, mpc.T, np.zeros(n), *mpc.bounds(), QpSettings())
    lo, hi = (a.copy() for a in mpc.bounds())
    g = np.full(n, math.nan)
    be.solve(g, lo, hi)
    assert not np.isfinite(be.x).all() and be.rebuilds == 0
    g = np.linspace(-1.0, 1.0, n) * float(np.abs(mpc.H).max())
    assert be.solve(g, lo, hi) and be.rebuilds == 1
    ref = QuadprogReference(mpc.H, np.vstack([np.eye(n), mpc.T]))
    assert ref.solve(g, lo, hi)
    assert np.max(np.abs(be.x - ref.x)) < 1e-6
