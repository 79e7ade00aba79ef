"""QP solver backends for the condensed MPC: min ½ηᵀHη + gᵀη s.t. l ≤ Lη ≤ u.

H and L are fixed per configuration; each step passes only g, l, u. A backend's
:meth:`~QpBackend.solve` fills ``x`` and ``iterations`` and returns whether the solver
reported an optimal solution; the caller still checks the result (constraint residual,
finiteness) and owns the fallback. Backends:

* ``proxqp``: ``proxsuite.proxqp.dense.QP`` initialised once, warm-started from the previous
  result, hardened as measured in the design notes §7: ``solve()`` right after ``init()``
  (an ``update()`` before the first solve crashes), duality-gap stopping test, ``mu_in`` reset
  on every ``update()``, infeasibility tolerances at 1e-14 (the test at inner iteration 0
  otherwise reports false infeasibility), capped outer and inner iterations.
* ``daqp``: DAQP's dual active-set ``daqp.Model`` (set up once, ``update`` + ``solve``, which
  keeps the previous working set as warm start).

quadprog is only the independent reference for tests and the benchmark (see
``fincontroller.bench.step``); it is not a runtime dependency.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True, slots=True)
class QpSettings:
    """Solver settings shared by the backends (each uses the ones that apply to it)."""

    eps_abs: float = 1e-9
    eps_duality_gap: float = 1e-9
    max_iter: int = 200
    max_iter_in: int = 200
    mu_in: float = 1e-2


class QpBackend(Protocol):
    """A warm-startable dense QP solver with fixed H and L."""

    name: str
    x: np.ndarray
    iterations: int

    def solve(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
        """Solve with new g, l, u; fill ``x``; True when the solver reports optimality."""
        ...


class ProxQpBackend:
    """``proxsuite.proxqp.dense.QP``, warm-started and hardened (design notes §7)."""

    name = "proxqp"

    def __init__(
        self,
        h: np.ndarray,
        lmat: np.ndarray,
        g: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        settings: QpSettings,
    ) -> None:
        from proxsuite import proxqp

        n = h.shape[0]
        m = lmat.shape[0]
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        qp = proxqp.dense.QP(n, 0, m)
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
        s.compute_timings = False
        s.verbose = False
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.init(h, g, None, None, lmat, lb, ub)
        qp.solve()  # before any update(): update-before-solve segfaults in warm-start mode
        self._qp = qp
        self._mu_in = settings.mu_in
        self.x = np.zeros(n)
        self.iterations = 0

    def solve(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
        qp = self._qp
        qp.update(g=g, l=lb, u=ub, mu_in=self._mu_in)
        qp.solve()
        res = qp.results
        self.iterations = int(res.info.iter)
        self.x[:] = res.x
        return res.info.status == self._solved


class DaqpBackend:
    """DAQP dual active-set solver (``daqp.Model``), warm-started by its working set."""

    name = "daqp"

    def __init__(
        self,
        h: np.ndarray,
        lmat: np.ndarray,
        g: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        settings: QpSettings,
    ) -> None:
        import daqp

        n = h.shape[0]
        m = lmat.shape[0]
        self._model = daqp.Model()
        self._model.setup(
            np.ascontiguousarray(h, dtype=float),
            np.array(g, dtype=float),
            np.ascontiguousarray(lmat, dtype=float),
            np.array(ub, dtype=float),
            np.array(lb, dtype=float),
            np.zeros(m, dtype=np.int32),
        )
        self._model.settings = {"iter_limit": int(settings.max_iter)}
        self.x = np.zeros(n)
        self.iterations = 0

    def solve(self, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
        m = self._model
        if m.update(f=g, bupper=ub, blower=lb) < 0:
            return False
        x, _fval, exitflag, info = m.solve()
        self.iterations = int(info["iterations"])
        self.x[:] = x
        return exitflag == 1


class QuadprogReference:
    """quadprog (Goldfarb–Idnani, exact active set), cold: the reference for tests/bench."""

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
    lmat: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    settings: QpSettings,
) -> QpBackend:
    """The backend called ``name`` (``proxqp`` or ``daqp``), set up once for H and L."""
    if name == "proxqp":
        return ProxQpBackend(h, lmat, g, lb, ub, settings)
    if name == "daqp":
        return DaqpBackend(h, lmat, g, lb, ub, settings)
    raise ValueError(f"unknown QP backend {name!r} (available: {', '.join(BACKENDS)})")
