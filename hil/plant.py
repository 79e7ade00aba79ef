"""Nonlinear truth model of the pump-controlled fin EHSS (design.md §4, paper §2).

Driven by the servo-valve current, as the real rig is; the swashplate loop is closed by the
controller's PD outside this model. Sub-models, in the order of the power flow:

* servo valve, 2nd order (eq. 6): spool x_v (normalised, ±1) follows i/i_rated;
* swashplate cylinder (eq. 1–3): Q_sL = K_sq x_v − K_sc p_sL, compressibility and leakage
  of eq. 2, piston mass and damping of eq. 3; α_s = atan(y_s/R_s) (eq. 5), stops at ±α_max;
  with the valve driver *disabled* the pump's neutral function vents the servo piston and
  its centring springs swivel the swashplate back to zero (``failsafe_return_s``) — the
  fail-safe state of a closed-circuit pump, which a merely zero current would not reach;
* variable pump (eq. 9): Q_p = n_p K_p1 α_s, internal and external leakage (eq. 8);
* closed circuit: two lines A/B with compressibility, replenishing check valves from the
  charge pressure, relief valves at the relief pressure venting to the other line;
* two cylinders as a force couple on the rocker, y = R sin α (equivalent area A_e):
  torque (p_A − p_B) A_e R cos α, swept flow A_e R cos α · α̇;
* fin: inertia, hydrodynamic, unbalanced and Stribeck bearing moments (:mod:`hil.load`),
  seal friction, and hard mechanical stops (stiff spring-damper) whose contact is recorded.

Integration: semi-implicit (symplectic) Euler at a fixed step ≤ 0.1 ms — velocities from
the current forces, then positions, then pressures from the new velocities. Dry friction is
handled implicitly (it can stop the fin within a step but never reverse it), which gives
true sticking without a stiff regularisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.load import FinLoad
from hil.params import PlantParams


@dataclass(slots=True)
class PlantState:
    """The plant's continuous state (SI)."""

    spool: float = 0.0  # x_v / x_v,max  (−1..1)
    spool_rate: float = 0.0  # 1/s
    swash_pressure_pa: float = 0.0  # p_sL, swashplate cylinder load pressure
    swash_pos_m: float = 0.0  # y_s
    swash_vel_m_s: float = 0.0
    p_a_pa: float = 0.0  # line A (drives the fin to positive angle)
    p_b_pa: float = 0.0
    fin_rad: float = 0.0  # α_f
    fin_rate_rad_s: float = 0.0


class FinEhssPlant:
    """The fin EHSS truth model. Call :meth:`advance` with the valve current each base tick."""

    def __init__(self, params: PlantParams, speed_kn: float | None = None) -> None:
        self.params = params
        p = params
        speed = p.ship_speed_m_s if speed_kn is None else speed_kn * 1852.0 / 3600.0
        self.load = FinLoad(p, speed)
        self.dt = p.integration.step_s
        self.state = PlantState()
        self.time_s = 0.0
        # Records over the run (reset with reset()).
        self.stop_contact_s = 0.0
        self.swash_stop_contact_s = 0.0
        self.max_pressure_pa = 0.0
        self.relief_volume_m3 = 0.0
        self.check_valve_volume_m3 = 0.0
        self.max_abs_fin_rad = 0.0
        self.max_abs_swash_rad = 0.0
        self._precompute()

    # ------------------------------------------------------------------ set-up
    def _precompute(self) -> None:
        p = self.params
        s = p.swashplate
        self._wn = 2.0 * math.pi * s.valve_natural_frequency_hz
        self._zeta = s.valve_damping
        self._i_rated = s.valve_rated_current_a
        self._ksq = s.valve_rated_flow_m3_s  # flow at x_v = 1 (K_sq x_sv,max)
        self._ksc = s.valve_pressure_coefficient
        self._a_s = s.piston_area_m2
        self._r_s = s.lever_m
        self._m_s = s.mass_kg
        self._b_s = s.viscous_damping_ns_per_m
        self._t_failsafe = s.failsafe_return_s
        self._v_st = s.total_volume_m3
        self._c_st = s.leakage
        self._p_ctrl = s.control_pressure_pa
        self._swash_max = p.max_swash_rad
        self._y_s_max = s.lever_m * math.tan(self._swash_max)
        self._q_per_rad = p.pump_max_flow_m3_s / self._swash_max  # n_p K_p1 (eq. 9)
        self._c_pi = p.pump.leakage_internal
        self._c_ext = p.pump.leakage_external + p.circuit.cylinder_leakage
        self._beta = p.fluid.bulk_modulus_pa
        self._v0 = p.circuit.line_volume_m3
        self._p_charge = p.circuit.charge_pressure_pa
        self._p_relief = p.circuit.relief_pressure_pa
        self._k_relief = p.circuit.relief_conductance
        self._k_check = p.circuit.check_valve_conductance
        self._a_e = p.cylinder_area_m2
        self._half_stroke = p.cylinder.stroke_m / 2.0
        self._r = p.rocker.arm_m
        self._seal = p.cylinder.seal_friction_n
        self._stop = math.radians(p.rocker.stop_deg)
        self._k_stop = p.rocker.stop_stiffness_nm_per_rad
        self._c_stop = p.rocker.stop_damping_nms_per_rad
        self._j = p.fin.inertia_kg_m2

    def reset(self, fin_angle_rad: float = 0.0, swash_angle_rad: float = 0.0) -> None:
        """Start at rest: the given angles, the line pressures holding the static load."""
        st = PlantState()
        st.fin_rad = fin_angle_rad
        st.swash_pos_m = self._r_s * math.tan(swash_angle_rad)
        m, _ = self.load.smooth_moments(fin_angle_rad, 0.0)
        dp = -m / (self._a_e * self._r * math.cos(fin_angle_rad))
        st.p_a_pa = self._p_charge + max(dp, 0.0)
        st.p_b_pa = self._p_charge + max(-dp, 0.0)
        self.state = st
        self.time_s = 0.0
        self.stop_contact_s = 0.0
        self.swash_stop_contact_s = 0.0
        self.max_pressure_pa = max(st.p_a_pa, st.p_b_pa)
        self.relief_volume_m3 = 0.0
        self.check_valve_volume_m3 = 0.0
        self.max_abs_fin_rad = abs(fin_angle_rad)
        self.max_abs_swash_rad = abs(swash_angle_rad)

    def set_relief_pressure(self, pa: float) -> None:
        """Change the relief valves' cracking pressure (fault injection)."""
        self._p_relief = pa

    def set_charge_pressure(self, pa: float) -> None:
        """Change the replenishing (charge) pressure (fault injection)."""
        self._p_charge = pa

    @property
    def charge_pressure_pa(self) -> float:
        return self._p_charge

    # ------------------------------------------------------------------ outputs
    @property
    def fin_angle_rad(self) -> float:
        return self.state.fin_rad

    @property
    def swash_angle_rad(self) -> float:
        """α_s = atan(y_s / R_s) (eq. 5)."""
        return math.atan(self.state.swash_pos_m / self._r_s)

    # The methods below are the sub-models in readable form; advance() inlines the same
    # formulas for speed, and tests/unit/test_plant.py checks both (by hand against these,
    # dynamically against advance()).
    def pump_flow_m3_s(self, swash_angle_rad: float) -> float:
        """Geometric pump flow n_p K_p1 α_s (eq. 9)."""
        return self._q_per_rad * swash_angle_rad

    def leakage_flows(self, p_a: float, p_b: float) -> tuple[float, float, float]:
        """(internal A→B, external from A, external from B) leakage flows (eq. 8) [m³/s]."""
        return self._c_pi * (p_a - p_b), self._c_ext * p_a, self._c_ext * p_b

    def relief_flow(self, p: float) -> float:
        """Flow through a relief valve from a line at pressure ``p`` [m³/s]."""
        return self._k_relief * (p - self._p_relief) if p > self._p_relief else 0.0

    def check_valve_flow(self, p: float) -> float:
        """Replenishing flow into a line at pressure ``p`` from the charge circuit [m³/s]."""
        return self._k_check * (self._p_charge - p) if p < self._p_charge else 0.0

    def rocker_displacement_m(self, fin_angle_rad: float) -> float:
        """Piston displacement y = R sin α of the rocker geometry."""
        return self._r * math.sin(fin_angle_rad)

    def hydraulic_torque_nm(self, p_a: float, p_b: float, fin_angle_rad: float) -> float:
        """(p_A − p_B) A_e R cos α: the force couple of the two cylinders on the rocker."""
        return (p_a - p_b) * self._a_e * self._r * math.cos(fin_angle_rad)

    def stop_moment_nm(self, fin_angle_rad: float, fin_rate: float) -> float:
        """Moment of the mechanical stops (zero inside ±stop)."""
        over = abs(fin_angle_rad) - self._stop
        if over <= 0.0:
            return 0.0
        sgn = 1.0 if fin_angle_rad > 0.0 else -1.0
        m = -sgn * self._k_stop * over - self._c_stop * fin_rate
        return m if m * sgn < 0.0 else 0.0  # a stop pushes, never pulls

    def energy_j(self) -> float:
        """Kinetic energy of fin + swashplate and elastic energy of the compressed oil."""
        st = self.state
        y = self.rocker_displacement_m(st.fin_rad)
        v_a = self._v0 + self._a_e * (self._half_stroke + y)
        v_b = self._v0 + self._a_e * (self._half_stroke - y)
        oil = (
            v_a * st.p_a_pa**2 + v_b * st.p_b_pa**2 + self._v_st / 4.0 * st.swash_pressure_pa**2
        ) / (2.0 * self._beta)
        return 0.5 * self._j * st.fin_rate_rad_s**2 + 0.5 * self._m_s * st.swash_vel_m_s**2 + oil

    # ------------------------------------------------------------------ dynamics
    def advance(self, valve_current_a: float, duration_s: float, enabled: bool = True) -> None:
        """Integrate for ``duration_s`` (a whole number of steps) at constant valve current.

        ``enabled=False`` is the de-energised valve driver: spool centred, servo piston
        vented, the swashplate returning to zero displacement.
        """
        n = round(duration_s / self.dt)
        if n < 1 or abs(n * self.dt - duration_s) > 1e-9:
            raise ValueError(f"duration {duration_s} s is not a whole number of {self.dt} s steps")
        st = self.state
        dt = self.dt
        # Locals for speed: this loop is the simulator's hot path.
        wn, zeta = self._wn, self._zeta
        u_spool = valve_current_a / self._i_rated if enabled else 0.0
        vent = 0.0 if enabled else 1.0 / self._t_failsafe
        u_spool = 1.0 if u_spool > 1.0 else (-1.0 if u_spool < -1.0 else u_spool)
        ksq, ksc, a_s, r_s, m_s, b_s = (
            self._ksq,
            self._ksc,
            self._a_s,
            self._r_s,
            self._m_s,
            self._b_s,
        )
        k_st = 4.0 * self._beta / self._v_st
        c_st, y_s_max, p_ctrl = self._c_st, self._y_s_max, self._p_ctrl
        q_per_rad, c_pi, c_ext, beta, v0 = (
            self._q_per_rad,
            self._c_pi,
            self._c_ext,
            self._beta,
            self._v0,
        )
        p_charge, p_relief, k_rel, k_chk = (
            self._p_charge,
            self._p_relief,
            self._k_relief,
            self._k_check,
        )
        a_e, r, half_stroke, seal, j = self._a_e, self._r, self._half_stroke, self._seal, self._j
        stop, k_stop, c_stop = self._stop, self._k_stop, self._c_stop
        moments = self.load.smooth_moments
        atan, sin, cos = math.atan, math.sin, math.cos

        xv, xvd = st.spool, st.spool_rate
        ps, ys, vs = st.swash_pressure_pa, st.swash_pos_m, st.swash_vel_m_s
        pa, pb, al, om = st.p_a_pa, st.p_b_pa, st.fin_rad, st.fin_rate_rad_s
        stop_t = swash_stop_t = 0.0
        relief_v = check_v = 0.0
        p_max = self.max_pressure_pa
        al_max, sw_max = self.max_abs_fin_rad, self.max_abs_swash_rad

        for _ in range(n):
            # Servo valve (eq. 6), spool travel limited to ±1.
            xvd += dt * (wn * wn * (u_spool - xv) - 2.0 * zeta * wn * xvd)
            xv += dt * xvd
            if xv > 1.0:
                xv, xvd = 1.0, min(xvd, 0.0)
            elif xv < -1.0:
                xv, xvd = -1.0, max(xvd, 0.0)
            # Swashplate cylinder (eq. 1-3), stops at ±α_max.
            if vent:  # driver disabled: vented piston, springs return the swashplate
                ps = 0.0
                vs = -vent * ys
            else:
                vs += dt * (a_s * ps - b_s * vs) / m_s
            ys += dt * vs
            if ys > y_s_max:
                ys, vs = y_s_max, min(vs, 0.0)
                swash_stop_t += dt
            elif ys < -y_s_max:
                ys, vs = -y_s_max, max(vs, 0.0)
                swash_stop_t += dt
            q_sl = ksq * xv - ksc * ps
            if not vent:
                ps += dt * k_st * (q_sl - a_s * vs - c_st * ps)
            if ps > p_ctrl:
                ps = p_ctrl
            elif ps < -p_ctrl:
                ps = -p_ctrl
            alpha_s = atan(ys / r_s)

            # Fin: velocity from current forces, dry friction implicitly (stick or slip).
            c_al = cos(al)
            m_smooth, fric = moments(al, om)
            fric += seal * r * abs(c_al)
            m_drive = (pa - pb) * a_e * r * c_al + m_smooth
            over = (al if al > 0.0 else -al) - stop
            if over > 0.0:
                sgn = 1.0 if al > 0.0 else -1.0
                m_stop = -sgn * k_stop * over - c_stop * om
                if m_stop * sgn < 0.0:
                    m_drive += m_stop
                stop_t += dt
            om_free = om + dt * m_drive / j
            dfric = dt * fric / j
            if om_free > dfric:
                om = om_free - dfric
            elif om_free < -dfric:
                om = om_free + dfric
            else:
                om = 0.0
            al += dt * om

            # Closed circuit: line pressures from the new swept flow.
            y = r * sin(al)
            q_swept = a_e * r * cos(al) * om
            q_pump = q_per_rad * alpha_s
            q_int = c_pi * (pa - pb)
            q_ra = k_rel * (pa - p_relief) if pa > p_relief else 0.0
            q_rb = k_rel * (pb - p_relief) if pb > p_relief else 0.0
            q_ca = k_chk * (p_charge - pa) if pa < p_charge else 0.0
            q_cb = k_chk * (p_charge - pb) if pb < p_charge else 0.0
            v_a = v0 + a_e * (half_stroke + y)
            v_b = v0 + a_e * (half_stroke - y)
            pa += dt * beta / v_a * (q_pump - q_int - c_ext * pa + q_ca - q_ra + q_rb - q_swept)
            pb += dt * beta / v_b * (-q_pump + q_int - c_ext * pb + q_cb + q_ra - q_rb + q_swept)
            if pa < 0.0:
                pa = 0.0  # cavitation floor (the check valves normally prevent it)
            if pb < 0.0:
                pb = 0.0
            relief_v += dt * (q_ra + q_rb)
            check_v += dt * (q_ca + q_cb)
            if pa > p_max:
                p_max = pa
            if pb > p_max:
                p_max = pb
            if abs(al) > al_max:
                al_max = abs(al)
            if abs(alpha_s) > sw_max:
                sw_max = abs(alpha_s)

        st.spool, st.spool_rate = xv, xvd
        st.swash_pressure_pa, st.swash_pos_m, st.swash_vel_m_s = ps, ys, vs
        st.p_a_pa, st.p_b_pa, st.fin_rad, st.fin_rate_rad_s = pa, pb, al, om
        self.time_s += n * dt
        self.stop_contact_s += stop_t
        self.swash_stop_contact_s += swash_stop_t
        self.relief_volume_m3 += relief_v
        self.check_valve_volume_m3 += check_v
        self.max_pressure_pa = p_max
        self.max_abs_fin_rad = al_max
        self.max_abs_swash_rad = sw_max
