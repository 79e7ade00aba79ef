"""QP solver backends for the condensed MPC.

The problem (see :class:`~fincontroller.control.mpc.CondensedMpc`)::

    min ½xᵀHx + gᵀx   s.t.   lo[:n] ≤ x ≤ hi[:n]        (simple bounds, n = len(x))
                             lo[n:] ≤ C·x ≤ hi[n:]       (general rows)

H and C are fixed per configuration; each step passes only g, lo, hi (the bounds stacked as
[box; rows], the layout DAQP takes directly). A backend's :meth:`~QpBackend.solve` fills
``x`` and ``iterations`` and returns whether the solver reported an optimal solution; the
caller still checks the result (constraint residual, finiteness) and owns the fallback.
Backends:

* ``proxqp``: ``proxsuite.proxqp.dense.QP`` with its box-constraint mode, initialised once,
  warm-started from the previous result, hardened as measured in the design notes §7:
  ``solve()`` right after ``init()`` (an ``update()`` before the first solve crashes),
  duality-gap stopping test, ``mu_in`` reset on every ``update()``, infeasibility tolerances
  at 1e-14 (the test at inner iteration 0 otherwise reports false infeasibility), capped outer
  and inner iterations, and ``refinement_steps`` iterative-refinement steps per linear solve
  (ProxQP's default 10 cost time without changing an answer on this QP: docs/benchmarks.md).
* ``daqp``: DAQP's dual active-set ``daqp.Model`` (set up once, ``update`` + ``solve``, which
  keeps the previous working set as warm start), simple bounds handled as such.

:class:`QuadprogReference` (an independent exact solver) is only for tests and the
benchmark; quadprog is not a runtime dependency.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True, slots=True)
class QpSettings:
    """Solver settings shared by the backends (each uses the ones that apply to it)."""

    eps_abs: float = 1e-9
    eps_duality_gap: float = 1e-9
    max_iter: int = 200
    max_iter_in: int = 200
    mu_in: float = 1e-2
    refinement_steps: int = 2


class QpBackend(Protocol):
    """A warm-startable dense QP solver with fixed H and C, simple bounds and general rows."""

    name: str
    x: np.ndarray
    iterations: int

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Solve with new g and bounds [box; rows]; fill ``x``; True when reported optimal."""
        ...


class ProxQpBackend:
    """``proxsuite.proxqp.dense.QP`` (box mode), warm-started and hardened (design notes §7).

    A result that is not finite (e.g. after a gradient of ~1e300 from an absurd estimate)
    would warm-start, and corrupt, every later solve; the next solve then builds the QP
    afresh from H and C (an allocation, on this failure path only) and solves cold.
    """

    name = "proxqp"

    def __init__(
        self,
        h: np.ndarray,
        c: np.ndarray,
        g: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        settings: QpSettings,
    ) -> None:
        self._h, self._c, self._settings = h.copy(), c.copy(), settings
        self._n = h.shape[0]
        self._mu_in = settings.mu_in
        self.x = np.zeros(self._n)
        self.iterations = 0
        self.rebuilds = 0  # QPs built afresh after a non-finite result
        self._qp: Any = self._build(g, lo, hi)

    def _build(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Any:
        """A new QP on (H, C) with gradient ``g`` and bounds, solved once (cold)."""
        from proxsuite import proxqp

        settings, n = self._settings, self._n
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        qp = proxqp.dense.QP(n, 0, self._c.shape[0], True)  # box_constraints: bounds on x
        s = qp.settings
        s.eps_abs = settings.eps_abs
        s.eps_rel = 0.0
        s.check_duality_gap = True
        s.eps_duality_gap_abs = settings.eps_duality_gap
        s.eps_duality_gap_rel = 0.0
        s.eps_primal_inf = 1e-14
        s.eps_dual_inf = 1e-14
        s.max_iter = settings.max_iter
        s.max_iter_in = settings.max_iter_in
        s.nb_iterative_refinement = settings.refinement_steps
        s.compute_timings = False
        s.verbose = False
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(self._h, g, None, None, self._c, lo[n:], hi[n:], lo[:n], hi[:n])
        qp.solve()  # before any update(): update-before-solve segfaults in warm-start mode
        return qp

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        n = self._n
        if self._qp is None:  # the last result was not finite: a fresh QP, solved cold
            self.rebuilds += 1
            self._qp = qp = self._build(g, lo, hi)
        else:
            qp = self._qp
            qp.update(g=g, l=lo[n:], u=hi[n:], l_box=lo[:n], u_box=hi[:n], mu_in=self._mu_in)
            qp.solve()
        res = qp.results
        self.iterations = int(res.info.iter)
        self.x[:] = res.x
        if not np.isfinite(self.x).all():
            self._qp = None  # its warm start would carry this into every later solve
            return False
        return res.info.status == self._solved


class DaqpBackend:
    """DAQP dual active-set solver (``daqp.Model``), warm-started by its working set."""

    name = "daqp"

    def __init__(
        self,
        h: np.ndarray,
        c: np.ndarray,
        g: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        settings: QpSettings,
    ) -> None:
        import daqp

        self._model = daqp.Model()
        # bounds longer than C's rows: DAQP takes the first len − rows(C) as simple bounds
        self._model.setup(
            np.ascontiguousarray(h, dtype=float),
            np.array(g, dtype=float),
            np.ascontiguousarray(c, dtype=float),
            np.array(hi, dtype=float),
            np.array(lo, dtype=float),
            np.zeros(len(lo), dtype=np.int32),
        )
        self._model.settings = {"iter_limit": int(settings.max_iter)}
        self.x = np.zeros(h.shape[0])
        self.iterations = 0

    def solve(self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        m = self._model
        if m.update(f=g, bupper=hi, blower=lo) < 0:
            return False
        x, _fval, exitflag, info = m.solve()
        self.iterations = info["iterations"]
        self.x = x  # Model.solve returns a new array each call: kept, not copied again
        return exitflag == 1


class QuadprogReference:
    """quadprog (Goldfarb–Idnani, exact active set), cold: the reference for tests/bench.

    Solves min ½xᵀHx + gᵀx s.t. l ≤ L·x ≤ u with general rows only (no box split), so that
    it can take the paper's unreduced QP.
    """

    name = "quadprog"

    def __init__(self, h: np.ndarray, lmat: np.ndarray) -> None:
        import quadprog

        self._solve = quadprog.solve_qp
        self._h = np.array(h, dtype=float)
        self._ct = np.ascontiguousarray(np.vstack([lmat, -lmat]).T)
        self.x = np.zeros(h.shape[0])
        self.iterations = 0

    def solve(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
        b = np.concatenate([lb, -ub])
        try:
            sol = self._solve(self._h, -np.asarray(g, dtype=float), self._ct, b, 0)
        except ValueError:
            return False
        self.x[:] = sol[0]
        self.iterations = int(sol[3][0])
        return True


BACKENDS = ("proxqp", "daqp")


def make_backend(
    name: str,
    h: np.ndarray,
    c: np.ndarray,
    g: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    settings: QpSettings,
) -> QpBackend:
    """The backend called ``name`` (``proxqp`` or ``daqp``), set up once for H and C."""
    if name == "proxqp":
        return ProxQpBackend(h, c, g, lo, hi, settings)
    if name == "daqp":
        return DaqpBackend(h, c, g, lo, hi, settings)
    raise ValueError(f"unknown QP backend {name!r} (available: {', '.join(BACKENDS)})")
