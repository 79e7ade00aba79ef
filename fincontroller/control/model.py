"""The controller's own nominal linear model of the fin loop (eq. 17–20).

Built from the physical parameters in the controller configuration (never from the plant
file: the controller must not know the truth model). Derivation, for the symmetric
equivalent cylinder of eq. 11 (two cylinders as a force couple, equivalent area A_e, rocker
radius R, small-angle kinematics y = R·sin α ≈ R·α so K_fa = R):

    J·α̈ = A_e·R·Δp − M_load                      (moment balance, eq. 10/14)
    (V/β)·ṗ_a = +Q − A_e·R·α̇ − C_i·Δp − C_e·p_a   (flow continuity, line A, eq. 8)
    (V/β)·ṗ_b = −Q + A_e·R·α̇ + C_i·Δp − C_e·p_b   (line B)

In the closed circuit both lines are compressible (the low side is not held at the charge
pressure while the fin decelerates or oscillates), so subtracting gives the symmetric
equivalent of eq. 11 for the load pressure Δp = p_a − p_b with half the per-line volume:

    (V/(2β))·Δṗ = K_q·α_s − A_e·R·α̇ − C·Δp

with K_q = Q_max/α_s,max (pump flow per rad of swashplate, eq. 9) and C the leakage (taken
as the configured total; its internal/external split is not known to the controller).
With κ = 2β/V and x = [α, α̇, α̈]:

    ẋ3 = −a3·x3 − a2·x2 + K_fb·α_s + d,          (eq. 17)
    a3 = C·κ + b/J,   a2 = ((A_e·R)² + b·C)·κ/J,   K_fb = A_e·R·K_q·κ/J,
    d  = −(Ṁ_load + C·κ·M_load)/J                (lumped disturbance)

(with one compressible line, eq. 11 as printed, κ would be β/V and the hydraulic natural
frequency √a2 a factor √2 lower than the closed circuit's).

where b is an optional viscous coefficient [N·m·s/rad]. Discretised by forward Euler
(eq. 19, the paper's choice) or, optionally, zero-order hold, and put in incremental form
(eq. 20) with the output y = [α, α̇] (so that the tracking error E of eq. 23 is C̄·x̄ − r):

    x̄ = [x(k) − x(k−1); y(k−1)] ∈ R⁵,  Ā = [[A_d, 0], [C_d, I]],  B̄ = [B_d; 0],
    D̄ = [D_d; 0],  C̄ = [C_d, I].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True, slots=True)
class PhysicalParams:
    """Nominal physical parameters of the fin loop, SI units."""

    pump_flow_max_m3_s: float  # Q_max at full swashplate
    swash_full_rad: float  # swashplate angle of full displacement
    area_m2: float  # A_e, equivalent cylinder area of the force couple
    rocker_radius_m: float  # R
    bulk_modulus_pa: float  # β
    line_volume_m3: float  # V, per line
    inertia_kg_m2: float  # J
    leakage_m3_s_pa: float  # C, total
    viscous_n_m_s_rad: float = 0.0  # b

    @property
    def flow_gain(self) -> float:
        """K_q = Q_max/α_s,max [m³/s per rad]."""
        return self.pump_flow_max_m3_s / self.swash_full_rad

    @property
    def displacement_m3_rad(self) -> float:
        """A_e·R: cylinder volume per rad of fin angle."""
        return self.area_m2 * self.rocker_radius_m


@dataclass(frozen=True, slots=True)
class Eq17:
    """Coefficients of eq. 17: ẋ3 = −a3·x3 − a2·x2 + b·u + d."""

    a2: float
    a3: float
    b: float

    @property
    def rate_gain(self) -> float:
        """Steady fin rate per rad of swashplate, b/a2 [1/s]."""
        return self.b / self.a2

    @property
    def hydraulic_frequency_rad_s(self) -> float:
        return math.sqrt(self.a2)

    @property
    def damping_ratio(self) -> float:
        return self.a3 / (2.0 * math.sqrt(self.a2))


def eq17_coefficients(p: PhysicalParams) -> Eq17:
    """a2, a3, K_fb of eq. 17 from the physical parameters (derivation in the module doc)."""
    k = 2.0 * p.bulk_modulus_pa / p.line_volume_m3  # κ = 2β/V, both lines compressible
    ar = p.displacement_m3_rad
    j = p.inertia_kg_m2
    a3 = p.leakage_m3_s_pa * k + p.viscous_n_m_s_rad / j
    a2 = (ar * ar + p.viscous_n_m_s_rad * p.leakage_m3_s_pa) * k / j
    b = ar * p.flow_gain * k / j
    return Eq17(a2=a2, a3=a3, b=b)


def no_load_rate_rad_s(p: PhysicalParams, swash_rad: float, fin_rad: float = 0.0) -> float:
    """Fin rate with full flow and no leakage, R·cos α·α̇ = Q/A_e (exact rocker kinematics)."""
    q = p.flow_gain * swash_rad
    return q / (p.displacement_m3_rad * math.cos(fin_rad))


@dataclass(frozen=True, slots=True)
class LinearModel:
    """A continuous (A, B, D, C) or discrete (A_d, B_d, D_d, C_d) model of eq. 18/19."""

    a: np.ndarray
    b: np.ndarray
    d: np.ndarray
    c: np.ndarray


def continuous_model(e: Eq17, swash_tau_s: float = 0.0) -> LinearModel:
    """Eq. 18: x = [x1, x2, x3], u = α_s, output y = [x1, x2].

    With ``swash_tau_s`` > 0 the swashplate loop (PD + servo valve) is added as a first-order
    lag α̇_s = (α_sr − α_s)/τ: x = [x1, x2, x3, α_s] and u = α_sr, the set-point.
    """
    if swash_tau_s <= 0.0:
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -e.a2, -e.a3]])
        b = np.array([[0.0], [0.0], [e.b]])
        d = np.array([[0.0], [0.0], [1.0]])
        c = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return LinearModel(a, b, d, c)
    t = swash_tau_s
    a = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, -e.a2, -e.a3, e.b],
            [0.0, 0.0, 0.0, -1.0 / t],
        ]
    )
    b = np.array([[0.0], [0.0], [0.0], [1.0 / t]])
    d = np.array([[0.0], [0.0], [1.0], [0.0]])
    c = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return LinearModel(a, b, d, c)


def discretise(m: LinearModel, ts: float, method: str = "euler") -> LinearModel:
    """Eq. 19. ``euler``: A_d = I + Ts·A, B_d = Ts·B (the paper); ``zoh``: exact hold."""
    n = m.a.shape[0]
    if method == "euler":
        return LinearModel(np.eye(n) + ts * m.a, ts * m.b, ts * m.d, m.c.copy())
    if method == "zoh":
        nb = m.b.shape[1] + m.d.shape[1]
        big = np.zeros((n + nb, n + nb))
        big[:n, :n] = m.a
        big[:n, n:] = np.hstack([m.b, m.d])
        ex = scipy.linalg.expm(big * ts)
        bd = ex[:n, n:]
        return LinearModel(ex[:n, :n], bd[:, : m.b.shape[1]], bd[:, m.b.shape[1] :], m.c.copy())
    raise ValueError(f"unknown discretisation {method!r} (euler, zoh)")


def incremental(md: LinearModel) -> LinearModel:
    """Eq. 20: Ā = [[A_d, 0], [C_d, I]], B̄ = [B_d; 0], D̄ = [D_d; 0], C̄ = [C_d, I]."""
    n = md.a.shape[0]
    p = md.c.shape[0]
    a = np.zeros((n + p, n + p))
    a[:n, :n] = md.a
    a[n:, :n] = md.c
    a[n:, n:] = np.eye(p)
    b = np.vstack([md.b, np.zeros((p, md.b.shape[1]))])
    d = np.vstack([md.d, np.zeros((p, md.d.shape[1]))])
    c = np.hstack([md.c, np.eye(p)])
    return LinearModel(a, b, d, c)


def fin_model(
    p: PhysicalParams, ts: float, method: str = "euler", swash_tau_s: float = 0.0
) -> tuple[Eq17, LinearModel]:
    """Eq. 17 coefficients and the incremental discrete model (eq. 17–20) in one call."""
    e = eq17_coefficients(p)
    return e, incremental(discretise(continuous_model(e, swash_tau_s), ts, method))
