"""Which profile the time-optimal settling bound takes: the switch between the short-step
(triangular) and the long-step (bang-coast-bang) regime is where the slew-limited ramp
just reaches full swash.

With the swash fraction s slewing at most at 1/T_r and the piston at v = Q_max/A_e at
full swash, a ramp up and down that covers the rocker displacement D without a cruise
peaks at s = √(D/(v·T_r)) and takes 2·√(D·T_r/v): possible only while that peak is ≤ 1,
i.e. D ≤ v·T_r. Longer steps cruise at full swash: D/v + T_r. At D = v·T_r both are 2·T_r;
elsewhere D/v + T_r > 2·√(D·T_r/v) (their difference is T_r·(√x − 1)² with x = D/(v·T_r)),
so using the cruise formula below the switch gives a bound that is not time-optimal, and
the triangle above it needs more than full swash.
"""

from __future__ import annotations

import math

import pytest

from hil.bound import bound_settling_time_s
from hil.params import load_plant_params

BAND = 0.02


def _to_for(p, from_deg: float, x: float, sign: float) -> float:
    """The target angle whose near band edge is the rocker displacement x·v·T_r away
    from ``from_deg`` in the direction ``sign``: edge = to − 0.02·(to − from)."""
    v = p.pump_max_flow_m3_s / p.cylinder_area_m2
    tr = p.swash_stroke_time_s / 2.0
    d = x * v * tr
    sin_edge = math.sin(math.radians(from_deg)) + sign * d / p.rocker.arm_m
    edge_deg = math.degrees(math.asin(sin_edge))
    return (edge_deg - BAND * from_deg) / (1.0 - BAND)


@pytest.mark.parametrize(("from_deg", "sign"), [(0.0, 1.0), (20.0, -1.0)])
def test_the_short_step_regime_ends_where_the_ramp_reaches_full_swash(
    from_deg: float, sign: float
) -> None:
    """Just below D = v·T_r the bound is the triangle's 2·T_r·√x, just above it the
    cruise's (x + 1)·T_r, and 2·T_r at the switch, for steps up from 0° and down from 20°."""
    p = load_plant_params()
    tr = p.swash_stroke_time_s / 2.0
    assert 0.02 < tr < 0.06  # design.md: a 60–100 ms full stroke, its half from zero
    for x in (0.999, 0.99, 0.9, 0.5):  # peak swash √x < 1: the triangle
        to = _to_for(p, from_deg, x, sign)
        t = bound_settling_time_s(p, from_deg, to)
        assert t == pytest.approx(2.0 * tr * math.sqrt(x), rel=1e-9), x
        assert t < (x + 1.0) * tr  # faster than any profile with a cruise
    for x in (1.001, 1.01, 1.2, 1.5):  # the triangle would need more than full swash
        to = _to_for(p, from_deg, x, sign)
        assert bound_settling_time_s(p, from_deg, to) == pytest.approx((x + 1.0) * tr, rel=1e-9)
    at_switch = bound_settling_time_s(p, from_deg, _to_for(p, from_deg, 1.0, sign))
    assert at_switch == pytest.approx(2.0 * tr, rel=1e-9)  # both regimes agree there
