"""The composed law TD → ESO → MPC (build from config, limits, robustness, closed loop)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fincontroller.control.base import FinAngleLaw
from fincontroller.control.eso import NonlinearEso
from fincontroller.control.eso_mpc import build_eso_mpc, physical_params
from fincontroller.control.model import eq17_coefficients
from fincontroller.control.registry import available_controllers, build_fin_servo
from fincontroller.controller_config import load_controller_config
from fincontroller.settings import ConfigError


@pytest.fixture(scope="module")
def cfg():
    return load_controller_config()


def test_registry_offers_and_builds_mpc(cfg):
    assert "mpc" in available_controllers(cfg)
    servo = build_fin_servo("mpc", cfg)
    assert isinstance(servo.law, FinAngleLaw)
    assert servo.decimation == 5


def nominal_loop(law, cfg, command_deg, seconds, d_of_t=lambda t: 0.0, x0=0.0):
    """The law on its own nominal model (integrated at 0.1 ms), given the samples of every
    base tick (``observe``) between its fin steps when its observer runs at the tick."""
    e = eq17_coefficients(physical_params(cfg))
    x = np.array([math.radians(x0), 0.0, 0.0])
    sw = 0.0
    law.reset(x[0], 0.0)
    fin, sps = [], []
    ticks = law.observer_substeps
    per_tick = round(law.ts_s / ticks / 1e-4)
    for k in range(round(seconds / law.ts_s)):
        t = k * law.ts_s
        sp = law.step(math.radians(command_deg(t)), x[0], sw)
        sps.append(sp)
        for j in range(ticks):
            if j:
                law.observe(x[0], sw)
            for i in range(per_tick):
                ti = t + (j * per_tick + i) * 1e-4
                sw += (sp - sw) * 1e-4 / 0.010  # swashplate loop ≈ first-order lag, 10 ms
                # rocker kinematics y = R·sin α: the same flow turns the fin 1/cos α faster
                dx3 = -e.a3 * x[2] - e.a2 * x[1] + e.b * sw / math.cos(x[0]) + d_of_t(ti)
                x = x + 1e-4 * np.array([x[1], x[2], dx3])
        fin.append(x[0])
    return np.degrees(fin), np.array(sps)


def test_step_on_the_nominal_model_without_overshoot_and_within_limits(cfg):
    law = build_eso_mpc(cfg)
    fin, sps = nominal_loop(law, cfg, lambda t: 40.0 if t >= 0.05 else 0.0, 1.6)
    assert fin.max() <= 40.0 * 1.005
    assert abs(fin[-1] - 40.0) < 0.05
    assert np.all(np.abs(sps) <= cfg.swash_limit_rad + 1e-12)
    du = cfg.mpc.swash_rate_deg_s * math.pi / 180 * cfg.fin_loop_period_s
    # the set-point's increments respect the rate limit (scaled by 1/cos α at most 1/cos 43°)
    assert np.max(np.abs(np.diff(sps))) <= du / math.cos(math.radians(43.0)) + 1e-9
    t = law.telemetry
    assert t.qp_fallbacks == 0 and t.qp_failures_in_row == 0


def test_fallback_count_stays_cumulative_across_a_reset(cfg):
    """ControllerDiagnostics.QpFallbackCount is a cumulative count (docs/can.md): a reset
    (every entry into an active mode) clears the streak, not the count."""
    law = build_eso_mpc(cfg)
    law.reset(0.1, 0.05)
    for _ in range(3):
        law.step(0.2, math.nan, 0.05)
    assert law.telemetry.qp_fallbacks == 3 and law.telemetry.qp_failures_in_row == 3
    law.reset(0.1, 0.05)
    assert law.telemetry.qp_fallbacks == 3 and law.telemetry.qp_failures_in_row == 0
    law.step(0.2, 0.1, 0.05)
    assert law.telemetry.qp_fallbacks == 3 and law.telemetry.qp_failures_in_row == 0


class _FailingBackend:
    """A solver that never reports an optimum (the iteration cap, every step)."""

    name = "failing"

    def __init__(self, n: int) -> None:
        self.x = np.zeros(n)
        self.iterations = 200

    def solve(self, g, lo, hi) -> bool:
        return False


def test_the_fallback_move_is_clipped_to_the_swashplate_limits(cfg):
    """On every fallback the law applies the unconstrained move clipped to the increment
    and magnitude limits (eq. 37, 38). Before, no test forced a fallback inside the law:
    dropping either clip passed. A 40° step asks for far more than either limit allows."""
    law = build_eso_mpc(cfg)
    law.solver.backend = _FailingBackend(law.mpc.n)
    spec = law.mpc.spec
    law.reset(0.0, 0.0)
    u_prev, moves = 0.0, []
    for _ in range(60):  # a fin that does not move (stuck): the law asks for ever more
        u = law.step(math.radians(40.0), 0.0, u_prev)
        moves.append((u, u - u_prev))
        u_prev = u
    assert law.telemetry.qp_fallbacks >= 30  # most steps needed the QP (some skip it)
    assert all(spec.u_min - 1e-12 <= u <= spec.u_max + 1e-12 for u, _ in moves)
    assert all(spec.du_min - 1e-12 <= du <= spec.du_max + 1e-12 for _, du in moves)
    assert max(u for u, _ in moves) == pytest.approx(spec.u_max)  # the magnitude limit bound
    assert max(du for _, du in moves) == pytest.approx(spec.du_max)  # so did the rate limit


def test_a_diverged_observer_is_reset_and_counted(cfg):
    """The ESO restart on a non-finite estimate is a fallback too: counted, cumulatively."""
    law = build_eso_mpc(cfg)
    law.reset(0.1, 0.05)
    law.step(0.1, 0.1, 0.05)
    assert law.telemetry.estimator_resets == 0
    law.eso.x3 = math.inf  # what an overflow would leave behind
    u = law.step(0.1, 0.1, 0.05)
    assert math.isfinite(u) and math.isfinite(law.telemetry.disturbance_estimate)
    assert law.telemetry.estimator_resets == 1
    # restarted like reset(): d̂ balances the swashplate in rate-equivalent units (α_s/cos α)
    c = math.cos(0.1) if cfg.model.kinematic_compensation else 1.0
    assert law.telemetry.disturbance_estimate == pytest.approx(-law.eso.b * 0.05 / c)
    law.reset(0.1, 0.05)
    assert law.telemetry.estimator_resets == 1


@pytest.mark.parametrize("rate", ["base_tick", "fin_loop"])
def test_rejects_a_constant_load_disturbance(rate):
    cfg = load_controller_config(overrides=[f"mpc.eso.rate={rate}"])
    law = build_eso_mpc(cfg)
    fin, _ = nominal_loop(
        law, cfg, lambda t: 10.0, 2.0, d_of_t=lambda t: 200.0 if t > 0.5 else 0.0, x0=10.0
    )
    assert abs(fin[-1] - 10.0) < 0.02
    assert law.telemetry.disturbance_estimate == pytest.approx(200.0, rel=0.05)


def test_observer_rate_from_config():
    """``mpc.eso.rate``: the ESO every base tick (Ts/tick sub-steps of eq. 30) or every Ts."""
    tick = build_eso_mpc(load_controller_config(overrides=["mpc.eso.rate=base_tick"]))
    assert tick.observer_substeps == 5 and tick.eso.ts == pytest.approx(0.001)
    slow = build_eso_mpc(load_controller_config(overrides=["mpc.eso.rate=fin_loop"]))
    assert slow.observer_substeps == 1 and slow.eso.ts == pytest.approx(0.005)
    with pytest.raises(ConfigError, match=r"mpc\.eso\.rate"):
        load_controller_config(overrides=["mpc.eso.rate=often"])


def _observer_after(law, observations):
    law.reset(0.1, 0.05)
    law.step(0.2, 0.1, 0.05)
    for fin, sw in observations:
        law.observe(fin, sw)
    law.step(0.2, 0.1004, 0.06)
    e = law.eso
    return (e.x1, e.x2, e.x3, e.d)


def test_unobserved_ticks_are_predicted_not_corrected():
    """A fin step after fewer ``observe`` calls than sub-steps (a harness that steps only, or
    non-finite samples) predicts the missing sub-steps with the last input, without
    correction; calls beyond the sub-steps are ignored; real samples are corrected on."""
    cfg = load_controller_config(overrides=["mpc.eso.rate=base_tick"])
    law = build_eso_mpc(cfg)
    step_only = _observer_after(law, [])
    assert _observer_after(law, [(math.nan, 0.05)] * 4) == step_only
    assert _observer_after(law, [(0.1001, math.inf), (math.nan, 0.05)] * 2) == step_only
    samples = [(0.1 + 1e-4 * i, 0.05 + 0.002 * i) for i in range(1, 5)]
    observed = _observer_after(law, samples)
    assert observed != step_only
    assert _observer_after(law, samples + [(0.3, 0.2)] * 3) == observed


def test_observer_at_the_tick_is_eq30_at_one_millisecond_on_every_sample():
    """Driven as FinServo drives it (step on every 5th tick, observe in between), the law's
    ESO equals a stand-alone ESO at 1 ms fed each tick: predict with the trapezoid of the last
    two clipped swashplate samples over cos α, then correct with the tick's fin angle. Non-finite
    samples (also on a fin-step tick) are predicted only, with the last input; a held fin
    sample (fin_fresh False, between fin steps and on one) is predicted with the tick's
    swashplate and not corrected on; a reset in the middle of a period restarts the sub-step
    count."""
    cfg = load_controller_config(overrides=["mpc.eso.rate=base_tick"])
    law = build_eso_mpc(cfg)
    ref = NonlinearEso(law.eso.a2, law.eso.a3, law.eso.b, theta=cfg.mpc.eso.theta,
                       k=cfg.mpc.eso.k, gamma=cfg.mpc.eso.gamma, lam=cfg.mpc.eso.lam,
                       ts=0.001, discretisation=cfg.mpc.eso.discretisation)  # fmt: skip
    umax = cfg.swash_limit_rad
    rng = np.random.default_rng(3)
    fin = 0.2 + np.cumsum(rng.normal(scale=2e-4, size=60))
    sw = np.clip(0.1 + np.cumsum(rng.normal(scale=0.01, size=60)), -umax, umax)
    sw[7] = 0.9  # beyond the swashplate limit: clipped before it enters the model
    # fin steps fall on k = 1, 6, 11, 16, 21, then (after the reset at 23) 24, 29, 34, …
    fin[11], fin[17], sw[31], sw[34] = math.nan, math.nan, math.inf, math.nan
    held = {13, 16, 27}  # no new fin frame: the fin sample is the one of the tick before
    for k in sorted(held):
        fin[k] = fin[k - 1]

    def start(k):
        law.reset(fin[k], sw[k])
        c = math.cos(fin[k])
        ref.reset(fin[k], sw[k] / c)
        return sw[k], sw[k] / c

    prev, last_in = start(0)
    phase = 0
    for k in range(1, 60):
        if k == 23:  # reset mid-period; the servo's next tick is a fin step
            prev, last_in = start(k)
            phase = 0
            continue
        fresh = k not in held
        if phase == 0:
            law.step(0.25, fin[k], sw[k], fresh)
        else:
            law.observe(fin[k], sw[k], fresh)
        phase = (phase + 1) % 5
        if math.isfinite(fin[k]) and math.isfinite(sw[k]):
            u = min(max(sw[k], -umax), umax)
            last_in = 0.5 * (u + prev) / math.cos(fin[k])
            prev = u
            ref.predict(last_in)
            if fresh:
                ref.correct(fin[k])
        else:
            ref.predict(last_in)
        e = law.eso
        assert (e.x1, e.x2, e.x3, e.d) == pytest.approx((ref.x1, ref.x2, ref.x3, ref.d), rel=1e-12)


def test_non_finite_inputs_never_raise_and_hold(cfg):
    law = build_eso_mpc(cfg)
    law.reset(0.1, 0.05)
    u0 = law.step(0.1, 0.1, 0.05)
    for bad in (math.nan, math.inf):
        u = law.step(0.2, bad, 0.05)
        assert u == u0
    assert law.telemetry.qp_fallbacks >= 2
    assert law.telemetry.rejected_inputs == 2
    u = law.step(0.2, 0.1, 0.05)
    assert math.isfinite(u)


def test_daqp_backend_selectable(cfg):
    law = build_eso_mpc(cfg, backend="daqp")
    assert law.solver.backend.name == "daqp"


def test_shifted_preview_cache_equals_full_recomputation(cfg):
    """With the command held, the law shifts last step's preview and reference instead of
    rolling the planner again; the set-points must be the same as a full recomputation."""
    cached, full = build_eso_mpc(cfg), build_eso_mpc(cfg)
    rng = np.random.default_rng(7)
    fin = np.cumsum(rng.normal(scale=2e-3, size=300))
    sw = rng.normal(scale=0.05, size=300)
    # a step away from 0°, then one back towards it (the final approach holds it back, then
    # creeps: the cache must stay valid through both)
    for law in (cached, full):
        law.reset(0.0, 0.0)
    for k in range(300):
        cmd = 0.6 if 10 <= k < 150 else 0.0
        full._preview_cmd = math.nan  # defeat the cache
        a = cached.step(cmd, fin[k], sw[k])
        b = full.step(cmd, fin[k], sw[k])
        assert a == pytest.approx(b, abs=1e-12)
    assert cached.approach is not None and cached.approach.target == 0.0


def test_final_approach_holds_back_only_jumps_towards_zero(cfg):
    """On its nominal model: a jump towards 0° (park from 30°) is planned to stop short and
    creep onto the target, so the planned angle never passes 0°; a move away from 0° gives
    the same set-points as with the approach off (``mpc.td.approach_hold_back_deg: 0``)."""
    off = load_controller_config(overrides=["mpc.td.approach_hold_back_deg=0"])
    assert build_eso_mpc(off).approach is None
    law_on, law_off = build_eso_mpc(cfg), build_eso_mpc(off)
    assert law_on.approach is not None

    away = lambda t: 40.0 if t >= 0.05 else 0.0  # noqa: E731
    _, sp_on = nominal_loop(law_on, cfg, away, 1.0)
    _, sp_off = nominal_loop(law_off, off, away, 1.0)
    assert sp_on == pytest.approx(sp_off, abs=1e-12)  # (ProxQP repeats to ≈ 1e-15 only)

    park = lambda t: 0.0  # noqa: E731
    plans = {}
    for name, law, c in (("on", law_on, cfg), ("off", law_off, off)):
        planned = []
        orig = law.step

        def step(cmd, fin, sw, *a, law=law, orig=orig, planned=planned):
            out = orig(cmd, fin, sw, *a)
            planned.append(law.td.alpha)
            return out

        law.step = step
        fin, _ = nominal_loop(law, c, park, 1.2, x0=30.0)
        plans[name] = np.degrees(planned)
        assert abs(fin[-1]) < 0.05
    on, off_plan = plans["on"], plans["off"]
    assert on.min() >= -1e-9  # the planned angle does not pass the streamline
    assert abs(on[-1]) < 1e-12
    # the last part is planned at the creep rate: from 0.3° to 0.1° in 0.2°/(3°/s)
    k3, k1 = int(np.argmax(on <= 0.3)), int(np.argmax(on <= 0.1))
    creep = 0.2 / cfg.mpc.td.approach_rate_deg_s / cfg.fin_loop_period_s
    assert k1 - k3 == pytest.approx(creep, abs=1)
    assert int(np.argmax(off_plan <= 0.1)) - int(np.argmax(off_plan <= 0.3)) <= 2  # at r0
    assert np.argmax(on <= 1e-9) > np.argmax(off_plan <= 1e-9)


def _park_on_the_nominal_model(law, cfg):
    """park from 30° on the law's own model, with the preview and the planner's command kept
    after every step."""
    rows = []
    orig = law.step

    def step(cmd, fin, sw, *a):
        out = orig(cmd, fin, sw, *a)
        ap = law.approach
        creeping = ap is not None and ap.active and ap.creeping
        rows.append((law._alpha.copy(), law._plan_cmd_prev, creeping))
        return out

    law.step = step
    nominal_loop(law, cfg, lambda t: 0.0, 1.2, x0=30.0)
    return rows


def test_final_approach_preview_creeps_and_stops_at_the_target(cfg):
    """While the command creeps, the preview extrapolates it at the creep rate (its end runs
    ahead of the planner's command) and never past the target."""
    rows = _park_on_the_nominal_model(build_eso_mpc(cfg), cfg)
    creeping = [(p, c) for p, c, cr in rows if cr]
    assert len(creeping) > 20
    for preview, cmd in creeping:
        assert preview.min() >= -1e-9  # not past the target (0°)
        assert preview[-1] < cmd - 1e-4  # extrapolated towards it, not held at the command
    assert min(p.min() for p, _, _ in rows) >= -1e-9


def test_final_approach_leaves_a_ramp_towards_zero_alone(cfg):
    """A command moving towards 0° (20°/s from 30°, then held at 0°) is no jump: the same
    set-points as with the approach off."""
    off = load_controller_config(overrides=["mpc.td.approach_hold_back_deg=0"])
    ramp = lambda t: max(0.0, 30.0 - 20.0 * t)  # noqa: E731
    _, on = nominal_loop(build_eso_mpc(cfg), cfg, ramp, 2.0, x0=30.0)
    _, plain = nominal_loop(build_eso_mpc(off), off, ramp, 2.0, x0=30.0)
    assert on == pytest.approx(plain, abs=1e-12)


def test_final_approach_is_cleared_by_a_reset(cfg):
    law = build_eso_mpc(cfg)
    law.reset(math.radians(30.0), 0.0)
    law.step(0.0, math.radians(30.0), 0.0)
    assert law.approach.active
    law.reset(math.radians(10.0), 0.0)
    assert not law.approach.active and math.isnan(law.approach.target)
    # already there: nothing held back (a target at the plan never engages, reset or not)
    law.step(math.radians(10.0), math.radians(10.0), 0.0)
    assert not law.approach.active


def test_final_approach_settings_that_cannot_work_are_refused():
    bad = load_controller_config(overrides=["mpc.td.approach_rate_deg_s=100"])
    with pytest.raises(ValueError, match=r"mpc\.td\.approach_\*: the creep's stopping distance"):
        build_eso_mpc(bad)


@pytest.mark.parametrize("backend", ["proxqp", "daqp"])
def test_the_solver_recovers_after_an_absurd_sample(backend: str) -> None:
    """Before: one finite but absurd fin sample (1e300) overflowed the QP's gradient, ProxQP
    warm-started every later solve from the non-finite result, and after a reset all 200
    constrained steps of a 20° step fell back (DAQP recovered by itself)."""
    import warnings

    from fincontroller.control.registry import build_fin_servo
    from fincontroller.controller_config import load_controller_config

    servo = build_fin_servo(
        "mpc", load_controller_config(overrides=[f"mpc.solver.backend={backend}"])
    )
    law = servo.law
    servo.reset(0.0, 0.0)

    def run(fin_steps: int, cmd: float, fin: float) -> list[float]:
        out = []
        for _ in range(fin_steps * servo.decimation):
            servo.tick(cmd, fin, 0.0)
            if servo.fin_step_due:
                out.append(servo.swash_setpoint_rad)
        return out

    run(10, 0.0, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the overflow itself
        glitch = run(1, 0.0, 1e300)
    assert all(math.isfinite(u) and abs(u) <= law.mpc.spec.u_max for u in glitch)
    servo.reset(0.0, 0.0)
    run(1, 0.0, 0.0)
    before = law.solver.fallbacks
    setpoints = run(200, math.radians(20.0), 0.0)
    assert law.solver.solves > 0 and law.solver.fallbacks == before
    assert all(math.isfinite(u) for u in setpoints)


def _hold_10_deg_with_one_glitch(glitch: float) -> tuple[list[float], object]:
    """The law on its own nominal model (eq. 17, swashplate lag 10 ms, 0.1 ms integration),
    holding 10°, given one fin sample ``glitch`` at fin step 40; the fin angles [°]."""
    from fincontroller.control.eso_mpc import build_eso_mpc, physical_params
    from fincontroller.control.model import eq17_coefficients
    from fincontroller.controller_config import load_controller_config

    cfg = load_controller_config()
    e = eq17_coefficients(physical_params(cfg))
    law = build_eso_mpc(cfg)
    x1, x2, x3, sw = math.radians(10.0), 0.0, 0.0, 0.0
    law.reset(x1, 0.0)
    subs = law.observer_substeps
    per = round(law.ts_s / subs / 1e-4)
    fin = []
    for k in range(400):
        sp = law.step(math.radians(10.0), glitch if k == 40 else x1, sw)
        for j in range(subs):
            if j:
                law.observe(x1, sw)
            for _ in range(per):
                sw += (sp - sw) * 1e-4 / 0.010
                dx3 = -e.a3 * x3 - e.a2 * x2 + e.b * sw / math.cos(x1)
                x1, x2, x3 = x1 + 1e-4 * x2, x2 + 1e-4 * x3, x3 + 1e-4 * dx3
        fin.append(math.degrees(x1))
    return fin, law


@pytest.mark.parametrize("glitch", [1e3, 1e6, 1e300, -1e20])
def test_one_absurd_but_finite_fin_sample_is_rejected_not_followed(glitch: float) -> None:
    """Before: the law took it (only non-finite inputs were refused); the observer went to
    ~1e284, every later step fell back (158–360 of 360) and the fin swung to ±100–170°,
    with no estimator reset counted."""
    fin, law = _hold_10_deg_with_one_glitch(glitch)
    tel = law.telemetry
    assert tel.rejected_inputs == 1 and tel.qp_fallbacks == 1  # that step only: held
    assert max(abs(f - 10.0) for f in fin) < 0.01
    assert abs(law.eso.x1 - math.radians(10.0)) < 1e-4


def test_a_plausible_glitch_is_taken_and_recovered_from() -> None:
    fin, law = _hold_10_deg_with_one_glitch(1.0)  # 57°: a fin angle, taken
    assert law.telemetry.rejected_inputs == 0
    assert abs(fin[-1] - 10.0) < 0.01 and max(fin) < 11.0


def test_an_estimate_beyond_any_fin_angle_restarts_the_observer() -> None:
    from fincontroller.control.eso_mpc import build_eso_mpc
    from fincontroller.controller_config import load_controller_config

    law = build_eso_mpc(load_controller_config())
    law.reset(0.1, 0.0)
    law.step(0.1, 0.1, 0.0)  # a fin step: the base ticks up to the next are observed
    law.eso.x1 = 1e6  # diverged, but finite: the non-finite check alone missed it
    law.observe(0.1, 0.0)
    assert law.telemetry.estimator_resets == 1 and law.eso.x1 == pytest.approx(0.1)


def test_the_first_move_takes_the_compensation_off_and_resets_pin_their_states(cfg):
    """Pins a mutation review found loose: w_0 = σ_0 − Φ·d̂ (eq. 27, 29: dropping −Φd̂, the
    disturbance compensation, failed no unit test); the ESO's bumpless reset d̂ = a2·x2 −
    b·u; the law's reset rate clipped to the planner's clamp; d̂ = 0 beyond the fin limit."""
    law = build_eso_mpc(cfg)
    mpc = law.mpc
    sigma = np.linspace(0.01, 0.02, mpc.n)
    assert mpc.first_move(sigma, 0.3) == pytest.approx(0.01 - mpc.phi * 0.3)
    assert mpc.first_move(sigma, 0.0) == pytest.approx(0.01)
    eso = law.eso
    eso.reset(0.2, 0.1, 0.5)
    assert eso.d == pytest.approx(eso.a2 * 0.5 - eso.b * 0.1) and eso.x3 == 0.0
    law.reset(0.0, 0.0, 10.0)  # far beyond what the pump can drive
    lim = law.td.rate_limit_at(0.0)
    assert law.td.omega == pytest.approx(lim) and law.eso.x2 == pytest.approx(lim)
    law.reset(math.radians(46.0), math.radians(20.0))  # on the stop, beyond fin_limit_deg
    assert law.eso.d == 0.0
    law.reset(math.radians(30.0), math.radians(20.0))  # inside: d̂ balances the swashplate
    assert law.eso.d != 0.0


@pytest.mark.parametrize(
    ("gap_ticks", "missed", "late"), [(17, 3, True), (13, 2, False), (50, 10, True)]
)
def test_a_stall_leaves_the_plan_and_the_observer_on_time(
    cfg, gap_ticks: int, missed: int, late: bool
) -> None:
    """The servo misses ``gap_ticks`` − 1 base ticks in the middle of a move (the harness
    stalled) and then ticks once. Compared with a servo that ran every tick on the same held
    samples: the plan (which depends on the command and time only) is the same; the ESO has
    run one sub-step per base tick by the next fin step; and where the gap ends on a
    deadline of its own, the ESO's estimates are the same too (with the samples held it
    only predicts). Before, the plan fell behind by every missed fin step but one and the
    ESO lost every sub-step beyond one period (9 fin steps and 45 sub-steps on the 50-tick
    gap)."""
    stalled, every_tick = build_fin_servo("mpc", cfg), build_fin_servo("mpc", cfg)
    cmd, swash = math.radians(40.0), math.radians(10.0)
    substeps: dict[int, int] = {}

    class CountingEso(NonlinearEso):
        __slots__ = ()

        def predict(self, u: float) -> None:
            substeps[id(self)] = substeps.get(id(self), 0) + 1
            super().predict(u)

    for servo in (stalled, every_tick):
        servo.law.eso.__class__ = CountingEso
        servo.reset(0.0, swash)
    fin = 0.0
    for k in range(103):  # a move under way, a fresh sample every tick (fin steps at 0, 5…)
        fin = math.radians(0.02 * k)
        stalled.tick(cmd, fin, swash)
        every_tick.tick(cmd, fin, swash)
    for _ in range(gap_ticks - 1):
        every_tick.tick(cmd, fin, swash, False)  # held samples, nothing new
    fin += math.radians(0.3)
    stalled.tick(cmd, fin, swash, True, gap_ticks)
    every_tick.tick(cmd, fin, swash)
    assert stalled.fin_steps_missed == missed  # deadlines 105, 110… among ticks 103…
    a, b = stalled.law, every_tick.law
    assert a.td.alpha == pytest.approx(b.td.alpha, abs=1e-12)
    assert a.td.omega == pytest.approx(b.td.omega, abs=1e-12)
    if not late:
        for x in ("x1", "x2", "x3", "d"):
            assert getattr(a.eso, x) == pytest.approx(getattr(b.eso, x), rel=1e-9, abs=1e-12)
    ticks_after = 1
    while not stalled.fin_step_due:  # on to the next fin step, the same fresh samples
        ticks_after += 1
        fin += math.radians(0.01)
        stalled.tick(cmd, fin, swash)
        every_tick.tick(cmd, fin, swash)
    stalled.tick(cmd, fin, swash)
    every_tick.tick(cmd, fin, swash)
    ticks = 103 + gap_ticks - 1 + 1 + ticks_after  # every_tick's: one sub-step each
    assert substeps[id(a.eso)] == substeps[id(b.eso)] == ticks
