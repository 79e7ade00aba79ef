"""Nonlinear extended state observer (eq. 30–32).

Estimates the fin rate x2, acceleration x3 and the lumped disturbance d of the model of
eq. 17 (ẋ3 = f1(x) + K_fb·u + d, f1 = −a3·x3 − a2·x2) from the fin angle x1 alone, fed the
swashplate angle actually applied (measured and saturated), not the commanded one.

Reading of eq. 30's θ scaling. The typesetting puts x̂2 (and x̂3) inside the division by θ²
(θ); that would scale the model itself and cannot converge. We read the division as acting on
the correction term only::

    e      = x1 − x̂1,      E = θ³·e
    x̂1⁺ = x̂1 + Ts·(x̂2 + k_o1·g1(E)/θ²)
    x̂2⁺ = x̂2 + Ts·(x̂3 + k_o2·g2(E)/θ)
    x̂3⁺ = x̂3 + Ts·(d̂ + f1(x̂) + k_o3·g3(E) + K_fb·u)
    d̂⁺  = d̂  + Ts·θ·k_o4·g4(E)

In the linear zone of fal (|E| ≤ λ, g_i(E) = E·λ^(α_i−1)) the correction gains are
c_i = k_oi·θ^i·λ^(α_i−1): with λ = 1 the correction alone is θ-scaled M_K (eq. 31), whose
polynomial s⁴ + k_o1θ s³ + k_o2θ² s² + k_o3θ³ s + k_o4θ⁴ has the roots θ × the eigenvalues of
M_K, Hurwitz by choice of k_oi (the standard bandwidth scaling). The error dynamics also
contain the model's own terms a2, a3 (f1 of eq. 17), so their roots are not these: with the
defaults (θ = 40, k_o = [4, 6, 4, 1], a2 = 3333 s⁻², i.e. √a2 = 57.7 rad/s) they are −107,
−26.9 ± 81.4j and −3.2 rad/s, not four at −40. Outside
the linear zone fal's exponents α_i = iγ − (i−1) make the correction homogeneous of negative
degree (finite-time convergence for γ close to 1). :attr:`NonlinearEso.error_matrix` is the full
linear-zone error map including the model terms a2, a3; the constructor refuses gains for which
it is not Hurwitz, or its Euler discretisation (eq. 30 as one step, :meth:`update`) or the
predict-then-correct form used by the law (:meth:`predict` + :meth:`correct`) is not Schur
stable. The model part of the prediction is Euler, as eq. 30 is printed, or optionally the
exact zero-order-hold transition of the same linear model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import scipy.linalg


def fal(e: float, alpha: float, delta: float) -> float:
    """fal(e, α, δ) of eq. 32: linear e/δ^(1−α) inside |e| ≤ δ, |e|^α·sign(e) outside.

    Continuous at |e| = δ (both branches give δ^α). ``alpha`` must lie in (0, 1] (eq. 32's
    α_i do) and ``delta`` be finite and positive, else ``ValueError``; a NaN ``e`` gives NaN.
    """
    if not (0.0 < alpha <= 1.0 and 0.0 < delta < math.inf):
        raise ValueError(
            f"fal needs 0 < alpha <= 1 and a finite delta > 0 (got {alpha!r}, {delta!r})"
        )
    if abs(e) <= delta:
        return e / delta ** (1.0 - alpha)
    return math.copysign(abs(e) ** alpha, e)


def fal_exponents(gamma: float) -> tuple[float, float, float, float]:
    """α_i = iγ − (i−1) for i = 1…4 (eq. 32), γ ∈ (3/4, 1]."""
    return (gamma, 2.0 * gamma - 1.0, 3.0 * gamma - 2.0, 4.0 * gamma - 3.0)


class NonlinearEso:
    """The observer of eq. 30 for ẋ3 = −a3·x3 − a2·x2 + b·u + d, sampled every ``ts``."""

    __slots__ = (
        "_ad",
        "_alphas",
        "_bd",
        "_k",
        "_lin",
        "a2",
        "a3",
        "b",
        "d",
        "discretisation",
        "gamma",
        "lam",
        "theta",
        "ts",
        "x1",
        "x2",
        "x3",
    )

    def __init__(
        self,
        a2: float,
        a3: float,
        b: float,
        *,
        theta: float,
        k: Sequence[float],
        gamma: float,
        lam: float,
        ts: float,
        discretisation: str = "euler",
    ) -> None:
        if len(k) != 4:
            raise ValueError("k needs four gains k_o1…k_o4")
        if not 0.75 < gamma <= 1.0:
            raise ValueError("gamma must be in (3/4, 1]")
        if not all(0.0 < v < math.inf for v in (theta, lam, ts)):
            raise ValueError(
                f"theta, lambda and ts must be finite and positive (got {theta!r}, {lam!r}, {ts!r})"
            )
        if not all(math.isfinite(v) for v in (*k, a2, a3, b)):
            raise ValueError("the ESO's gains and model coefficients must be finite")
        self.a2, self.a3, self.b = a2, a3, b
        self.theta, self.gamma, self.lam, self.ts = theta, gamma, lam, ts
        self._k = tuple(float(v) for v in k)
        self._alphas = fal_exponents(gamma)
        # λ^(α_i − 1): the linear-zone slope of g_i.
        self._lin = tuple(lam ** (a - 1.0) for a in self._alphas)
        # Model part of the prediction: Euler as eq. 30, or the exact (zero-order hold)
        # transition of the same linear model — the hydraulic mode has ω_h·Ts ≈ 0.3, where
        # Euler's phase and gain errors show up as a spurious disturbance.
        model = np.array(
            [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -a2, -a3, 1.0], [0.0] * 4]
        )
        if discretisation == "euler":
            ad, bd = np.eye(4) + ts * model, np.array([0.0, 0.0, ts * b, 0.0])
        elif discretisation == "zoh":
            big = np.zeros((5, 5))
            big[:4, :4] = model
            big[2, 4] = b
            ex = scipy.linalg.expm(big * ts)
            ad, bd = ex[:4, :4], ex[:4, 4]
        else:
            raise ValueError(f"unknown ESO discretisation {discretisation!r} (euler, zoh)")
        self.discretisation = discretisation
        self._ad = tuple(tuple(float(v) for v in row) for row in ad)
        self._bd = tuple(float(v) for v in bd)
        m = self.error_matrix
        if np.max(np.linalg.eigvals(m).real) >= 0.0:
            raise ValueError("ESO gains give a non-Hurwitz error matrix (eq. 31)")
        if np.max(np.abs(np.linalg.eigvals(np.eye(4) + ts * m))) >= 1.0:
            raise ValueError("ESO gains too high for the sampling period (Euler not stable)")
        # the same gains in the predict-then-correct order used by the law: ε⁺ = (I − L·c)·F·ε
        f = ad
        gains = ts * np.array(self.correction_gains)
        pc = (np.eye(4) - np.outer(gains, [1.0, 0.0, 0.0, 0.0])) @ f
        if np.max(np.abs(np.linalg.eigvals(pc))) >= 1.0:
            raise ValueError("ESO gains unstable in the predict-correct order at this period")
        self.x1 = self.x2 = self.x3 = self.d = 0.0

    @property
    def correction_gains(self) -> tuple[float, float, float, float]:
        """Linear-zone gains c_i = k_oi·θ^i·λ^(α_i−1) on the error e."""
        th = self.theta
        k1, k2, k3, k4 = self._k
        s1, s2, s3, s4 = self._lin
        return (k1 * th * s1, k2 * th**2 * s2, k3 * th**3 * s3, k4 * th**4 * s4)

    @property
    def error_matrix(self) -> np.ndarray:
        """Continuous error dynamics ε̇ = M·ε (ε = x − x̂, linear zone, constant d)."""
        c1, c2, c3, c4 = self.correction_gains
        return np.array(
            [
                [-c1, 1.0, 0.0, 0.0],
                [-c2, 0.0, 1.0, 0.0],
                [-c3, -self.a2, -self.a3, 1.0],
                [-c4, 0.0, 0.0, 0.0],
            ]
        )

    def reset(self, x1: float, u: float = 0.0, x2: float = 0.0) -> None:
        """Start at angle ``x1``, moving steadily at ``x2`` (0: at rest), with the applied
        swashplate ``u``: x̂3 = 0 and d̂ = a2·x2 − b·u, the disturbance that holds that
        steady state in eq. 17 (at rest it balances the swashplate: bumpless)."""
        self.x1 = x1
        self.x2 = x2
        self.x3 = 0.0
        self.d = self.a2 * x2 - self.b * u

    def predict(self, u: float) -> None:
        """The model part of eq. 30 over one period with applied swashplate ``u``."""
        x1, x2, x3, d = self.x1, self.x2, self.x3, self.d
        if self.discretisation == "euler":
            ts = self.ts
            self.x1 = x1 + ts * x2
            self.x2 = x2 + ts * x3
            self.x3 = x3 + ts * (d - self.a3 * x3 - self.a2 * x2 + self.b * u)
            return
        (r0, r1, r2, r3), b = self._ad, self._bd
        self.x1 = r0[0] * x1 + r0[1] * x2 + r0[2] * x3 + r0[3] * d + b[0] * u
        self.x2 = r1[0] * x1 + r1[1] * x2 + r1[2] * x3 + r1[3] * d + b[1] * u
        self.x3 = r2[0] * x1 + r2[1] * x2 + r2[2] * x3 + r2[3] * d + b[2] * u
        self.d = r3[3] * d

    def correct(self, y: float) -> None:
        """The correction part of eq. 30 with measured fin angle ``y``."""
        th = self.theta
        big_e = th * th * th * (y - self.x1)
        lam = self.lam
        k1, k2, k3, k4 = self._k
        if -lam <= big_e <= lam:
            s1, s2, s3, s4 = self._lin
            g1, g2, g3, g4 = big_e * s1, big_e * s2, big_e * s3, big_e * s4
        else:
            a1, a2_, a3_, a4 = self._alphas
            m = abs(big_e)
            sg = 1.0 if big_e > 0.0 else -1.0
            g1, g2, g3, g4 = sg * m**a1, sg * m**a2_, sg * m**a3_, sg * m**a4
        ts = self.ts
        self.x1 += ts * k1 * g1 / (th * th)
        self.x2 += ts * k2 * g2 / th
        self.x3 += ts * k3 * g3
        self.d += ts * th * k4 * g4

    def update(self, y: float, u: float) -> None:
        """One step of eq. 30 as printed (Euler, every state from the old ones at once) with
        measured fin angle ``y`` and applied swashplate ``u``.

        Euler only: with ``discretisation="zoh"`` it raises ``ValueError`` (before, it ran
        the Euler step regardless); the law uses :meth:`predict` + :meth:`correct`, which
        honour the discretisation.
        """
        if self.discretisation != "euler":
            raise ValueError(
                "update() is eq. 30 as printed (Euler); with discretisation 'zoh' use "
                "predict() + correct()"
            )
        th = self.theta
        big_e = th * th * th * (y - self.x1)
        lam = self.lam
        a1, a2_, a3_, a4 = self._alphas
        s1, s2, s3, s4 = self._lin
        k1, k2, k3, k4 = self._k
        if -lam <= big_e <= lam:
            g1 = big_e * s1
            g2 = big_e * s2
            g3 = big_e * s3
            g4 = big_e * s4
        else:
            m = abs(big_e)
            sg = 1.0 if big_e > 0.0 else -1.0
            g1 = sg * m**a1
            g2 = sg * m**a2_
            g3 = sg * m**a3_
            g4 = sg * m**a4
        ts = self.ts
        x1, x2, x3, d = self.x1, self.x2, self.x3, self.d
        f1 = -self.a3 * x3 - self.a2 * x2
        self.x1 = x1 + ts * (x2 + k1 * g1 / (th * th))
        self.x2 = x2 + ts * (x3 + k2 * g2 / th)
        self.x3 = x3 + ts * (d + f1 + k3 * g3 + self.b * u)
        self.d = d + ts * th * k4 * g4
