"""Fin PID (eq. 42) and swashplate PD (eq. 39): anti-windup, incomplete derivative, limits."""

import math

import pytest

from fincontroller.control.config import DEG
from fincontroller.control.fin import MAX_SKIPPED_FIN_STEPS, FinServo
from fincontroller.control.pid import FinPid, PidGains
from fincontroller.control.registry import build_fin_servo
from fincontroller.control.swashplate import SwashPdGains, SwashplatePD
from fincontroller.controller_config import load_controller_config


def pid(kp=1.0, ki=0.0, kd=0.0, beta=0.5, il=1.0, limit=10.0):
    gains = PidGains(kp, ki, kd, beta, il, error_unit_rad=1.0, output_unit_rad=1.0)
    return FinPid("t", gains, ts_s=0.01, swash_limit_rad=limit)


def test_pid_integral_is_clamped_and_unwinds_at_once():
    c = pid(kp=0.0, ki=1.0, il=0.05)
    c.reset(0.0, 0.0)
    for _ in range(1000):  # e = 1 for 10 s: the raw sum would be 10
        c.step(1.0, 0.0, 0.0)
    assert c.integral_rad_s == pytest.approx(0.05)
    u = c.step(-1.0, 0.0, 0.0)  # error reverses: the integral leaves the clamp immediately
    assert c.integral_rad_s == pytest.approx(0.04)
    assert u == pytest.approx(0.04)


def test_pid_integral_is_clamped_from_below_too():
    """(A mutation review: dropping the lower clamp failed no test.)"""
    c = pid(kp=0.0, ki=1.0, il=0.05)
    c.reset(0.0, 0.0)
    for _ in range(1000):
        c.step(-1.0, 0.0, 0.0)
    assert c.integral_rad_s == pytest.approx(-0.05)


def test_pid_incomplete_derivative_decays_by_beta():
    c = pid(kp=0.0, ki=0.0, kd=0.1, beta=0.5)
    c.reset(0.0, 0.0)
    u0 = c.step(0.2, 0.0, 0.0)  # error steps 0 → 0.2
    assert u0 == pytest.approx(0.1 * 0.5 * 0.2 / 0.01)
    u1 = c.step(0.2, 0.0, 0.0)
    u2 = c.step(0.2, 0.0, 0.0)
    assert u1 == pytest.approx(0.5 * u0)
    assert u2 == pytest.approx(0.25 * u0)


def test_pid_output_is_limited_to_the_swashplate_range():
    c = pid(kp=100.0, limit=30 * DEG)
    c.reset(0.0, 0.0)
    assert c.step(1.0, 0.0, 0.0) == pytest.approx(30 * DEG)
    assert c.step(-1.0, 0.0, 0.0) == pytest.approx(-30 * DEG)


def test_pid_gain_reading_converts_paper_units_to_si():
    cfg = load_controller_config()
    servo = build_fin_servo("pid1", cfg)
    law = servo.law
    # e = 1° of fin error → u = K_fp volts → 3° of swashplate per volt.
    law.reset(0.0, 0.0)
    u = law.step(1 * DEG, 0.0, 0.0)
    p = law.gains
    expected_p = 0.5409 * 3 * DEG
    expected_i = 1.7892 * 3 * DEG * 0.005
    expected_d = 0.00228 * 3 * DEG * (1 - 0.9) / 0.005
    assert p.kp == 0.5409
    assert u == pytest.approx(expected_p + expected_i + expected_d, rel=1e-9)


def test_pd_proportional_and_incomplete_derivative():
    pd = SwashplatePD(SwashPdGains(1.0, 0.01, 0.5, 0.001, current_limit_a=100.0))
    pd.reset()
    u0 = pd.step(0.1, 0.0)
    assert u0 == pytest.approx(0.1 + 0.01 * 0.5 * 0.1 / 0.001)
    u1 = pd.step(0.1, 0.0)
    assert u1 - 0.1 == pytest.approx(0.5 * (u0 - 0.1))


@pytest.mark.parametrize("ticks", [2, 5, 40])
def test_pd_across_a_gap_equals_the_ticks_of_a_linearly_moving_error(ticks: int) -> None:
    """``step(…, ticks=n)``: the derivative over n·T_s, the filter decayed by β^n — what n
    ticks would have given with the error moving linearly over the gap. Before, the whole
    change was divided by one T_s: after 40 ms a 17-fold kick (full reverse valve)."""
    gains = SwashPdGains(1.0, 0.01, 0.5, 0.001, current_limit_a=100.0)
    gap, ref = SwashplatePD(gains), SwashplatePD(gains)
    for pd in (gap, ref):
        pd.reset()
        pd.step(0.1, 0.0)
    e0, e1 = 0.1, -0.3
    u_gap = gap.step(e1, 0.0, ticks)
    for k in range(1, ticks + 1):
        u_ref = ref.step(e0 + (e1 - e0) * k / ticks, 0.0)
    assert u_gap == pytest.approx(u_ref, rel=1e-12)
    assert gap.step(e1, 0.0) == pytest.approx(ref.step(e1, 0.0), rel=1e-12)


def test_fin_servo_keeps_its_fin_steps_on_the_grid_across_missed_ticks() -> None:
    """Fin steps every 5 base deadlines; a gap of missed ticks advances the phase, a fin-step
    deadline inside the gap is counted and the law runs on the tick after it. Before, the
    phase counted executed ticks only: every later fin step shifted by the gap."""
    cfg = load_controller_config()
    inner = build_fin_servo("pid1", cfg)
    steps: list[int] = []

    class RecordingLaw:
        name, ts_s, telemetry = "record", inner.law.ts_s, inner.law.telemetry

        def reset(self, fin, swash, rate=0.0):
            inner.law.reset(fin, swash, rate)

        def skip(self, cmd):
            inner.law.skip(cmd)

        def step(self, *a):
            steps.append(now[0])
            return inner.law.step(*a)

    servo = FinServo(RecordingLaw(), inner.pd)
    servo.reset(0.0, 0.0)
    now = [0]  # the base tick being run
    servo.tick(0.1, 0.0, 0.0)  # tick 0: a fin step
    missed = []
    for now[0], ticks in [(1, 1), (2, 1), (4, 2), (5, 1), (9, 4), (10, 1), (17, 7), (18, 1)]:
        servo.tick(0.1, 0.0, 0.0, True, ticks)
        missed.append(servo.fin_steps_missed)
    for now[0] in range(19, 31):
        servo.tick(0.1, 0.0, 0.0)
    # on the grid (0, 5, 10, 20, 25, 30); 15 fell into the gap 11…16: the law ran at 17
    assert steps == [0, 5, 10, 17, 20, 25, 30]
    assert missed == [0, 0, 0, 0, 0, 0, 1, 0]
    # a gap that ends on a deadline: 31…34 missed, tick 35 is on the grid (no fin-step
    # deadline was missed; a mutation review: counting this tick's own gave 1)
    now[0] = 35
    servo.tick(0.1, 0.0, 0.0, True, 5)
    assert servo.fin_steps_missed == 0 and steps[-1] == 35
    now[0] = 45  # 36…44 missed, 40 among them: one
    servo.tick(0.1, 0.0, 0.0, True, 10)
    assert servo.fin_steps_missed == 1 and steps[-1] == 45


def test_pd_output_clipped_to_rated_current():
    pd = SwashplatePD(SwashPdGains(1.0, 0.0, 0.0, 0.001, current_limit_a=0.01))
    assert pd.step(1.0, 0.0) == 0.01
    assert pd.step(-1.0, 0.0) == -0.01


def test_pd_gives_a_neutral_valve_on_a_non_finite_sample_and_keeps_its_state():
    """One NaN sample must not stay in the derivative state: the valve is neutral for that
    tick, and the next ticks are as if it had not come."""
    gains = SwashPdGains(1.0, 0.01, 0.5, 0.001, current_limit_a=100.0)
    clean, hit = SwashplatePD(gains), SwashplatePD(gains)
    expected = [clean.step(0.1, 0.0), clean.step(0.1, 0.01), clean.step(0.1, 0.02)]
    got = [hit.step(0.1, 0.0)]
    for bad in ((0.1, math.nan), (math.inf, 0.0), (math.nan, math.nan)):
        assert hit.step(*bad) == 0.0
        assert hit.output_a == 0.0
    got += [hit.step(0.1, 0.01), hit.step(0.1, 0.02)]
    assert got == expected


def test_pid_holds_its_set_point_on_a_non_finite_sample_and_counts_it():
    """A NaN fin angle or command holds the last set-point and the state (before: the NaN
    entered the integral and the output stayed 0 for good, uncounted)."""
    clean, hit = pid(kp=1.0, ki=2.0, kd=0.01), pid(kp=1.0, ki=2.0, kd=0.01)
    expected = [clean.step(0.1, 0.0, 0.0), clean.step(0.1, 0.02, 0.0), clean.step(0.1, 0.04, 0.0)]
    first = hit.step(0.1, 0.0, 0.0)
    assert hit.step(0.1, math.nan, 0.0) == first
    assert hit.step(math.inf, 0.02, 0.0) == first
    assert hit.telemetry.rejected_inputs == 2
    assert math.isfinite(hit.integral_rad_s)
    got = [first, hit.step(0.1, 0.02, 0.0), hit.step(0.1, 0.04, 0.0)]
    assert got == expected
    hit.reset(0.0, 0.0)
    assert hit.telemetry.rejected_inputs == 2  # cumulative, as the MPC's counters


def test_bad_beta_is_refused():
    with pytest.raises(ValueError):
        SwashplatePD(SwashPdGains(1.0, 0.0, 1.0, 0.001, 0.01))
    with pytest.raises(ValueError):
        pid(beta=1.0)


def test_fin_servo_runs_law_every_fifth_tick():
    cfg = load_controller_config()
    inner = build_fin_servo("pid1", cfg)
    calls = []

    class CountingLaw:
        name, ts_s, telemetry = "count", inner.law.ts_s, inner.law.telemetry

        def reset(self, fin, swash, rate=0.0):
            inner.law.reset(fin, swash, rate)

        def skip(self, cmd):
            inner.law.skip(cmd)

        def step(self, *a):
            calls.append(a)
            return inner.law.step(*a)

    servo = FinServo(CountingLaw(), inner.pd)
    assert servo.decimation == 5
    servo.reset(0.0, 0.0)
    for _ in range(20):
        servo.tick(0.1, 0.0, 0.0)
    assert len(calls) == 4


def test_fin_servo_gives_an_observing_law_the_ticks_in_between():
    """A law whose observer runs at the base tick (``observer_substeps``) gets each tick's
    samples between its fin steps through ``observe``, in order."""
    cfg = load_controller_config()
    inner = build_fin_servo("pid1", cfg)
    events = []

    class ObservingLaw:
        name, ts_s, telemetry = "obs", inner.law.ts_s, inner.law.telemetry
        observer_substeps = 5

        def reset(self, fin, swash, rate=0.0):
            pass

        def skip(self, cmd):
            events.append(("skip", cmd))

        def step(self, cmd, fin, swash, fin_fresh=True):
            events.append(("step", fin))
            return 0.0

        def observe(self, fin, swash, fin_fresh=True):
            events.append(("observe", fin))

    servo = FinServo(ObservingLaw(), inner.pd)
    servo.reset(0.0, 0.0)
    for k in range(10):
        servo.tick(0.1, float(k), 0.0)
    assert events == [("step", 0.0)] + [("observe", float(k)) for k in range(1, 5)] + [
        ("step", 5.0)
    ] + [("observe", float(k)) for k in range(6, 10)]

    ObservingLaw.observer_substeps = 3  # observes 3 times per fin step, the servo ticks 5
    with pytest.raises(ValueError, match="observes 3 times"):
        FinServo(ObservingLaw(), inner.pd)


def test_fin_servo_gives_a_plain_law_the_held_fin_sample_unflagged():
    """A law without an observer at the tick (the PIDs) is not told that a fin sample is a
    held one: it gets the held value, with the three arguments of ``FinAngleLaw.step``, and
    returns what it returns for a fresh one. (Passing it the flag would raise a TypeError:
    the PID's step takes three arguments.)"""
    cfg = load_controller_config()
    fresh, held = build_fin_servo("pid1", cfg), build_fin_servo("pid1", cfg)
    for servo in (fresh, held):
        servo.reset(0.0, 0.0)
    for k in range(20):
        a = fresh.tick(0.1, 0.001 * k, 0.0)
        b = held.tick(0.1, 0.001 * k, 0.0, k % 2 == 0)
        assert a == b


def test_fin_servo_lets_an_eso_at_ts_correct_on_a_held_sample():
    """With the ESO at Ts (``mpc.eso.rate: fin_loop``) the fin step's correction is the
    period's only one: a held sample there is corrected on, as a fresh one would be."""
    cfg = load_controller_config(overrides=["mpc.eso.rate=fin_loop"])
    fresh, held = build_fin_servo("mpc", cfg), build_fin_servo("mpc", cfg)
    for servo in (fresh, held):
        servo.reset(0.1, 0.0)
    for k in range(20):
        fin = 0.1 + 1e-4 * (k // 2)  # every other tick brings no new sample
        a = fresh.tick(0.2, fin, 0.01)
        b = held.tick(0.2, fin, 0.01, k % 2 == 0)
        assert a == pytest.approx(b, abs=1e-12)
    assert held.law.eso.x1 == pytest.approx(fresh.law.eso.x1, abs=1e-15)


def test_fin_servo_refuses_non_integer_rate_ratio():
    # the configuration refuses it at load (tests/unit/test_config_errors.py); the servo
    # itself still does for laws built without it
    with pytest.raises(ValueError, match="whole number of ticks"):
        load_controller_config(overrides=["fin_loop_period_s=0.0025", "base_tick_s=0.001"])
    law = pid()  # ts 0.01 s
    pd = SwashplatePD(SwashPdGains(1.0, 0.0, 0.0, 0.004, current_limit_a=0.01))
    with pytest.raises(ValueError, match="whole multiple"):
        FinServo(law, pd)


def test_unknown_controller_name():
    with pytest.raises(ValueError, match="unknown controller"):
        build_fin_servo("lqr", load_controller_config())


def test_servo_output_is_finite_for_normal_input():
    servo = build_fin_servo("pid2", load_controller_config())
    servo.reset(0.0, 0.0)
    assert math.isfinite(servo.tick(0.5, 0.1, 0.0))
    assert isinstance(servo, FinServo)


@pytest.mark.parametrize("periods", [2, 3, 8])
def test_pid_after_skipped_periods_equals_the_steps_of_a_linearly_moving_error(
    periods: int,
) -> None:
    """``skip()`` for each missed fin-step deadline, then ``step``: what the missed steps
    would have given with the error moving linearly over the gap (the integral's rectangle
    sum, the derivative over n·T_s, the filter decayed by β^n), as the swashplate PD does.
    Before, the step took the gap for one T_s: a derivative kick n times too large and an
    integral short by the gap."""
    gap, ref = pid(kp=0.5, ki=3.0, kd=0.2, beta=0.4), pid(kp=0.5, ki=3.0, kd=0.2, beta=0.4)
    for c in (gap, ref):
        c.reset(0.0, 0.0)
        c.step(0.1, 0.0, 0.0)  # e0 = 0.1
    e0, e1 = 0.1, -0.2
    for _ in range(periods - 1):
        gap.skip(0.1)
    u_gap = gap.step(0.1, 0.1 - e1, 0.0)
    for k in range(1, periods + 1):
        u_ref = ref.step(0.1, 0.1 - (e0 + (e1 - e0) * k / periods), 0.0)
    assert u_gap == pytest.approx(u_ref, rel=1e-12)
    assert gap.integral_rad_s == pytest.approx(ref.integral_rad_s, rel=1e-12)
    # and one period again afterwards
    assert gap.step(0.1, 0.3, 0.0) == pytest.approx(ref.step(0.1, 0.3, 0.0), rel=1e-12)


def test_fin_servo_skips_each_missed_fin_step_but_the_one_it_runs_late() -> None:
    """A gap over fin-step deadlines: the law's ``skip`` for each missed deadline except the
    one whose step runs late on this tick; all of them when this tick is itself a deadline
    (its own step runs on time)."""
    cfg = load_controller_config()
    inner = build_fin_servo("pid1", cfg)
    calls: list[str] = []

    class RecordingLaw:
        name, ts_s, telemetry = "record", inner.law.ts_s, inner.law.telemetry

        def reset(self, fin, swash, rate=0.0):
            pass

        def skip(self, cmd):
            calls.append("skip")

        def step(self, *a):
            calls.append("step")
            return 0.0

    servo = FinServo(RecordingLaw(), inner.pd)
    servo.reset(0.0, 0.0)
    servo.tick(0.1, 0.0, 0.0)  # tick 0: a fin step
    calls.clear()
    servo.tick(0.1, 0.0, 0.0, True, 17)  # ticks 1…16 missed (5, 10, 15), tick 17 late
    assert calls == ["skip", "skip", "step"] and servo.fin_steps_missed == 3
    calls.clear()
    servo.tick(0.1, 0.0, 0.0, True, 8)  # 18…24 missed (20), tick 25 a deadline of its own
    assert calls == ["skip", "step"] and servo.fin_steps_missed == 1
    calls.clear()
    servo.tick(0.1, 0.0, 0.0, True, 3)  # 26, 27 missed, no deadline among them: tick 28
    assert calls == [] and servo.fin_steps_missed == 0
    calls.clear()
    servo.tick(0.1, 0.0, 0.0, True, 502)  # 29…529 missed (100 deadlines), tick 530 its own
    assert servo.fin_steps_missed == 100
    assert calls == ["skip"] * MAX_SKIPPED_FIN_STEPS + ["step"]  # the tick stays short
