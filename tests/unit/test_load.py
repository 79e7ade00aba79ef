"""Fin load moments (eq. 14–16) against hand calculations."""

import itertools
import math

import pytest

from hil.load import FinLoad
from hil.params import load_plant_params

DEG = math.pi / 180


@pytest.fixture
def load():
    return FinLoad(load_plant_params(), speed_m_s=18 * 1852 / 3600)


def test_lift_small_angle_uses_the_lift_slope(load):
    v = 18 * 1852 / 3600
    q = 0.5 * 1025 * v * v
    assert load.lift_n(1 * DEG, 0.0) == pytest.approx(q * 3.0 * 2.4 * DEG, rel=1e-3)


def test_lift_saturates_at_cl_max(load):
    """Approaches q·A·C_L,max from below and never falls with the angle (before: only the
    upper bound was checked, so a lift that dropped to zero in the stall passed)."""
    v = 18 * 1852 / 3600
    ceiling = 0.5 * 1025 * v * v * 3.0 * 1.25
    assert 0.99 * ceiling < load.lift_n(math.pi / 2, 0.0) < ceiling
    lifts = [load.lift_n(k * DEG, 0.0) for k in range(91)]
    assert all(b >= a for a, b in itertools.pairwise(lifts))


def test_hydrodynamic_moment_turns_fin_back_to_streamline(load):
    assert load.hydrodynamic_moment(20 * DEG, 0.0) < 0
    assert load.hydrodynamic_moment(-20 * DEG, 0.0) > 0
    e = 0.05 * 1.8
    assert load.hydrodynamic_moment(10 * DEG, 0.0) == pytest.approx(-load.lift_n(10 * DEG, 0) * e)


def test_zero_speed_has_no_lift_only_rotation_drag():
    load0 = FinLoad(load_plant_params(), speed_m_s=0.0)
    assert load0.lift_n(30 * DEG, 1.0) == 0.0
    assert load0.hydrodynamic_moment(30 * DEG, 1.0) == pytest.approx(-500.0)


def test_unbalanced_moment_eq16(load):
    assert load.unbalanced_moment(0.0) == pytest.approx(-(2.5e4 * 0.05 - 5e3 * 0.06))
    assert load.unbalanced_moment(60 * DEG) == pytest.approx(-(2.5e4 * 0.05 - 5e3 * 0.06) * 0.5)


def test_stribeck_friction_falls_from_static_to_coulomb(load):
    assert load.friction_coefficient(0.0) == pytest.approx(0.15)
    assert load.friction_coefficient(1.0) == pytest.approx(0.10, abs=1e-6)
    limit = load.friction_limit(0.0, 0.0)
    assert limit == pytest.approx(0.15 * 0.15 * 2.0 * (2.5e4 - 5e3))
