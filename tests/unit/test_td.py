"""fhan (eq. 21) and the command planner (eq. 22)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.td import FinalApproach, TrackingDifferentiator, fhan

TS = 0.005


def run_planner(td: TrackingDifferentiator, command: float, steps: int):
    a, w, acc = [td.alpha], [td.omega], []
    for _ in range(steps):
        acc.append(td.step(command))
        a.append(td.alpha)
        w.append(td.omega)
    return np.array(a), np.array(w), np.array(acc)


@pytest.mark.parametrize("target", [0.7, -1.5, 0.01, 1e-4])
@pytest.mark.parametrize("r0", [2.0, 14.0, 100.0])
@pytest.mark.parametrize("h0_ts", [1.5, 2.0])
def test_step_from_rest_no_overshoot_bounded_acceleration_finite_time(target, r0, h0_ts):
    h0 = h0_ts * TS
    td = TrackingDifferentiator(r0, TS, rate_limit_rad_s=1e6, h0=h0, kinematic=False)
    steps = int(4.0 * math.sqrt(abs(target) / r0) / TS) + 400
    a, w, acc = run_planner(td, target, steps)
    # no overshoot: never beyond the target (sign-aware), tolerance at round-off level
    over = (a - target) * math.copysign(1.0, target)
    assert over.max() <= 1e-12 * max(1.0, abs(target))
    # |acceleration| ≤ r0
    assert np.max(np.abs(acc)) <= r0 * (1 + 1e-12)
    # finite-time arrival: exactly at rest on the target after a finite number of steps
    arrived = np.flatnonzero((np.abs(a - target) < 1e-12) & (np.abs(w) < 1e-12))
    assert arrived.size > 0
    first = arrived[0]
    assert np.all(np.abs(a[first:] - target) < 1e-12)
    t_opt = 2.0 * math.sqrt(abs(target) / r0)  # continuous time-optimal (bang-bang)
    assert first * TS <= t_opt + 30 * h0
    # and within 2 % of the step essentially as fast as the time-optimal profile
    outside = np.flatnonzero(np.abs(a - target) > 0.02 * abs(target))
    assert (outside[-1] + 1) * TS <= t_opt + 6 * h0


@pytest.mark.parametrize("target", [0.7, -1.5, 0.01, 1e-4])
@pytest.mark.parametrize("r0", [2.0, 14.0, 100.0])
def test_h0_equal_ts_overshoots_by_less_than_d(target, r0):
    """With h0 = Ts (the paper's choice) the explicit position update of eq. 22 can pass the
    target in the last step, by less than d = r0·h0²; h0 ≥ 1.5·Ts removes it (test above)."""
    td = TrackingDifferentiator(r0, TS, rate_limit_rad_s=1e6, h0=TS, kinematic=False)
    a, _w, _ = run_planner(td, target, int(4.0 * math.sqrt(abs(target) / r0) / TS) + 200)
    over = (a - target) * math.copysign(1.0, target)
    assert over.max() < r0 * TS * TS
    assert a[-1] == pytest.approx(target, abs=1e-12)


def test_fhan_is_bounded_by_r0_and_odd():
    rng = np.random.default_rng(1)
    for x1, x2 in rng.normal(scale=[1.0, 3.0], size=(2000, 2)):
        u = fhan(x1, x2, 10.0, 0.01)
        assert abs(u) <= 10.0 * (1 + 1e-12)
        assert fhan(-x1, -x2, 10.0, 0.01) == pytest.approx(-u, abs=1e-9)
    assert fhan(0.0, 0.0, 10.0, 0.01) == 0.0


def test_fhan_far_away_is_full_braking_or_acceleration():
    # far below the target at rest: full acceleration towards it
    assert fhan(-1.0, 0.0, 5.0, 0.005) == pytest.approx(5.0)
    # at the target but moving fast towards +: brake at full
    assert fhan(0.0, 2.0, 5.0, 0.005) == pytest.approx(-5.0)


@pytest.mark.parametrize("bad", [(0.0, 0.01), (1.0, 0.0), (-1.0, 0.01)])
def test_fhan_refuses_non_positive_d(bad):
    with pytest.raises(ValueError):
        fhan(0.1, 0.0, *bad)


def test_rate_clamp_and_kinematic_scaling():
    td = TrackingDifferentiator(50.0, TS, rate_limit_rad_s=1.0, kinematic=False)
    _a, w, _ = run_planner(td, 1.4, 600)
    assert np.max(np.abs(w)) <= 1.0 + 1e-12
    assert np.max(w) == pytest.approx(1.0)
    tdk = TrackingDifferentiator(50.0, TS, rate_limit_rad_s=1.0, h0=1.5 * TS, kinematic=True)
    a, w, _ = run_planner(tdk, 0.75, 600)
    lim = 1.0 / np.cos(a)
    assert np.all(np.abs(w) <= lim + 1e-12)
    assert np.max(w) > 1.2  # uses the faster rate available at large angles
    over = a - 0.75
    assert over.max() <= 1e-12
    assert a[-1] == pytest.approx(0.75, abs=1e-12)


def test_preview_equals_rolling_the_planner_and_leaves_state():
    td = TrackingDifferentiator(14.0, TS, rate_limit_rad_s=1.1)
    for _ in range(30):
        td.step(0.6)
    n = 20
    alpha = np.zeros(n + 1)
    omega = np.zeros(n + 1)
    acc = np.zeros(n)
    state = (td.alpha, td.omega)
    td.preview(0.6, alpha, omega, acc)
    assert (td.alpha, td.omega) == state
    a, w, ac = run_planner(td, 0.6, n)
    np.testing.assert_array_equal(alpha, a)
    np.testing.assert_array_equal(omega, w)
    np.testing.assert_array_equal(acc, ac)


def _literal_fhan(x1, x2, r0, h0):
    """Eq. 21 transcribed literally (sign with sign(0) = 0), to check the implementation."""
    sign = np.sign
    d = r0 * h0**2
    a0 = h0 * x2
    y = x1 + a0
    a1 = math.sqrt(d * (d + 8 * abs(y)))
    a2 = a0 + sign(y) * (a1 - d) / 2
    sy = (sign(y + d) - sign(y - d)) / 2
    a = (a0 + y - a2) * sy + a2
    sa = (sign(a + d) - sign(a - d)) / 2
    return -r0 * (a / d - sign(a)) * sa - r0 * sign(a)


def test_fhan_equals_eq21_transcribed_literally():
    rng = np.random.default_rng(11)
    r0, h0 = 14.0, 0.0075
    d = r0 * h0 * h0
    points = list(rng.normal(scale=[0.05, 0.5], size=(5000, 2)))
    points += [(d, 0.0), (-d, 0.0), (0.0, 0.0), (d / 2, 0.0), (0.0, d / h0), (2 * d, -d / h0)]
    for x1, x2 in points:
        assert fhan(x1, x2, r0, h0) == pytest.approx(_literal_fhan(x1, x2, r0, h0), abs=1e-12)


@pytest.mark.parametrize("kinematic", [True, False])
def test_preview_with_a_moving_command_equals_stepping_the_planner(kinematic):
    """The inlined preview roll gives the same numbers as _advance, command moving and clipped."""
    td = TrackingDifferentiator(14.0, TS, 1.1, kinematic=kinematic, max_angle_rad=0.75)
    for _ in range(10):
        td.step(0.3)
    n, rate, limit = 30, 0.9, 0.42
    alpha, omega, acc = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n)
    td.preview(0.3, alpha, omega, acc, rate, limit)
    a, w, c, r = td.alpha, td.omega, 0.3, rate
    assert (alpha[0], omega[0]) == (a, w)
    for j in range(n):
        a, w, ac = td._advance(a, w, c, r)
        assert (alpha[j + 1], omega[j + 1], acc[j]) == (a, w, ac)
        c += TS * r
        if c > limit:
            c, r = limit, 0.0
    assert r == 0.0  # the command reached its limit inside the preview


@pytest.mark.parametrize("margin", [0.0, 0.004])
def test_preview_stops_a_moving_command_at_the_stop(margin):
    """With ``command_stop_rad`` the extrapolated command ends there (in the direction of its
    rate; within ``command_stop_margin_rad`` of it, it is the stop, held): the preview
    equals one with the command clamped at the stop by hand."""
    n = 40
    td = TrackingDifferentiator(14.0, TS, rate_limit_rad_s=1.0, h0=1.5 * TS, kinematic=False)
    td.reset(0.0, 0.0)
    for rate, stop in ((0.5, 0.02), (-0.5, -0.03)):
        a, w, acc = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n)
        td.preview(0.0, a, w, acc, rate, math.inf, stop, margin)
        # by hand: the planner tracking c(j) = clamp(j·Ts·rate), with the rate as its z2 shift
        x1, x2, c, r = 0.0, 0.0, 0.0, rate
        trigger = stop - math.copysign(margin, rate)
        for j in range(n):
            x1, x2, _ = td._advance(x1, x2, c, r)
            assert (a[j + 1], w[j + 1]) == pytest.approx((x1, x2), abs=1e-15)
            c += TS * r
            if r != 0.0 and (c - trigger) * r > 0.0:
                c, r = stop, 0.0
        assert abs(a[-1]) <= abs(stop) + 1e-3  # the plan does not run away past the stop


DEG = math.pi / 180.0


def approach(min_jump_deg: float = 1.0) -> FinalApproach:
    """The defaults: hold back 0.5°, creep at 3°/s from 0.5° before, end 0.05° short."""
    return FinalApproach(0.5 * DEG, 3.0 * DEG, 0.5 * DEG, 0.05 * DEG, min_jump_deg * DEG)


def test_final_approach_holds_back_a_jump_towards_zero_and_creeps_onto_it():
    ap = approach()
    # park from 30°: held back 0.5° short of 0° while the plan is far away
    assert ap.command(0.0, 30.0 * DEG, TS) == pytest.approx(0.5 * DEG)
    assert ap.active
    assert ap.command(0.0, 20.0 * DEG, TS) == pytest.approx(0.5 * DEG)
    # within 0.5° of the held-back point: the command creeps at 3°/s and, once within the
    # 0.05° stopping distance, is the target; it goes on creeping wherever the plan is
    cmds = [ap.command(0.0, (0.9 if k == 0 else 5.0) * DEG, TS) for k in range(40)]
    steps = np.diff([0.5 * DEG, *cmds])
    n = round((0.5 - 0.05) / (3.0 * TS))  # creep steps before the end
    assert steps[: n - 1] == pytest.approx(-3.0 * DEG * TS)
    assert cmds[n - 1] == 0.0 and cmds[-1] == 0.0 and not ap.active


@pytest.mark.parametrize(
    ("previous", "target", "plan"),
    [
        (None, 40.0, 0.0),  # away from 0°: the moment brakes the fin itself
        (None, -10.0, 30.0),  # across 0°
        (None, 43.0, -43.0),  # across 0°, same magnitude
        (10.2, 10.0, 10.3),  # a moving command (0.2° per step)
        (None, 0.0, 0.0),  # already there
        (None, 10.0, 10.6),  # a jump smaller than the 1° minimum
    ],
)
def test_final_approach_passes_other_moves_unchanged(previous, target, plan):
    ap = approach()
    if previous is not None:
        assert ap.command(previous * DEG, plan * DEG, TS) == previous * DEG
    assert ap.command(target * DEG, plan * DEG, TS) == target * DEG
    assert not ap.active


def test_final_approach_ignores_a_command_stream_towards_zero():
    """A command in frames (0.3° per step towards 0°: faster than the pump follows in one
    step, but below the minimum jump) never engages it."""
    ap = approach()
    for k in range(60):
        target = (20.0 - 0.3 * k) * DEG
        assert ap.command(target, target + 0.5 * DEG, TS) == target
        assert not ap.active


def test_final_approach_short_move_a_new_target_and_reset():
    ap = approach(min_jump_deg=0.0)
    # a move shorter than the hold-back is held back by its own length: it creeps all the way
    assert ap.command(10.0 * DEG, 10.2 * DEG, TS) == pytest.approx((10.2 - 3.0 * TS) * DEG)
    # a jump to a new target nearer to 0° while it runs: held back from the new target
    ap = approach()
    ap.command(0.0, 30.0 * DEG, TS)
    assert ap.active
    assert ap.command(5.0 * DEG, 29.0 * DEG, TS) == pytest.approx(5.5 * DEG) and ap.active
    # after a reset the next set-point is compared with the planned angle
    ap.command(0.0, 30.0 * DEG, TS)
    ap.reset()
    assert not ap.active and math.isnan(ap.target)
    assert ap.command(0.0, 30.0 * DEG, TS) == pytest.approx(0.5 * DEG)


def test_final_approach_follows_a_small_change_on_its_path():
    """A change below the minimum jump while the approach runs (jitter of a held set-point)
    moves the target; the approach goes on unless the change takes the target across 0°,
    beyond the plan, or away from it."""
    ap = approach()
    ap.command(0.0, 30.0 * DEG, TS)
    assert ap.command(0.02 * DEG, 29.0 * DEG, TS) == pytest.approx(0.52 * DEG) and ap.active
    # no more held back than is left to go: the plan 0.3° from the new target
    assert ap.command(0.0, 0.3 * DEG, TS) == pytest.approx(0.3 * DEG - 3.0 * DEG * TS)
    assert ap.active and ap.creeping
    # across 0° it ends
    assert ap.command(-0.02 * DEG, 0.28 * DEG, TS) == -0.02 * DEG and not ap.active
    # so does a change away from 0°, beyond the plan
    ap = approach()
    ap.command(0.0, 30.0 * DEG, TS)
    ap.command(0.0, 0.3 * DEG, TS)
    assert ap.active
    assert ap.command(0.4 * DEG, 0.3 * DEG, TS) == 0.4 * DEG and not ap.active


def test_final_approach_creeps_with_a_start_distance_of_zero():
    """The planner settles on the held-back point only to rounding, possibly a hair beyond
    it: a start distance of 0 must still start the creep there."""
    ap = FinalApproach(0.5 * DEG, 3.0 * DEG, 0.0, 0.05 * DEG, 1.0 * DEG)
    assert ap.command(0.0, 30.0 * DEG, TS) == pytest.approx(0.5 * DEG)
    assert not ap.creeping
    assert ap.command(0.0, 0.5 * DEG + 1e-16, TS) == pytest.approx((0.5 - 3.0 * TS) * DEG)
    assert ap.creeping


def test_final_approach_refuses_bad_settings():
    with pytest.raises(ValueError, match="hold-back > 0"):
        FinalApproach(0.0, 0.05, 0.01)
    with pytest.raises(ValueError, match="creep rate > 0"):
        FinalApproach(0.01, 0.0, 0.01)
    with pytest.raises(ValueError, match="stopping distance"):
        FinalApproach(0.01, 0.05, 0.01, end_rad=0.02)
    with pytest.raises(ValueError, match="must be >= 0"):
        FinalApproach(0.01, 0.05, -0.01)


@pytest.mark.parametrize(
    ("x1", "x2", "expected"),
    [(1e300, 0.0, -10.0), (1e308, 0.0, -10.0), (-1e308, 0.0, 10.0), (math.inf, 0.0, -10.0),
     (0.0, math.inf, -10.0), (0.0, -math.inf, 10.0)],
)  # fmt: skip
def test_fhan_far_beyond_any_range_is_still_full_braking(x1, x2, expected):
    """Before: d·(d + 8|y|) overflowed, a1 = inf and (−inf)·fsg = NaN, breaking |u| ≤ r0."""
    assert fhan(x1, x2, 10.0, 0.01) == expected


def test_fhan_nan_in_nan_out():
    assert math.isnan(fhan(math.nan, 0.0, 10.0, 0.01))
    assert math.isnan(fhan(0.0, math.nan, 10.0, 0.01))


@pytest.mark.parametrize(
    ("r0", "h0"),
    [(1e-200, 1e-100), (1e300, 1e10), (math.inf, 0.01), (math.nan, 0.01), (10.0, math.nan)],
)
def test_fhan_and_the_planner_refuse_a_d_that_is_zero_or_not_finite(r0, h0):
    """Before: d underflowed to 0 (ZeroDivisionError) or r0 = inf / NaN passed the guard."""
    with pytest.raises(ValueError, match="d = r0"):
        fhan(0.1, 0.0, r0, h0)
    with pytest.raises(ValueError):
        TrackingDifferentiator(r0, 0.005, 1.0, h0=h0)


def test_the_planner_refuses_a_non_finite_rate_limit():
    """Before: NaN passed (every clamp comparison false: the rate clamp silently off)."""
    for bad in (math.nan, math.inf, 0.0):
        with pytest.raises(ValueError, match="finite and positive"):
            TrackingDifferentiator(14.0, 0.005, bad)


def test_the_rate_clamp_stays_finite_beyond_the_cos_floor() -> None:
    """1/cos α grows without bound towards 90°: past the floor (the planner's angle cap,
    45° by default) the clamp stays at its value there (a mutation review: removing the
    floor failed no test)."""
    import math

    from fincontroller.control.td import TrackingDifferentiator

    td = TrackingDifferentiator(100.0, 0.005, 1.0)
    at45 = td.rate_limit_at(math.radians(45.0))
    assert at45 == pytest.approx(1.0 / math.cos(math.radians(45.0)))
    assert td.rate_limit_at(math.radians(70.0)) == at45 == td.rate_limit_at(math.radians(-89.0))
