"""The fin's mechanical stops are a contact: they push the fin back, never pull it.

In contact (beyond ±stop_deg) the stop's spring-damper moment is −k·over − c·ω. A fin
leaving the stop fast enough makes that moment point *into* the stop (the damper term
outweighs the spring's): a contact cannot hold on to the fin, so the moment is zero then,
and the fin leaves the stop with the rate it had. Pressing into the stop, the whole
spring-damper moment brakes it.

Everything else that acts on the fin is switched off (no load, friction or leakage, equal
line pressures), so over one integration step the stop is the only moment: the rate after
the step is ω + dt·M_stop/J with M_stop as above, or ω unchanged.
"""

from __future__ import annotations

import math

import pytest

from hil.params import load_plant_params
from hil.plant import FinEhssPlant

try:  # tests/ as a package, or tests/unit on sys.path
    from tests.unit.test_plant import LOSSLESS
except ModuleNotFoundError:
    from test_plant import LOSSLESS  # type: ignore[no-redef]

NO_LOAD_NO_LOSS = LOSSLESS  # everything that dissipates or loads switched off, at 0 kn
OVER_RAD = 1e-4  # into the stop
RATE_RAD_S = 0.5  # |ω|: c·|ω| (1e5 N·m) far above k·over (5e3 N·m)


def _plant_in_contact(side: float, rate_rad_s: float) -> FinEhssPlant:
    """At rest at zero, then put OVER_RAD beyond the stop on ``side`` (±1) at the given
    rate; the swashplate at zero, both lines at the charge pressure."""
    plant = FinEhssPlant(load_plant_params(NO_LOAD_NO_LOSS), speed_kn=0.0)
    plant.reset(0.0, 0.0)
    st = plant.state
    assert st.p_a_pa == st.p_b_pa  # no static load: no pressure difference
    stop = math.radians(plant.params.rocker.stop_deg)
    st.fin_rad = side * (stop + OVER_RAD)
    st.fin_rate_rad_s = rate_rad_s
    return plant


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["positive-stop", "negative-stop"])
def test_a_fin_leaving_its_stop_is_not_pulled_back(side: float) -> None:
    """In contact and moving away fast: no stop moment, the rate is kept over the step."""
    plant = _plant_in_contact(side, -side * RATE_RAD_S)  # moving away from the stop
    al0 = plant.state.fin_rad
    assert plant.stop_moment_nm(al0, -side * RATE_RAD_S) == 0.0
    plant.advance(0.0, plant.dt)
    assert plant.state.fin_rate_rad_s == pytest.approx(-side * RATE_RAD_S, abs=1e-12)
    assert plant.state.fin_rad == pytest.approx(al0 - side * RATE_RAD_S * plant.dt, abs=1e-15)
    assert plant.stop_contact_s == pytest.approx(plant.dt)  # it was in contact that step


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["positive-stop", "negative-stop"])
def test_a_fin_pressing_into_its_stop_is_braked_by_the_spring_and_the_damper(side: float) -> None:
    """In contact and moving further in: the full −k·over − c·ω brakes it over the step."""
    p = load_plant_params(NO_LOAD_NO_LOSS)
    k = p.rocker.stop_stiffness_nm_per_rad
    c = p.rocker.stop_damping_nms_per_rad
    j = p.fin.inertia_kg_m2
    omega = side * RATE_RAD_S  # further into the stop
    plant = _plant_in_contact(side, omega)
    m_stop = -side * k * OVER_RAD - c * omega
    assert plant.stop_moment_nm(plant.state.fin_rad, omega) == pytest.approx(m_stop)
    plant.advance(0.0, plant.dt)
    assert plant.state.fin_rate_rad_s == pytest.approx(omega + plant.dt * m_stop / j, rel=1e-9)
