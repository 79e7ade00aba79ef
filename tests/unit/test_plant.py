"""Plant sub-models against hand calculations, energy and pressure sanity."""

import math

import pytest

from hil.params import load_plant_params
from hil.plant import FinEhssPlant

DEG = math.pi / 180

# Everything that dissipates or loads switched off, to compare with pure kinematics.
LOSSLESS = [
    "pump.leakage_internal=0",
    "pump.leakage_external=0",
    "circuit.cylinder_leakage=0",
    "friction.mu_coulomb=0",
    "friction.mu_static=0",
    "friction.viscous_nms_per_rad=0",
    "cylinder.seal_friction_n=0",
    "fin.rotation_drag_nms2=0",
    "fin.weight_n=0",
    "fin.buoyancy_n=0",
    "ship.speed_kn=0",
]


def make(overrides=(), speed_kn=None):
    p = load_plant_params(list(overrides))
    plant = FinEhssPlant(p, speed_kn=speed_kn)
    plant.reset(0.0, 0.0)
    return p, plant


def hold_swash(plant, angle_rad):
    """Put the swashplate at a fixed angle with the spool closed (it then stays there)."""
    st = plant.state
    st.swash_pos_m = plant.params.swashplate.lever_m * math.tan(angle_rad)
    st.spool = st.spool_rate = st.swash_vel_m_s = st.swash_pressure_pa = 0.0


def test_pump_flow_is_eq9_linear_in_swash_angle():
    p, plant = make()
    q_max = 130e-6 * 1460 / 60  # m³/s, Table 1
    assert plant.pump_flow_m3_s(p.max_swash_rad) == pytest.approx(q_max, rel=1e-9)
    assert plant.pump_flow_m3_s(15 * DEG) == pytest.approx(q_max / 2, rel=1e-9)


def test_steady_fin_rate_matches_pump_flow_over_rocker_geometry():
    # Without leakage the rate is set by the flow alone; a viscous term only damps the
    # fin/oil resonance so that the rate is steady when we read it.
    _, plant = make([*LOSSLESS, "friction.viscous_nms_per_rad=5e4"], speed_kn=0.0)
    hold_swash(plant, 15 * DEG)
    for _ in range(400):
        plant.advance(0.0, 0.001)
    # ω = Q / (A_e · R · cos α): the rocker's swept flow equals the pump flow.
    a_e = math.pi / 4 * 0.09**2 * 2 - math.pi / 4 * 0.063**2
    q = 130e-6 * 1460 / 60 / 2
    expected = q / (a_e * 0.3005 * math.cos(plant.fin_angle_rad))
    assert plant.state.fin_rate_rad_s == pytest.approx(expected, rel=0.02)


def test_leakage_at_pressure_gives_design_volumetric_efficiency():
    p, plant = make()
    q_int, q_ext_a, q_ext_b = plant.leakage_flows(14e6, 0.0)
    assert q_int == pytest.approx(6.6e-12 * 14e6)
    assert q_ext_a == pytest.approx((4.4e-12 + 1e-13) * 14e6)
    assert q_ext_b == 0.0
    eta_v = 1 - (q_int + q_ext_a) / p.pump_max_flow_m3_s
    assert eta_v == pytest.approx(0.95, abs=0.005)  # design.md §4


def test_relief_and_check_valve_flows():
    _, plant = make()
    assert plant.relief_flow(13.9e6) == 0.0
    assert plant.relief_flow(15e6) == pytest.approx(3.2e-9 * 1e6)
    assert plant.check_valve_flow(2e6) == 0.0
    assert plant.check_valve_flow(1.0e6) == pytest.approx(2e-8 * 0.5e6)


def test_relief_limits_pressure_when_the_fin_is_blocked():
    _, plant = make()
    plant.reset(44.9 * DEG, 0.0)
    hold_swash(plant, 30 * DEG)  # full flow into a fin that is at its stop
    for _ in range(400):
        plant.advance(0.0, 0.001)
    # Steady: all pump flow through the relief: p = p_relief + Q / K_relief ≈ 15 MPa.
    assert plant.relief_volume_m3 > 0.0
    assert plant.max_pressure_pa < 14e6 + 3.163e-3 / 3.2e-9 + 0.3e6
    assert plant.state.p_a_pa == pytest.approx(14e6 + 0.95 * 3.163e-3 / 3.2e-9, rel=0.03)


def test_rocker_kinematics_reach_the_stop_at_half_stroke():
    _, plant = make()
    assert plant.rocker_displacement_m(45 * DEG) == pytest.approx(0.425 / 2, rel=1e-3)
    a_e = plant.params.cylinder_area_m2
    assert a_e == pytest.approx(9.606e-3, rel=1e-3)
    torque = plant.hydraulic_torque_nm(11.5e6, 1.5e6, 30 * DEG)
    assert torque == pytest.approx(10e6 * a_e * 0.3005 * math.cos(30 * DEG))


def test_mechanical_stop_holds_and_records_contact():
    _, plant = make(speed_kn=0.0)
    hold_swash(plant, 30 * DEG)
    for _ in range(1500):
        plant.advance(0.0, 0.001)
    assert plant.stop_contact_s > 0.5
    assert 45.0 < math.degrees(plant.max_abs_fin_rad) < 45.3
    assert plant.stop_moment_nm(46 * DEG, 0.0) < 0.0
    assert plant.stop_moment_nm(-46 * DEG, 0.0) > 0.0
    assert plant.stop_moment_nm(44 * DEG, 1.0) == 0.0


def test_swashplate_is_limited_to_max_angle():
    _, plant = make()
    for _ in range(300):
        plant.advance(0.010, 0.001)  # full valve current
    assert math.degrees(plant.swash_angle_rad) == pytest.approx(30.0, abs=1e-6)
    assert plant.swash_stop_contact_s > 0.0


def test_swashplate_full_stroke_time_is_about_80_ms():
    _, plant = make()
    hold_swash(plant, -30 * DEG)
    t = 0.0
    while plant.swash_angle_rad < 29.9 * DEG:
        plant.advance(0.010, 0.001)
        t += 0.001
        assert t < 0.3
    assert 0.06 <= t <= 0.12  # design.md: full stroke 60–100 ms, plus the valve's lag


def test_energy_is_conserved_without_losses():
    overrides = [*LOSSLESS, "circuit.charge_pressure_pa=3e5"]
    _, plant = make(overrides, speed_kn=0.0)
    st = plant.state
    st.p_a_pa = st.p_b_pa = 6e6
    st.fin_rate_rad_s = 0.2
    e0 = plant.energy_j()
    lo = hi = e0
    for _ in range(500):
        plant.advance(0.0, 0.001)
        e = plant.energy_j()
        lo, hi = min(lo, e), max(hi, e)
    assert (hi - lo) / e0 < 0.01
    assert plant.relief_volume_m3 == 0.0 and plant.check_valve_volume_m3 == 0.0


def test_losses_only_remove_energy():
    _, plant = make(speed_kn=0.0)
    st = plant.state
    st.p_a_pa = st.p_b_pa = 5e6
    st.fin_rate_rad_s = 0.5
    e_prev = plant.energy_j()
    for _ in range(200):
        plant.advance(0.0, 0.001)
        e = plant.energy_j()
        assert e <= e_prev * (1 + 1e-6)
        e_prev = e


def test_initial_pressures_hold_the_static_load():
    _, plant = make()
    plant.reset(30 * DEG, 0.0)
    m_load, _ = plant.load.smooth_moments(30 * DEG, 0.0)
    torque = plant.hydraulic_torque_nm(plant.state.p_a_pa, plant.state.p_b_pa, 30 * DEG)
    assert torque == pytest.approx(-m_load, rel=1e-9)
    assert min(plant.state.p_a_pa, plant.state.p_b_pa) == pytest.approx(1.5e6)


def test_halving_the_integration_step_changes_little():
    from hil.sim import simulate

    a = simulate("step-0-40", "pid1")
    b = simulate("step-0-40", "pid1", plant_overrides=["integration.step_s=5e-5"])
    diff = abs(a.trace["fin_rad"] - b.trace["fin_rad"]).max()
    assert math.degrees(diff) < 0.3


def test_disabled_valve_driver_swivels_the_pump_to_zero():
    p, plant = make(speed_kn=0.0)
    hold_swash(plant, 10 * DEG)
    for _ in range(1500):  # 10 time constants
        plant.advance(0.010, 0.001, enabled=False)  # a current without the enable is ignored
    assert abs(plant.swash_angle_rad) < 0.01 * DEG
    moved = plant.fin_angle_rad
    for _ in range(500):
        plant.advance(0.0, 0.001, enabled=False)
    assert abs(plant.fin_angle_rad - moved) < 0.01 * DEG  # no flow: the fin stays put
    # time constant as configured: after one τ about e⁻¹ of the angle is left
    hold_swash(plant, 10 * DEG)
    tau = p.swashplate.failsafe_return_s
    for _ in range(round(tau / 0.001)):
        plant.advance(0.0, 0.001, enabled=False)
    assert math.degrees(plant.swash_angle_rad) == pytest.approx(10 * math.exp(-1), rel=0.05)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["swashplate.valve_pressure_coefficient=1e-9"], "the control-pressure decay"),
        (
            [
                "swashplate.total_volume_m3=1e-5",
                "fluid.bulk_modulus_pa=1e9",
                "swashplate.mass_kg=0.5",
            ],
            "oil-column frequency",  # (its decay, 1.44 per step, is still inside the limit)
        ),
        (["swashplate.total_volume_m3=1e-5", "swashplate.mass_kg=0.1"], "oil-column frequency"),
        # the reviews of 2026-12-25: accepted before, and integrated wrongly
        (
            ["swashplate.viscous_damping_ns_per_m=1e5", "swashplate.mass_kg=3"],
            "velocity decay b_sc/m_s",
        ),
        (["circuit.line_volume_m3=2e-4"], "check-valve relaxation"),
        (
            ["rocker.stop_damping_nms_per_rad=1e7", "fin.inertia_kg_m2=300"],
            "velocity decay on the stop",
        ),
    ],
)
def test_a_swashplate_stage_too_stiff_for_the_step_is_refused(
    overrides: list[str], needle: str
) -> None:
    """Before: accepted; the explicit update of the control pressure diverged, was clamped
    at ±7 MPa flipping sign every step and the swashplate froze (K_sc 1e-9: fin peak 0.016°)."""
    from fincontroller.settings import ConfigError
    from hil.params import load_plant_params

    with pytest.raises(ConfigError, match=needle):
        load_plant_params(overrides)
    load_plant_params(["swashplate.valve_pressure_coefficient=1e-10"])  # still fine


# --- pins from a mutation review of hil/ (each kills a mutant the suite let through) ---


def test_the_check_valves_refill_both_lines_from_below_the_charge_pressure() -> None:
    p = load_plant_params()
    pl = FinEhssPlant(p, speed_kn=0)
    pl.reset(0.0, 0.0)
    pl.state.p_a_pa = pl.state.p_b_pa = 0.2e6
    pl.advance(0.0, 0.01)
    assert pl.state.p_a_pa > 1.0e6 and pl.state.p_b_pa > 1.0e6


def test_advance_refuses_a_step_that_is_no_whole_number_of_integration_steps() -> None:
    pl = FinEhssPlant(load_plant_params())
    pl.reset()
    with pytest.raises(ValueError):
        pl.advance(0.0, 0.00105)


def test_the_stribeck_curve_at_twice_its_rate() -> None:
    """μ(ω) = μc + (μs − μc)·exp(−(ω/ω_s)²): at 2·ω_s the excess is exp(−4) of it."""
    from hil.load import FinLoad

    p = load_plant_params()
    f = p.friction
    ws = f.stribeck_rate_rad_s
    mu = FinLoad(p, 9.26).friction_coefficient(2 * ws)
    assert mu == pytest.approx(f.mu_coulomb + (f.mu_static - f.mu_coulomb) * math.exp(-4))
