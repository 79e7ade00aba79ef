"""CondensedMpc.violation against the constraints written out (eq. 37, 38), incl. non-finite σ."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.control.mpc import CondensedMpc
from fincontroller.controller_config import load_controller_config


@pytest.fixture(scope="module")
def mpc() -> CondensedMpc:
    """The MPC of the default controller configuration (lagged model, N = 20)."""
    return build_eso_mpc(load_controller_config()).mpc


def literal_violation(
    mpc: CondensedMpc, sigma: np.ndarray, u_prev: float, dhat: float, scale: float
) -> float:
    """The limits of eq. 37–38 written out from the spec, not from the law's bound arrays
    (which ``violation`` shares): with σ = ū + ṽ and the compensation Φd̂ taken off the
    first move, the swashplate applied j steps ahead is u(k−1) + Σ_{i≤j} σ_i − Φd̂ and its
    increments are σ_0 − Φd̂, σ_1, σ_2, …; both within the spec's limits × ``scale``."""
    sp = mpc.spec
    shift = mpc.phi * dhat
    applied = u_prev + np.cumsum(sigma) - shift
    moves = sigma.copy()
    moves[0] -= shift
    return float(
        max(
            np.max(applied - sp.u_max * scale),
            np.max(sp.u_min * scale - applied),
            np.max(moves - sp.du_max * scale),
            np.max(sp.du_min * scale - moves),
        )
    )


def test_equals_the_constraints_written_out(mpc: CondensedMpc) -> None:
    rng = np.random.default_rng(3)
    for _ in range(2000):
        u_prev = rng.uniform(mpc.spec.u_min, mpc.spec.u_max)
        dhat = rng.normal(scale=2.0)
        scale = rng.uniform(1.0, 1.4)
        mpc.update(np.zeros(mpc.nx), np.zeros(mpc.n * mpc.nx), u_prev, dhat, scale)
        sigma = rng.normal(scale=mpc.spec.du_max * rng.choice([0.1, 1.0, 3.0]), size=mpc.n)
        expected = literal_violation(mpc, sigma, u_prev, dhat, scale)
        assert mpc.violation(sigma) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", [0, 1, 7, 19])
def test_non_finite_sigma_anywhere_is_infinitely_violating(mpc, bad, where) -> None:
    mpc.update(np.zeros(mpc.nx), np.zeros(mpc.n * mpc.nx), 0.0, 0.0)
    sigma = np.zeros(mpc.n)
    sigma[where] = bad
    assert mpc.violation(sigma) == math.inf


def test_overflowing_running_sum_is_infinitely_violating(mpc) -> None:
    mpc.update(np.zeros(mpc.nx), np.zeros(mpc.n * mpc.nx), 0.0, 0.0)
    sigma = np.zeros(mpc.n)
    sigma[3:5] = 1e308  # each finite, their sum is not (caught by the row bound's check
    # already: max(T·σ) is inf, so this does not isolate the check on the last running sum,
    # which the NaN cases above do)
    assert mpc.violation(sigma) == math.inf
