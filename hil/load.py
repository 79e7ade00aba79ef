"""The fin's external load: what the paper's loading simulation device imitates (eq. 14–16).

All moments are about the fin stock, positive in the direction of positive fin angle, in
N·m; angles in rad, rates in rad/s. :class:`FinLoad` precomputes the coefficients once so
that the plant can evaluate it every integration step cheaply.
"""

from __future__ import annotations

import math

from hil.params import PlantParams


class FinLoad:
    """Hydrodynamic (eq. 14), unbalanced (eq. 16) and bearing-friction (eq. 15) moments."""

    def __init__(self, p: PlantParams, speed_m_s: float | None = None) -> None:
        f, fr = p.fin, p.friction
        self.speed_m_s = p.ship_speed_m_s if speed_m_s is None else speed_m_s
        self._half_rho_a = 0.5 * p.ship.water_density_kg_m3 * f.area_m2
        self._cl_slope = f.lift_slope_per_rad
        self._cl_max = f.lift_coefficient_max
        self._rate_arm_m = f.rate_lift_arm_chords * f.chord_m
        self._cp_arm_m = f.cp_offset_chords * f.chord_m
        self._drag = f.rotation_drag_nms2
        self._unbalance_nm = f.weight_n * f.gravity_arm_m - f.buoyancy_n * f.buoyancy_arm_m
        self._net_weight_n = f.weight_n - f.buoyancy_n
        self._load_factor = fr.bearing_load_factor
        self._r = fr.bearing_radius_m
        self._mu_c = fr.mu_coulomb
        self._mu_s = fr.mu_static
        self._w_s = fr.stribeck_rate_rad_s
        self.viscous_nms_per_rad = fr.viscous_nms_per_rad

    def lift_n(self, alpha: float, omega: float) -> float:
        """Lift ½ρV²·A·C_L(α_e), α_e = α + x_r·ω/V (angle plus pitch rate, eq. 14), with
        C_L(α_e) = C_L,max·tanh(C_Lα·α_e / C_L,max): slope C_Lα at small angles, stall above."""
        v = self.speed_m_s
        if v < 1e-3:
            return 0.0
        alpha_e = alpha + self._rate_arm_m * omega / v
        cl = self._cl_max * math.tanh(self._cl_slope * alpha_e / self._cl_max)
        return self._half_rho_a * v * v * cl

    def hydrodynamic_moment(self, alpha: float, omega: float) -> float:
        """M_fs of eq. 14: lift at the centre of pressure e behind the stock turns the fin back
        towards the streamline; the rotating plate's drag opposes the rate (zero speed)."""
        return -self.lift_n(alpha, omega) * self._cp_arm_m - self._drag * abs(omega) * omega

    def unbalanced_moment(self, alpha: float) -> float:
        """M_fu of eq. 16: (F_g l_g − F_b l_b) cos α, acting towards negative angle."""
        return -self._unbalance_nm * math.cos(alpha)

    def bearing_normal_load_n(self, lift: float) -> float:
        """F_f1 + F_f2 of eq. 15: bearing reactions to lift and net weight (cantilever)."""
        return self._load_factor * math.hypot(lift, self._net_weight_n)

    def friction_coefficient(self, omega: float) -> float:
        """μ(α̇) of eq. 15: Stribeck curve from break-away μ_s down to Coulomb μ_c."""
        w = omega / self._w_s
        return self._mu_c + (self._mu_s - self._mu_c) * math.exp(-w * w)

    def friction_limit(self, alpha: float, omega: float) -> float:
        """|M_ff| of eq. 15 (dry part): r·μ(α̇)·(F_f1 + F_f2) ≥ 0; the viscous part is separate."""
        lift = self.lift_n(alpha, omega)
        return self._r * self.friction_coefficient(omega) * self.bearing_normal_load_n(lift)

    def smooth_moments(self, alpha: float, omega: float) -> tuple[float, float]:
        """(hydrodynamic + unbalanced − viscous moment, dry friction limit) in one call."""
        lift = self.lift_n(alpha, omega)
        m = (
            -lift * self._cp_arm_m
            - self._drag * abs(omega) * omega
            - self._unbalance_nm * math.cos(alpha)
            - self.viscous_nms_per_rad * omega
        )
        fric = self._r * self.friction_coefficient(omega) * self.bearing_normal_load_n(lift)
        return m, fric
