"""The ESO-based MPC fin-angle law: TD → ESO → MPC → swashplate set-point (paper §3).

Per fin-loop step k:

1. clip the command to ±fin limit; on a set-point jump towards 0° the final approach
   (:class:`~fincontroller.control.td.FinalApproach`) holds the planner's command back and
   then creeps it onto the target; TD preview α*_fr, ω*_fr, a*_fr (k … k+N+2) by rolling the
   planner (eq. 22, 26) — with the command held, or extrapolated at its own rate when it moves
   no faster than the pump can follow (a creeping command at the creep rate, stopped at the
   target) — then advance the planner one step. While the command is held the previous
   preview (and stacked reference) is shifted by one step instead;
2. ESO (eq. 30): prediction over the period just ended with the measured, saturated
   swashplate angle, then correction with the newest fin angle (not on a held sample,
   ``fin_fresh`` False, when the ESO runs at the base tick). With ``observer_substeps``
   > 1 (``mpc.eso.rate: base_tick``) eq. 30 runs at Ts/``observer_substeps`` on every base
   tick's samples: :meth:`EsoMpcLaw.observe` does the sub-steps between fin steps, the fin
   step the last one (sub-steps nobody observed are predicted without correction);
3. incremental state x̄(k) = [x(k) − x(k−1); y(k−1)] (eq. 20) from the estimates (and the
   measured swashplate when the model carries its lag), built with Δx1 = Ts·x̂2(k−1) and
   y1 = x̂1(k) − Δx1 so that C̄x̄ = [x̂1(k), x̂2(k)]; reference incremental states from the
   preview, built the same way; d̂ = increment of the ESO's disturbance estimate. For the
   Euler model this puts x̄ exactly on the model's invariant (no uncontrollable component).
   For the zero-order-hold model the invariant also contains (Ts/2)·Δx2, so x̄ carries a
   small uncontrollable component that the prediction turns into a drift proportional to
   the present acceleration. Building x̄ and x̄_r exactly on that invariant was tried and met
   fewer targets (95 against 98 of 105 cases: 7 plant variants × 5 scenarios × 3 seeds,
   measured with the ESO at Ts),
   so the Euler-consistent construction is kept — see docs/tuning.md;
4. QP (eq. 25, 37, 38) → η*; applied move w = ū*_0 + Φ(v̄*_0 − d̂) (eq. 27, 29, 36), clipped
   to the swashplate limits (a no-op unless the fallback was taken); u*(k) = u*(k−1) + w
   (eq. 33).

Rocker kinematics: the linear model's input is the rate-equivalent swashplate α_s/cos α
(the pump flow turns the fin at Q/(A_e·R·cos α)); the law converts at its boundary and scales
the per-step swashplate bounds by 1/cos α. See docs/tuning.md for why each choice was made.

The swashplate PD (eq. 39) that follows u* at the base tick is composed by
:class:`~fincontroller.control.fin.FinServo`, not here.
"""

from __future__ import annotations

import math

import numpy as np

from fincontroller.control.base import FinLoopTelemetry
from fincontroller.control.config import DEG, ControllerConfig
from fincontroller.control.eso import NonlinearEso
from fincontroller.control.model import Eq17, PhysicalParams, fin_model
from fincontroller.control.mpc import CondensedMpc, MpcSolver, MpcSpec
from fincontroller.control.qp import QpSettings, make_backend
from fincontroller.control.td import FinalApproach, TrackingDifferentiator

#: |fin sample| beyond this is no fin angle (the rocker's y = R·sin α has no meaning past
#: ±90°): rejected like a non-finite sample. The runtime's plausibility check (±47°) and the
#: DBC's ±60° come first; this keeps the law itself from taking one absurd but finite
#: sample, which drove the observer to 1e284 and every later step to the fallback.
FIN_SAMPLE_BOUND_RAD = 0.5 * math.pi
#: |x̂1| beyond this is a diverged observer (twice the largest sample it may take): reset
#: and counted, as a non-finite estimate is
ESTIMATE_BOUND_RAD = math.pi


class EsoMpcLaw:
    """TD → nonlinear ESO → condensed MPC, as a :class:`~fincontroller.control.base.FinAngleLaw`."""

    def __init__(
        self,
        *,
        td: TrackingDifferentiator,
        eso: NonlinearEso,
        solver: MpcSolver,
        eq17: Eq17,
        ts_s: float,
        fin_limit_rad: float,
        command_feedforward: bool = True,
        command_frame_max_s: float = 0.02,
        eso_input_measured: bool = False,
        kinematic_compensation: bool = True,
        observer_substeps: int = 1,
        approach: FinalApproach | None = None,
        name: str = "mpc",
    ) -> None:
        if observer_substeps < 1:
            raise ValueError("observer_substeps must be at least 1")
        if abs(eso.ts * observer_substeps - ts_s) > 1e-12:
            raise ValueError(
                f"the ESO period {eso.ts} s × {observer_substeps} sub-steps is not Ts = {ts_s} s"
            )
        self.name = name
        self.observer_substeps = observer_substeps
        self._observed = 0  # sub-steps observed (observe()) since the last fin step
        self.ts_s = ts_s
        self.td = td
        self.eso = eso
        self.solver = solver
        self.mpc = solver.mpc
        self.eq17 = eq17
        self.fin_limit_rad = fin_limit_rad
        self.telemetry = FinLoopTelemetry()
        n = self.mpc.n
        nx = self.mpc.nx
        # The preview α*, ω* (n + 3 each) and a* (n + 2) live back to back in one buffer with
        # one spare slot at the end, so that shifting the buffer by one element shifts all
        # three; each one's last element (which receives its neighbour's first) is rewritten.
        self._preview_buf = buf = np.zeros(3 * (n + 3))
        self._alpha = buf[: n + 3]
        self._omega = buf[n + 3 : 2 * (n + 3)]
        self._acc = buf[2 * (n + 3) : -1]
        self.lagged = nx == 6  # the model carries the swashplate lag (state α_s)
        self._jerk = np.zeros(n + 1)
        self._sref = np.zeros(n + 1)
        self._sp = 0.0
        self._sref_last = 0.0
        # x̄(k) and the stacked reference X_r live in one buffer z = [x̄; X_r], so that
        # g = [G_x, G_r]·z is a single product.
        self._z = np.zeros(nx + n * nx)
        self._xbar = self._z[:nx]
        self._xref = self._z[nx:]
        self._xr = self._xref.reshape(n, nx)
        # Views for the full rebuild of X_r, made once (the buffers never move): with the
        # preview as rows P = [α*; ω*; a*], one subtraction gives every block's Δx1, Δx2, Δx3
        # and one copy its y = [α*, ω*].
        p = buf.reshape(3, n + 3)
        self._p_next, self._p_now, self._p_y = p[:, 1 : n + 1], p[:, :n], p[:2, :n]
        self._xr_inc = self._xr[:, :3].T
        self._xr_y = self._xr[:, nx - 2 :].T
        # ... and, for the lagged model's reference swashplate over j = 0…n: a*(j+1), a*(j),
        # ω*(j); then α_s*(j+1) − α_s*(j) into X_r's α_s column
        self._acc_next, self._acc_now = self._acc[1:], self._acc[:-1]
        self._omega_now = self._omega[: n + 1]
        self._sref_next, self._sref_now = self._sref[1:], self._sref[:-1]
        self._xr_sref = self._xr[:, 3]
        # Single elements are read and written through memoryviews of the same buffers
        # (Python floats in and out, about half the cost of ndarray indexing); the arrays
        # serve the vector operations.
        self._alpha_m, self._omega_m, self._acc_m = (
            memoryview(self._alpha),
            memoryview(self._omega),
            memoryview(self._acc),
        )
        self._xbar_m, self._xref_m = memoryview(self._xbar), memoryview(self._xref)
        self._u_prev = 0.0
        self._xp1 = self._xp2 = self._xp3 = 0.0
        self._d_prev = 0.0
        self._u_app_prev = 0.0
        self._plan_cmd_prev = math.nan
        self._preview_cmd = math.nan
        self._xr_valid = False
        self.command_feedforward = command_feedforward
        # A command that arrives in frames (the CCU's every 10 ms) changes only every few fin
        # steps: its rate is the change over the steps since the last one, held (and the
        # command extrapolated) until the next change is due. Changes further apart than
        # this are not a stream: a jump, no feed-forward.
        self._frame_max_steps = max(1, round(command_frame_max_s / ts_s))
        self._cmd_steps = 0  # fin steps since the command last changed
        self._cmd_interval = 0  # fin steps between its last two changes (0: none yet)
        self._cmd_skipped = 0  # of the _cmd_steps, those skipped in a stall (skip())
        self._last_command = math.nan  # the command of the last step, for skip()
        self._cmd_rate = 0.0  # rate of the last change, held between frames
        self.approach = approach
        self.kinematic = kinematic_compensation
        self._cos_floor = math.cos(min(fin_limit_rad, math.radians(60.0)))
        self._c_prev = 1.0
        self._inv_c_prev = 1.0
        self.eso_input_measured = eso_input_measured
        self._estimator_resets = 0
        self._u_in = 0.0  # the ESO's last input (rate-equivalent), for predict-only sub-steps

    def _command_stream(self, cmd: float, skipping: bool = False) -> tuple[float, float]:
        """The planner's command and its rate (feed-forward) for a command ``cmd`` that may
        arrive in frames: ``(cmd, rate)`` on a step where it changed, the rate being the
        change over the fin steps since the previous change; on the steps until the next
        change is due, the command extrapolated at that rate. A change faster than the pump
        can follow, or after a pause longer than ``command_frame_max_s``, is a set-point
        jump: rate 0, held. A command that changes every step gets its one-step difference,
        as before frames were considered."""
        ts = self.ts_s
        if cmd != self._plan_cmd_prev:  # a new command value (also the first step: NaN)
            steps = self._cmd_steps + 1
            rate = (cmd - self._plan_cmd_prev) / (steps * ts)
            # the steps a stall of ours skipped are no pause of the sender's
            sent = steps - self._cmd_skipped
            if sent > self._frame_max_steps or not abs(rate) <= self.td.rate_limit_at(cmd):
                rate = 0.0  # a set-point jump (or the first value): hold it
            self._plan_cmd_prev = cmd
            self._cmd_steps = 0
            self._cmd_skipped = 0
            self._cmd_interval = sent if sent > 1 else 1
            self._cmd_rate = rate
            return cmd, rate
        self._cmd_steps += 1
        # In a stall (skip(): at most MAX_SKIPPED_FIN_STEPS) a command that was still
        # streaming when the stall began is extrapolated on at its rate, not only to its next
        # frame. Held at its interval's end instead (a variant tried, not kept), the plan fell
        # behind and caught up with a jump: after a 50 ms stall in sine-26-9s 0.09–0.47° off
        # the gap-free run, against 0.03–0.08° (python -m hil.servo_gap --scenario sine-26-9s
        # --t0 19 20 21.5 --gap-ms 10 20 50 --window-s 0.3). A command held since (its last
        # rate is kept, unused) is not: extrapolated from the ramp's end, a stall long after
        # it sent the plan away from the held command (tests/unit/
        # test_command_stream_after_stall.py).
        live = self._cmd_steps < self._cmd_interval
        if skipping:  # in skip(): the stream is extrapolated beyond its interval
            live = self._cmd_steps - self._cmd_skipped <= self._cmd_interval
            self._cmd_skipped += 1  # a skipped step of an unchanged command
        if self._cmd_rate != 0.0 and live:
            ahead = cmd + self._cmd_rate * (self._cmd_steps * ts)
            lim = self.fin_limit_rad  # extrapolated, never beyond the command's own limit
            return (lim if ahead > lim else (-lim if ahead < -lim else ahead)), self._cmd_rate
        return cmd, 0.0

    def _swash_ref(self, j: int) -> float:
        """α_s*(j) = (ȧ*(j) + a3·a*(j) + a2·ω*(j))/K_fb from the preview (lagged model)."""
        e, acc = self.eq17, self._acc_m  # memoryview: Python floats for the arithmetic
        a_j = acc[j]
        jerk = (acc[j + 1] - a_j) / self.ts_s
        return (jerk + e.a3 * a_j + e.a2 * self._omega_m[j]) / e.b

    def _cos_of(self, fin_angle_rad: float) -> float:
        if not self.kinematic:
            return 1.0
        c = math.cos(fin_angle_rad)
        return c if c > self._cos_floor else self._cos_floor

    def reset(
        self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
    ) -> None:
        """Start at the measured angles; with ``fin_rate_rad_s`` the fin is moving (a
        restart mid-motion, e.g. after a short STANDBY with the swashplate still out): the
        planner and the observer start at that rate, clipped to the planner's rate clamp.
        Started at rest instead, a restart at 29° of swashplate and ≈ 70°/s overshot a
        0 → 40° step by 7 % (and drove a ±43° one into the 45° stop)."""
        s = self.mpc.spec
        u0 = min(max(swash_angle_rad, s.u_min), s.u_max) if math.isfinite(swash_angle_rad) else 0.0
        x1 = fin_angle_rad if math.isfinite(fin_angle_rad) else 0.0
        self._inv_c_prev = 1.0 / self._cos_of(x1)
        lim = self.td.rate_limit_at(x1)
        w0 = fin_rate_rad_s if math.isfinite(fin_rate_rad_s) else 0.0
        w0 = lim if w0 > lim else (-lim if w0 < -lim else w0)
        self.td.reset(x1, w0)
        self._plan_cmd_prev = math.nan
        self._preview_cmd = math.nan
        self._cmd_steps = self._cmd_interval = self._cmd_skipped = 0
        self._last_command = math.nan
        self._cmd_rate = 0.0
        if self.approach is not None:
            self.approach.reset()
        self._xr_valid = False
        self._u_app_prev = u0
        self.eso.reset(x1, u0 * self._inv_c_prev, w0)
        if abs(x1) > self.fin_limit_rad:
            # Beyond the commandable travel only the mechanical stop can hold the fin: a
            # disturbance that balances the swashplate would hold it there, and the observer
            # unlearns it only as slowly as it learns a load (restarted on the 45° stop with
            # 28.5° of swashplate, the fin stayed on the stop for seconds). From d̂ = 0 it
            # comes off in 0.16 s (`python -m hil.restart`, on-stop).
            self.eso.d = 0.0
        # the reset state stands for the tick before the first fin step: that step predicts
        # its own sub-step only, as with the ESO at Ts
        self._observed = self.observer_substeps - 1
        self._u_in = u0 * self._inv_c_prev
        self._u_prev = u0
        self._xp1, self._xp2, self._xp3 = x1, w0, 0.0
        self._sp = u0 * self._inv_c_prev
        self._d_prev = self.eso.d
        sv = self.solver
        sv.failures_in_row = 0  # the streak restarts; the fallback count stays cumulative
        self.telemetry = FinLoopTelemetry(
            planned_reference_rad=x1,
            swash_setpoint_rad=u0,
            disturbance_estimate=self.eso.d,
            qp_fallbacks=sv.fallbacks,
            estimator_resets=self._estimator_resets,
            rejected_inputs=self.telemetry.rejected_inputs,
        )

    def _predict_unobserved(self, count: int) -> None:
        """Predict ``count`` sub-steps without correction (ticks nobody observed), with the
        last input; the sub-step count restarts for the next fin-loop period."""
        eso, u_in = self.eso, self._u_in
        for _ in range(count):
            eso.predict(u_in)
        self._observed = 0

    def observe(self, fin_angle_rad: float, swash_angle_rad: float, fin_fresh: bool = True) -> None:
        """One ESO sub-step (eq. 30 at Ts/``observer_substeps``) on a base tick between fin
        steps, with that tick's samples; :class:`~fincontroller.control.fin.FinServo` calls
        it. A non-finite sample is not corrected on: the sub-step is predicted only, with the
        last input. A held fin sample (``fin_fresh`` False: no new fin frame this tick) is not
        corrected on either, but the tick's swashplate sample still updates the input (with
        ``input: measured``; with ``setpoint`` the input is the last set-point, as always).

        Predict-only sub-steps are for occasional missing samples. A harness that never
        observes (calls :meth:`step` alone) gets one correction per Ts with the sub-step's
        gains: a poorly damped observer (error poles −2.5 ± 72.8j rad/s at the defaults,
        against −28.4 ± 80.3j with every tick observed); use ``mpc.eso.rate: fin_loop`` there.
        """
        if self._observed >= self.observer_substeps - 1:
            return  # not a sub-step of this law (or more ticks than sub-steps): ignored
        self._observed += 1
        if abs(fin_angle_rad) <= FIN_SAMPLE_BOUND_RAD and math.isfinite(swash_angle_rad):
            self._observe(fin_angle_rad, swash_angle_rad, fin_fresh)
        else:
            self.eso.predict(self._u_in)

    def _observe(self, fin_angle_rad: float, swash_angle_rad: float, correct: bool) -> None:
        """Predict over the sub-period just ended and, if ``correct``, correct with
        ``fin_angle_rad``; leaves cos α, 1/cos α and the applied swashplate (clipped to its
        limits) in ``_c_prev``, ``_inv_c_prev`` and ``_u_app_prev`` for :meth:`step`."""
        spec = self.mpc.spec
        u_app = swash_angle_rad
        if u_app > spec.u_max:
            u_app = spec.u_max
        elif u_app < spec.u_min:
            u_app = spec.u_min
        # Kinematic input transformation: the pump flow turns the fin at Q/(A_e·R·cos α), so
        # the linear model's input is the rate-equivalent swashplate v = α_s/cos α.
        if self.kinematic:  # _cos_of, inlined
            c = math.cos(fin_angle_rad)
            if not c > self._cos_floor:
                c = self._cos_floor
        else:
            c = 1.0
        inv_c = 1.0 / c
        eso = self.eso
        if self.eso_input_measured:
            u_in = 0.5 * (u_app + self._u_app_prev) * inv_c
        else:
            u_in = self._u_prev * self._inv_c_prev
        self._u_app_prev = u_app
        self._c_prev = c
        self._inv_c_prev = inv_c
        self._u_in = u_in
        eso.predict(u_in)
        if correct:  # a held sample is not corrected on: the prediction stands
            eso.correct(fin_angle_rad)
        if not (
            abs(eso.x1) <= ESTIMATE_BOUND_RAD  # False for NaN
            and math.isfinite(eso.x2)
            and math.isfinite(eso.x3)
            and math.isfinite(eso.d)
        ):
            # restart the observer at the measurement, d̂ balancing the applied swashplate in
            # the model's (rate-equivalent) input units, as in reset(); counted
            eso.reset(fin_angle_rad, u_app * inv_c)
            self._d_prev = eso.d
            self._estimator_resets += 1
            self.telemetry.estimator_resets = self._estimator_resets

    def _plan(self, command_rad: float, skipping: bool = False) -> bool:
        """Step 1 of :meth:`step`: the planner's preview from its state (eq. 26) for the
        command clipped to the fin limit (held back or crept by the final approach, or
        extrapolated at its own rate), then the planner advanced one step (eq. 22). Returns
        whether the preview is the last one shifted by a step (the held command)."""
        lim = self.fin_limit_rad
        cmd = lim if command_rad > lim else (-lim if command_rad < -lim else command_rad)
        alpha, omega, acc = self._alpha, self._omega, self._acc
        am, wm, acm = self._alpha_m, self._omega_m, self._acc_m  # for single elements
        stop = math.nan
        margin = 0.0
        rate = 0.0
        ap = self.approach
        if ap is not None and (ap.active or cmd != ap.target):
            was_active = ap.active
            target = cmd
            cmd = ap.command(target, self.td.alpha, self.ts_s)  # the planner's command
            if was_active or ap.active:
                # held back: a held command; creeping: moving at the creep rate, not
                # extrapolated past the target; at its end the target, held
                if ap.active and ap.creeping and self.command_feedforward:
                    rate = ap.direction * ap.rate_rad_s
                stop = target
                margin = ap.end_rad
        # NaN: no final approach this step. The step on which a new target ends an approach
        # still counts as one (``was_active``): its command-difference rate is not used, so a
        # moving command gets its feed-forward from the next step on.
        if stop != stop and self.command_feedforward:
            cmd, rate = self._command_stream(cmd, skipping)
        else:
            self._plan_cmd_prev = cmd
            self._cmd_steps = 0  # a stream after this starts afresh (one-step difference)
            self._cmd_skipped = 0
            self._cmd_rate = 0.0
        shifted = rate == 0.0 and cmd == self._preview_cmd
        if shifted:
            # Held command and the planner advanced along the last preview: the new preview is
            # the old one shifted by a step plus one more planner step (identical numbers).
            buf = self._preview_buf
            buf[:-1] = buf[1:]  # α*, ω*, a* by one step; their last elements follow
            am[-1], wm[-1], acm[-1] = self.td._advance(am[-2], wm[-2], cmd)
        else:
            self.td.preview(cmd, alpha, omega, acc, rate, lim, stop, margin)
        self._preview_cmd = cmd if rate == 0.0 else math.nan
        self.td.alpha = am[1]
        self.td.omega = wm[1]
        return shifted

    def skip(self, command_rad: float) -> None:
        """A fin-step deadline the harness missed (a stall; :meth:`FinServo.tick` calls this
        for each but the step it runs late): the plan and the observer are kept on time
        without a measurement. The planner advances one step (eq. 22) towards the last
        step's command, extrapolated at its rate if it moves (``command_rad``, the newest,
        only before any step), and the period's remaining ESO sub-steps are predicted with
        the last input (eq. 30
        without its correction); the set-point is held (the swashplate PD kept following it)
        and nothing is solved. The next step's increments (eq. 20) and d̂ then span one period.
        Before, a stall of n periods left the plan n − 1 steps and the observer up to n − 1
        periods behind real time."""
        # the command as the last step had it: what arrived during the stall is the late
        # step's news (a moving command is extrapolated at its rate meanwhile; given the
        # newest one, a stream's change over the whole stall counted as one step's)
        cmd = self._last_command if math.isfinite(self._last_command) else command_rad
        if math.isfinite(cmd):
            self._plan(cmd, skipping=True)
            self._xr_valid = False  # the stacked reference was not advanced with the preview
        self._predict_unobserved(self.observer_substeps - self._observed)
        eso = self.eso
        self._xp1, self._xp2, self._xp3 = eso.x1, eso.x2, eso.x3
        self._d_prev = eso.d
        self._sp = self._u_app_prev * self._inv_c_prev

    def step(
        self,
        command_rad: float,
        fin_angle_rad: float,
        swash_angle_rad: float,
        fin_fresh: bool = True,
    ) -> float:
        """One fin-loop step (see the module docstring). ``fin_fresh`` False: the fin sample is
        the held value of an earlier tick (no new frame), so the ESO's last sub-step is
        predicted, not corrected on it; the MPC still runs on the estimate."""
        mpc = self.mpc
        spec = mpc.spec
        tel = self.telemetry
        sv = self.solver
        if not (
            math.isfinite(command_rad)
            and abs(fin_angle_rad) <= FIN_SAMPLE_BOUND_RAD  # False for NaN
            and math.isfinite(swash_angle_rad)
        ):
            # Nothing trustworthy to act on (a non-finite input, or a fin sample that is no
            # fin angle): hold the set-point, count it as a failure (and a rejected input).
            # The observer's clock still runs: the period's sub-steps are predicted only.
            self._predict_unobserved(self.observer_substeps - self._observed)
            sv.fallbacks += 1
            sv.failures_in_row += 1
            tel.qp_fallbacks = sv.fallbacks
            tel.qp_failures_in_row = sv.failures_in_row
            tel.rejected_inputs += 1
            return self._u_prev
        # 1. planner preview and advance (eq. 22, 26)
        self._last_command = command_rad
        shifted = self._plan(command_rad)
        am, wm, acm = self._alpha_m, self._omega_m, self._acc_m  # for single elements
        # 2. ESO with the applied, saturated swashplate angle (eq. 30); sub-steps the
        # harness did not observe since the last fin step are predicted without correction
        eso = self.eso
        self._predict_unobserved(self.observer_substeps - 1 - self._observed)
        self._observe(fin_angle_rad, swash_angle_rad, fin_fresh)
        c, inv_c, u_app = self._c_prev, self._inv_c_prev, self._u_app_prev
        x1, x2, x3, d = eso.x1, eso.x2, eso.x3, eso.d
        # 3. incremental state and reference (eq. 20, 26)
        ts = self.ts_s
        xp2 = self._xp2
        xb = self._xbar_m
        n = mpc.n
        xb[0] = ts * xp2
        xb[1] = x2 - xp2
        xb[2] = x3 - self._xp3
        if self.lagged:
            # α_s (rate-equivalent units) is measured, the sixth incremental state
            s_now = u_app * inv_c
            xb[3] = s_now - self._sp
            xb[4] = x1 - ts * xp2
            xb[5] = xp2
            self._sp = s_now
        else:
            xb[3] = x1 - ts * xp2
            xb[4] = xp2
        if shifted and self._xr_valid:
            # the preview moved by one step, so does the stacked reference: one new block
            # (shifted as the flat X_r, the new block written by element: no views per step)
            nx = mpc.nx
            self._xref[:-nx] = self._xref[nx:]
            xref = self._xref_m
            j = (n - 1) * nx  # the last block
            a_n1, w_n1 = am[n - 1], wm[n - 1]
            xref[j] = am[n] - a_n1
            xref[j + 1] = wm[n] - w_n1
            xref[j + 2] = acm[n] - acm[n - 1]
            if self.lagged:
                s_new = self._swash_ref(n)
                xref[j + 3] = s_new - self._sref_last  # α_s*(n−1) now = α_s*(n) of the last preview
                self._sref_last = s_new
                xref[j + 4] = a_n1
                xref[j + 5] = w_n1
            else:
                xref[j + 3] = a_n1
                xref[j + 4] = w_n1
        else:
            np.subtract(self._p_next, self._p_now, out=self._xr_inc)  # Δα*, Δω*, Δa*
            self._xr_y[:] = self._p_y  # α*, ω*
            if self.lagged:
                # reference swashplate realising the planned jerk (eq. 17 solved for the
                # input): α_s* = (ȧ* + a3·a* + a2·ω*)/K_fb
                e17 = self.eq17
                jerk, sref = self._jerk, self._sref
                np.subtract(self._acc_next, self._acc_now, out=jerk)
                np.multiply(self._acc_now, e17.a3 * ts, out=sref)
                jerk += sref
                np.multiply(self._omega_now, e17.a2 * ts, out=sref)
                jerk += sref
                np.multiply(jerk, 1.0 / (ts * e17.b), out=sref)
                np.subtract(self._sref_next, self._sref_now, out=self._xr_sref)
                self._sref_last = sref.item(n)
            self._xr_valid = True
        self._xp1, self._xp2, self._xp3 = x1, x2, x3
        dhat = d - self._d_prev
        self._d_prev = d
        # 4. QP, checked, with fallback (eq. 25, 37, 38) and the applied move (eq. 27–29, 33)
        v_prev = self._u_prev * inv_c
        mpc.update_stacked(self._z, v_prev, dhat, inv_c)
        sv.solve()
        w = mpc.first_move(sv.eta, dhat)
        if not math.isfinite(w):
            w = 0.0
        dw = spec.du_max * inv_c
        if w > dw:
            w = dw
        elif w < spec.du_min * inv_c:
            w = spec.du_min * inv_c
        u = (v_prev + w) * c
        if u > spec.u_max:
            u = spec.u_max
        elif u < spec.u_min:
            u = spec.u_min
        self._u_prev = u
        if not self.eso_input_measured:
            self._u_in = u * inv_c  # the set-point the plant is given until the next step
        tel.planned_reference_rad = am[0]
        tel.planned_rate_rad_s = wm[0]
        tel.swash_setpoint_rad = u
        tel.disturbance_estimate = d
        tel.qp_iterations = sv.iterations
        tel.qp_skipped = sv.skipped
        tel.qp_fallbacks = sv.fallbacks
        tel.qp_failures_in_row = sv.failures_in_row
        return u


def physical_params(cfg: ControllerConfig) -> PhysicalParams:
    """The controller's nominal physical parameters (SI) from its own configuration."""
    m = cfg.model
    return PhysicalParams(
        pump_flow_max_m3_s=m.pump_flow_max_m3_s,
        swash_full_rad=m.swash_full_deg * DEG,
        area_m2=m.area_m2,
        rocker_radius_m=m.rocker_radius_m,
        bulk_modulus_pa=m.bulk_modulus_pa,
        line_volume_m3=m.line_volume_m3,
        inertia_kg_m2=m.inertia_kg_m2,
        leakage_m3_s_pa=m.leakage_m3_s_pa,
        viscous_n_m_s_rad=m.viscous_n_m_s_rad,
    )


def build_eso_mpc(cfg: ControllerConfig, *, backend: str | None = None) -> EsoMpcLaw:
    """The law for controller name ``mpc`` from the ``model`` and ``mpc`` config sections."""
    mc = cfg.mpc
    if mc is None:
        raise ValueError("controller configuration has no mpc section")
    ts = cfg.fin_loop_period_s
    phys = physical_params(cfg)
    tau = cfg.model.swash_time_constant_s
    eq17, model = fin_model(phys, ts, cfg.model.discretisation, tau)
    umax = cfg.swash_limit_rad
    du = mc.swash_rate_deg_s * DEG * ts
    spec = MpcSpec(
        horizon=mc.horizon,
        q_angle=mc.q_angle,
        q_rate=mc.q_rate,
        r=mc.r,
        p=mc.p,
        u_min=-umax,
        u_max=umax,
        du_min=-du,
        du_max=du,
    )
    try:
        mpc = CondensedMpc(model, spec, phi=1.0 / eq17.b if tau > 0.0 else None)
    except ValueError as exc:  # name the section whose values were refused
        raise ValueError(f"mpc (horizon, weights, model): {exc}") from exc
    s = mc.solver
    settings = QpSettings(
        eps_abs=s.eps_abs,
        eps_duality_gap=s.eps_duality_gap,
        max_iter=s.max_iter,
        max_iter_in=s.max_iter_in,
        mu_in=s.mu_in,
        refinement_steps=s.refinement_steps,
    )
    mpc.update(np.zeros(mpc.nx), np.zeros(mpc.n * mpc.nx), 0.0, 0.0)
    qp = make_backend(backend or s.backend, mpc.H, mpc.T, mpc.g, *mpc.bounds(), settings)
    solver = MpcSolver(mpc, qp, s.feasibility_tol)
    # Planned-rate clamp: a fraction of the no-load pump rate at full swashplate (1/cos α
    # growth with the rocker kinematics applied by the planner itself).
    rate0 = phys.flow_gain * min(umax, phys.swash_full_rad) / phys.displacement_m3_rad
    td = TrackingDifferentiator(
        mc.td.r0_deg_s2 * DEG,
        ts,
        mc.td.rate_fraction * rate0,
        h0=mc.td.h0_ts * ts,
        kinematic=mc.td.kinematic_rate_limit,
        max_angle_rad=cfg.fin_limit_rad,
    )
    approach = None
    if mc.td.approach_hold_back_deg > 0.0:
        rate = mc.td.approach_rate_deg_s * DEG
        try:
            approach = FinalApproach(
                mc.td.approach_hold_back_deg * DEG,
                rate,
                mc.td.approach_start_deg * DEG,
                FinalApproach.stopping_distance(rate, td.r0, td.h0),
                mc.td.approach_min_jump_deg * DEG,
            )
        except ValueError as exc:
            raise ValueError(f"mpc.td.approach_*: {exc}") from exc
    e = mc.eso
    # The ESO at every base tick uses all the sensor samples (Ts/base tick of them per step).
    substeps = round(ts / cfg.base_tick_s) if e.rate == "base_tick" else 1
    try:
        eso = NonlinearEso(
            eq17.a2,
            eq17.a3,
            eq17.b,
            theta=e.theta,
            k=e.k,
            gamma=e.gamma,
            lam=e.lam,
            ts=ts / substeps,
            discretisation=e.discretisation,
        )
    except ValueError as exc:
        raise ValueError(f"mpc.eso: {exc}") from exc
    return EsoMpcLaw(
        td=td,
        eso=eso,
        solver=solver,
        eq17=eq17,
        ts_s=ts,
        fin_limit_rad=cfg.fin_limit_rad,
        command_feedforward=mc.td.command_feedforward,
        command_frame_max_s=mc.td.command_frame_max_s,
        eso_input_measured=e.input == "measured",
        kinematic_compensation=cfg.model.kinematic_compensation,
        observer_substeps=substeps,
        approach=approach,
    )
