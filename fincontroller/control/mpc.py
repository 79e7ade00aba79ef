"""Condensed incremental MPC with disturbance compensation (eq. 23–29, 34–38).

Decision vector η = [ū_0 … ū_{N−1}, v̄_0 … v̄_{N−1}] (eq. 24): swashplate increments ū and the
"simulated disturbance" increments v̄ that enter the prediction through D̄. The stacked
prediction X = A_M·x̄(k) + B_M·ū + D_M·v̄ (eq. 25) gives the QP

    min ½ ηᵀHη + gᵀη   s.t.  l ≤ L·η ≤ u,

with H = ΓᵀWΓ + diag(R_M, P_M), Γ = [B_M, D_M], W = diag(Q̄, …, Q̄, S), Q̄ = C̄ᵀQC̄. The stage
cost is written on the incremental state deviation x̄ − x̄_r, where the reference incremental
state x̄_r is built from the planner preview (eq. 26) so that C̄·x̄_r = [α*_fr, ω*_fr]; this
equals ‖E‖²_Q of eq. 23 and lets the terminal cost use the state-space Riccati solution S.
This is the paper's QP; :class:`CondensedMpc` solves it exactly reduced to N variables
σ = ū + ṽ (its docstring): H_σ and the constraint rows depend only on the configuration and
are built once; per step only g = G_x·x̄(k) + G_r·X_r and the bounds change, written into
preallocated buffers.

Applied increment (eq. 27, 29, 36): w_0 = ū*_0 + μ,  μ = Φ(v̄*_0 − d̂),  Φ = (B̄ᵀB̄)⁻¹B̄ᵀD̄,
with d̂ the increment of the ESO's disturbance estimate. For conditioning, the second half of η
is held in swashplate-equivalent units ṽ = Φ·v̄ (a change of variables: it enters the
prediction through D̄/Φ = B̄, and its weight is P̃ = P/Φ², configured directly as ``p``).
When the model carries the swashplate loop as a first-order lag (the input is then the
set-point, which reaches x3 only through the lag), eq. 29 gives Φ = 0; Φ is then the static
equivalent 1/K_fb passed in by the caller, and ṽ still enters through B̄ — the actuator that
actually applies μ — so that prediction and applied move agree.
Constraints on the applied move: magnitude α_sL ≤ u(k−1) + Σ_{i≤j} w_i ≤ α_sU (eq. 34,
37) and increment ᾱ_sL ≤ w_j ≤ ᾱ_sU (eq. 35, 38). The −Φd̂ term enters the first move only
(future disturbance increments are predicted to be zero); eq. 38 as typeset adds it to every
row, which would let every future move exceed the rate limit by the current increment.

Terminal weight. With y = [α, α̇] the incremental state has one component more than degrees
of freedom: a combination w = ℓᵀx̄ (Euler: Δx1 − Ts·y2; zero-order hold: ≈ Δx1 − Ts·y2 −
(Ts/2)·Δx2) is invariant under Ā and not reachable from the inputs, so (Ā, B̄) is not
stabilisable and the Riccati equation of eq. 23 has no stabilising solution on the full
state. We solve it on the controllable subspace (Kalman decomposition) and set S = 0 along
the uncontrollable direction; :func:`terminal_weight` verifies the result (closed-loop
spectral radius < 1, Riccati residual). The law builds x̄(k) and the reference states with
Δx1 = Ts·y2, which is w = 0 for the Euler model (see eso_mpc for the zero-order-hold case).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import accumulate

import numpy as np
import scipy.linalg

from fincontroller.control.model import LinearModel


@dataclass(frozen=True, slots=True)
class TerminalWeight:
    """Riccati terminal weight S and what was checked about it."""

    s: np.ndarray
    controllable_dim: int
    closed_loop_radius: float
    riccati_residual: float


def controllable_basis(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis (columns) of the controllable subspace of (A, B)."""
    n = a.shape[0]
    blocks = [b]
    for _ in range(n - 1):
        blocks.append(a @ blocks[-1])
    k = np.hstack(blocks)
    u, sv, _ = np.linalg.svd(k)
    rank = int(np.sum(sv > tol * sv[0]))
    return u[:, :rank]


#: the closed-loop spectral radius of the terminal weight's gain must stay below 1 − this
STABILITY_MARGIN = 1e-6
#: largest ‖AT − T(TᵀAT)‖ (relative to ‖A‖) of the controllable basis T still taken as
#: invariant; rounding gives ~1e-15, a misjudged rank 1e-4 (Ts = 0.1 ms)
INVARIANCE_TOL = 1e-9


def terminal_weight(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> TerminalWeight:
    """S of S = AᵀSA + Q − AᵀSB(R + BᵀSB)⁻¹BᵀSA on the stabilisable part, verified."""
    t = controllable_basis(a, b)
    # A controllable subspace is A-invariant; if rounding hid one of its directions (a rank
    # misjudged, e.g. at a very short Ts), the basis is not, and S would be built on the
    # wrong subspace: refuse instead.
    defect = float(np.max(np.abs(a @ t - t @ (t.T @ a @ t)), initial=0.0))
    if defect > INVARIANCE_TOL * max(1.0, float(np.max(np.abs(a)))):
        raise ValueError(
            f"the controllable subspace of the model (dimension {t.shape[1]} of "
            f"{a.shape[0]}) could not be found reliably (A-invariance defect {defect:.2e}); "
            "is the fin-loop period very short?"
        )
    ac = t.T @ a @ t
    bc = t.T @ b
    qc = t.T @ q @ t
    sc = scipy.linalg.solve_discrete_are(ac, bc, qc, r)
    sc = 0.5 * (sc + sc.T)
    gain = np.linalg.solve(r + bc.T @ sc @ bc, bc.T @ sc @ ac)
    radius = float(np.max(np.abs(np.linalg.eigvals(ac - bc @ gain))))
    resid = ac.T @ sc @ ac + qc - ac.T @ sc @ bc @ gain - sc
    rel = float(np.max(np.abs(resid)) / max(1.0, float(np.max(np.abs(sc)))))
    if not radius < 1.0 - STABILITY_MARGIN:
        # (a radius of 1 to rounding, e.g. a weight that leaves a mode out of the cost, is no
        # stabilising solution either)
        raise ValueError(f"Riccati terminal weight is not stabilising (radius {radius:.12f})")
    if rel > 1e-6:
        raise ValueError(f"Riccati equation not solved accurately (residual {rel:.2e})")
    s = t @ sc @ t.T
    return TerminalWeight(0.5 * (s + s.T), t.shape[1], radius, rel)


@dataclass(frozen=True, slots=True)
class MpcSpec:
    """Horizon, weights (eq. 23) and swashplate limits (eq. 34–35), SI units."""

    horizon: int
    q_angle: float
    q_rate: float
    r: float  # R, per rad² of swashplate increment
    p: float  # P̃ = P/Φ², per rad² of swashplate-equivalent disturbance increment Φ·v̄
    u_min: float
    u_max: float
    du_min: float
    du_max: float


class CondensedMpc:
    """The QP of eq. 25 for one configuration, reduced exactly to N variables.

    The paper's decision vector η = [ū; ṽ] ∈ R²ᴺ (eq. 24) enters the prediction and every
    constraint only through the sums σ_j = ū_j + ṽ_j (ṽ acts through B̄, like ū), while its
    cost adds ½R‖ū‖² + ½P̃‖ṽ‖². For a given σ the best split is ū = P̃/(R+P̃)·σ,
    ṽ = R/(R+P̃)·σ with cost ½ρ‖σ‖², ρ = R·P̃/(R+P̃); so the QP of eq. 25 equals

        min ½σᵀH_σσ + gᵀσ,  H_σ = B_MᵀWB_M + ρI,  g = B_MᵀW(A_M·x̄ − X_r),
        s.t. l ≤ T·σ ≤ u (magnitude, eq. 37; T lower-triangular ones),
             l_box ≤ σ ≤ u_box (increment, eq. 38, simple bounds),

    half the variables and simple bounds instead of 2N general rows. Its solution maps back
    to η* = [P̃/(R+P̃)·σ*; R/(R+P̃)·σ*] (:meth:`eta_of`); the paper's full H_η, L_η are kept
    (``H_eta``, ``L_eta``, :meth:`eta_problem`) so that tests and the benchmark's reference
    solve the unreduced QP and check the reduction. H_σ and T depend only on the
    configuration and are built once; per step only g and the bounds change, written into
    preallocated buffers (the bounds as [box; rows], the layout DAQP takes directly).
    """

    def __init__(self, model: LinearModel, spec: MpcSpec, phi: float | None = None) -> None:
        n = spec.horizon
        if n < 1:
            raise ValueError("horizon must be at least 1")
        if not (spec.u_min < spec.u_max and spec.du_min < spec.du_max):
            raise ValueError("swashplate limits must have min < max")
        a, b, d, c = model.a, model.b, model.d, model.c
        nx = a.shape[0]
        self.spec = spec
        self.n = n
        self.nx = nx
        if phi is None:
            phi = float(np.linalg.solve(b.T @ b, b.T @ d)[0, 0])  # Φ of eq. 29/36
        if not (math.isfinite(phi) and phi > 0.0):
            raise ValueError("Φ must be positive (the input must be able to cancel d)")
        self.phi = phi
        q = np.diag([spec.q_angle, spec.q_rate])
        qbar = c.T @ q @ c
        rn = np.diag([spec.r, spec.p])  # R_n of eq. 41
        self.terminal = terminal_weight(a, np.hstack([b, b]), qbar, rn)
        # Prediction matrices of eq. 25 (D_M = B_M: ṽ = Φ·v̄ acts like the input, D̄/Φ = B̄).
        apow = [np.eye(nx)]
        for _ in range(n):
            apow.append(a @ apow[-1])
        a_m = np.vstack(apow[1:])
        b_m = np.zeros((n * nx, n))
        for i in range(n):
            for j in range(i + 1):
                b_m[i * nx : (i + 1) * nx, j] = (apow[i - j] @ b)[:, 0]
        w = np.zeros((n * nx, n * nx))
        for i in range(n - 1):
            w[i * nx : (i + 1) * nx, i * nx : (i + 1) * nx] = qbar
        w[(n - 1) * nx :, (n - 1) * nx :] = self.terminal.s
        m = b_m.T @ w @ b_m
        self.split_u = spec.p / (spec.r + spec.p)  # ū = split_u·σ, ṽ = (1 − split_u)·σ
        rho = spec.r * spec.p / (spec.r + spec.p)
        h = m + rho * np.eye(n)
        self.H = np.ascontiguousarray(0.5 * (h + h.T))
        # g = G·[x̄; X_r] with G = [B_MᵀW·A_M, −B_MᵀW]
        self.G = np.ascontiguousarray(np.hstack([b_m.T @ w @ a_m, -b_m.T @ w]))
        cho = scipy.linalg.cho_factor(self.H)
        self.K_unc = np.ascontiguousarray(-scipy.linalg.cho_solve(cho, np.eye(n)))
        self.T = np.ascontiguousarray(np.tril(np.ones((n, n))))  # magnitude rows (eq. 37)
        # The paper's unreduced QP (eq. 24, 25, 37, 38), for tests and the reference solver.
        hm = np.block([[m + spec.r * np.eye(n), m], [m, m + spec.p * np.eye(n)]])
        self.H_eta = 0.5 * (hm + hm.T)
        eye = np.eye(n)
        self.L_eta = np.block([[self.T, self.T], [eye, eye]])
        # Per-step buffers; bounds stored as [box (increment); rows (magnitude)].
        self.g = np.zeros(n)
        self.lo = np.zeros(2 * n)
        self.hi = np.zeros(2 * n)
        self.l_box, self.l = self.lo[:n], self.lo[n:]
        self.u_box, self.u = self.hi[:n], self.hi[n:]
        self._bounds(0.0, 0.0, 1.0)

    @property
    def n_var(self) -> int:
        return self.n

    def update(
        self,
        xbar: np.ndarray,
        xref: np.ndarray,
        u_prev: float,
        dhat: float,
        scale: float = 1.0,
    ) -> None:
        """Write g (from x̄(k) and the stacked reference X_r) and the bounds for this step.

        ``scale`` multiplies the swashplate limits for this step (the law's kinematic input
        transformation widens them by 1/cos α); H and T never change. For set-up and tests:
        it stacks [x̄; X_r] in a new array; the law keeps them stacked and calls
        :meth:`update_stacked`.
        """
        self.update_stacked(np.concatenate([xbar, xref]), u_prev, dhat, scale)

    def update_stacked(self, z: np.ndarray, u_prev: float, dhat: float, scale: float = 1.0) -> None:
        """As :meth:`update` with x̄ and X_r stacked in one vector z = [x̄; X_r]."""
        np.dot(self.G, z, out=self.g)
        self._bounds(u_prev, dhat, scale)

    def _bounds(self, u_prev: float, dhat: float, scale: float) -> None:
        """Store this step's bounds as scalars; the arrays are written only for a solve.

        Rows (eq. 37): α_sL − u(k−1) + Φd̂ ≤ Σ_{i≤j} σ_i ≤ α_sU − u(k−1) + Φd̂, the same for
        every j; box (eq. 38): ᾱ_sL ≤ σ_j ≤ ᾱ_sU, shifted by Φd̂ for j = 0 only.
        """
        s = self.spec
        shift = self.phi * dhat
        self._row_lo = s.u_min * scale - u_prev + shift
        self._row_hi = s.u_max * scale - u_prev + shift
        self._box_lo = box_lo = s.du_min * scale
        self._box_hi = box_hi = s.du_max * scale
        self._box0_lo = box_lo + shift  # the first move's box, shared by bounds and violation
        self._box0_hi = box_hi + shift

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """This step's bounds as the arrays (lo, hi) = ([box; rows], [box; rows])."""
        lo, hi = self.lo, self.hi
        self.l.fill(self._row_lo)
        self.u.fill(self._row_hi)
        self.l_box.fill(self._box_lo)
        self.u_box.fill(self._box_hi)
        lo[0] = self._box0_lo
        hi[0] = self._box0_hi
        return lo, hi

    def unconstrained(self, out: np.ndarray) -> None:
        """σ = −H_σ⁻¹g, the closed-form optimum when no constraint binds."""
        np.dot(self.K_unc, self.g, out=out)

    def violation(self, sigma: np.ndarray) -> float:
        """Largest constraint violation of σ (≤ 0 when feasible), inf if σ is not finite.

        Uses the scalar bounds of :meth:`_bounds` (every row has the same bounds, every box
        bound but the first too): one running sum, then the extremes, all over Python floats
        (for ~20 floats cheaper than numpy's calls; the running sum adds in the same order
        as ``np.add.accumulate``).
        """
        s = sigma.tolist()
        t = list(accumulate(s))  # T·σ
        s0 = s[0]
        rest = s[1:]
        a = max(t) - self._row_hi
        b = self._row_lo - min(t)
        c = s0 - self._box0_hi
        d = self._box0_lo - s0
        e = max(rest) - self._box_hi if rest else -math.inf
        f = self._box_lo - min(rest) if rest else -math.inf
        fin = math.isfinite
        # Builtin max/min can pass over a NaN, so σ's finiteness is read from the last running
        # sum: once a partial sum is NaN or ±inf, all later ones are (also if the sum overflows).
        if not (fin(t[-1]) and fin(a) and fin(b) and fin(c) and fin(d)):
            return math.inf
        return max(a, b, c, d, e, f)

    def first_move(self, sigma: np.ndarray, dhat: float) -> float:
        """w_0 = ū*_0 + Φ(v̄*_0 − d̂) = σ*_0 − Φd̂ (eq. 27, 29)."""
        return sigma.item(0) - self.phi * dhat

    def eta_of(self, sigma: np.ndarray) -> np.ndarray:
        """η = [ū; ṽ] of eq. 24 for the reduced solution σ (a new array; not for the loop)."""
        k = self.split_u
        return np.concatenate([k * sigma, (1.0 - k) * sigma])

    def eta_problem(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(g_η, l_η, u_η) of the unreduced QP for this step's data: l_η ≤ L_η·η ≤ u_η."""
        return self.eta_problem_of(self.g, *self.bounds())

    def eta_problem_of(
        self, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`eta_problem` for a recorded reduced problem (g, [box; rows] bounds)."""
        n = self.n
        return (
            np.concatenate([g, g]),
            np.concatenate([lo[n:], lo[:n]]),
            np.concatenate([hi[n:], hi[:n]]),
        )


class MpcSolver:
    """One constrained MPC solve per step: skip, solve, check, or fall back — never raise.

    1. The unconstrained optimum σ = −H_σ⁻¹g is computed; if it satisfies every constraint it
       is the QP's solution and the QP is skipped.
    2. Otherwise the backend solves (warm). Its answer is accepted only when it reports
       optimality *and* is finite *and* violates no constraint by more than ``feas_tol``.
    3. A failed, over-budget (iteration cap) or rejected solve falls back to the
       unconstrained σ, whose first move the caller clips to the limits; it is counted.

    ``eta`` holds the accepted σ (the reduced decision vector; :meth:`CondensedMpc.eta_of`
    gives the paper's η).
    """

    __slots__ = (
        "backend",
        "eta",
        "eta_unc",
        "failures_in_row",
        "fallbacks",
        "feas_tol",
        "iterations",
        "last_fallback",
        "mpc",
        "skipped",
        "solves",
    )

    def __init__(self, mpc: CondensedMpc, backend: object, feas_tol: float = 1e-7) -> None:
        self.mpc = mpc
        self.backend = backend
        self.feas_tol = feas_tol
        nv = mpc.n_var
        self.eta = np.zeros(nv)
        self.eta_unc = np.zeros(nv)
        self.iterations = 0
        self.skipped = False
        self.last_fallback = False
        self.solves = 0
        self.fallbacks = 0
        self.failures_in_row = 0

    def solve(self) -> bool:
        """Solve the QP prepared by ``mpc.update``; True unless the fallback was taken."""
        mpc = self.mpc
        mpc.unconstrained(self.eta_unc)
        self.iterations = 0
        violation = mpc.violation(self.eta_unc)
        if not math.isfinite(violation):  # a non-finite gradient: never hand it to the solver
            self.eta[:] = self.eta_unc  # non-finite: the law applies no move (its own check)
            self.skipped = False
            self.fallbacks += 1
            self.failures_in_row += 1
            self.last_fallback = True
            return False
        if violation <= self.feas_tol:
            self.eta[:] = self.eta_unc
            self.skipped = True
            self.last_fallback = False
            self.failures_in_row = 0
            return True
        self.skipped = False
        self.solves += 1
        try:
            be = self.backend
            lo, hi = mpc.bounds()
            ok = bool(be.solve(mpc.g, lo, hi))  # type: ignore[attr-defined]
            self.iterations = int(be.iterations)  # type: ignore[attr-defined]
            x = be.x  # type: ignore[attr-defined]
            ok = ok and mpc.violation(x) <= self.feas_tol
        except Exception:  # a solver failure never raises into the loop
            ok = False
        if ok:
            self.eta[:] = x
            self.failures_in_row = 0
            self.last_fallback = False
            return True
        self.eta[:] = self.eta_unc
        self.fallbacks += 1
        self.failures_in_row += 1
        self.last_fallback = True
        return False
