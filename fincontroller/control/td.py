"""Tracking differentiator: Han's ``fhan`` (eq. 21) and the command planner (eq. 22).

The planner turns the fin-angle command α_fr into a planned angle α*_fr and rate ω*_fr that
reach it as fast as an acceleration bound r0 allows, without overshoot. Because the TD alone
does not bound the velocity (its peak is ≈ √(r0·Δ)), the planned rate is clamped to what the
pump can deliver. Rolling the planner forward with the command held gives the reference
preview α*_fr(k … k+N_p) that the MPC tracks (eq. 26).
"""

from __future__ import annotations

import math

import numpy as np


def _sign(x: float) -> float:
    """sign(x) with sign(0) = 0, as eq. 21 needs."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """Han's time-optimal synthesis function u_h = fhan(z1, z2, r0, h0) (eq. 21).

    ``x1`` is the position error z1 (planned − command), ``x2`` the rate z2, ``r0`` the
    acceleration bound (|u_h| ≤ r0) and ``h0`` the filter step. Written exactly as eq. 21:
    ``sign(y)`` in a2 and ``fsg(a, d)`` (not ``fsg(y, d)``) in the last line.

    ``r0`` and ``h0`` must be finite and positive, and so must d = r0·h0² (it must not
    underflow to 0): else ``ValueError``. Where a factor fsg(·, d) is 0 its term is dropped
    rather than multiplied by 0, which is the same for finite values and keeps |u_h| = r0
    (not NaN) when a huge or infinite error overflows a1. A NaN input gives NaN.
    """
    d = _check_fhan_parameters(r0, h0)
    a0 = h0 * x2
    y = x1 + a0
    a1 = math.sqrt(d * (d + 8.0 * abs(y)))
    sy_ = 1.0 if y > 0.0 else (-1.0 if y < 0.0 else 0.0)  # sign(y)
    a2 = a0 + sy_ * (a1 - d) * 0.5
    # fsg(y, d) = (sign(y + d) − sign(y − d))/2: 1 inside |y| < d, 1/2 on the edge, 0 outside
    sy = 1.0 if -d < y < d else (0.5 if (y == d or y == -d) else 0.0)
    a = (a0 + y - a2) * sy + a2 if sy else a2
    sa = 1.0 if -d < a < d else (0.5 if (a == d or a == -d) else 0.0)  # fsg(a, d)
    sg = 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    # sa = 0 with sg = 0 only for a NaN a: the whole expression, NaN
    return -r0 * (a / d - sg) * sa - r0 * sg if sa or not sg else -r0 * sg


def _check_fhan_parameters(r0: float, h0: float) -> float:
    """d = r0·h0² of eq. 21, or ``ValueError`` unless r0, h0 and d are finite and positive."""
    d = r0 * h0 * h0
    if not (0.0 < r0 < math.inf and 0.0 < h0 < math.inf and 0.0 < d < math.inf):
        raise ValueError(
            f"fhan needs finite r0 > 0 and h0 > 0 with d = r0·h0² finite and positive "
            f"(r0 {r0!r}, h0 {h0!r}, d {d!r})"
        )
    return d


class TrackingDifferentiator:
    """Command planner of eq. 22 with the planned rate clamped to the pump's capability.

    The rate clamp is ``rate_limit_rad_s`` at α* = 0; with ``kinematic`` the clamp grows as
    1/cos α* (rocker y = R sin α: the same pump flow turns the fin faster at large angles),
    capped at ``max_angle_rad``. ``h0`` is the fhan filter step (the paper uses h0 = Ts).
    """

    __slots__ = ("_cos_floor", "alpha", "h0", "kinematic", "omega", "r0", "rate_limit", "ts")

    def __init__(
        self,
        r0: float,
        ts: float,
        rate_limit_rad_s: float,
        *,
        h0: float | None = None,
        kinematic: bool = True,
        max_angle_rad: float = math.radians(45.0),
    ) -> None:
        if not all(0.0 < v < math.inf for v in (r0, ts, rate_limit_rad_s)):
            raise ValueError(
                f"r0, ts and the rate limit must be finite and positive "
                f"(got {r0!r}, {ts!r}, {rate_limit_rad_s!r})"
            )
        self.r0 = r0
        self.ts = ts
        self.h0 = ts if h0 is None else h0
        _check_fhan_parameters(r0, self.h0)  # h0 finite, positive; d neither 0 nor inf
        self.rate_limit = rate_limit_rad_s
        self.kinematic = kinematic
        self._cos_floor = math.cos(min(abs(max_angle_rad), math.radians(80.0)))
        self.alpha = 0.0
        self.omega = 0.0

    def reset(self, alpha_rad: float, omega_rad_s: float = 0.0) -> None:
        self.alpha = alpha_rad
        self.omega = omega_rad_s

    def rate_limit_at(self, alpha: float) -> float:
        """The planned-rate clamp at planned angle ``alpha`` [rad/s]."""
        if not self.kinematic:
            return self.rate_limit
        c = math.cos(alpha)
        return self.rate_limit / (c if c > self._cos_floor else self._cos_floor)

    def _advance(
        self, alpha: float, omega: float, command: float, command_rate: float = 0.0
    ) -> tuple[float, float, float]:
        fh = fhan(alpha - command, omega - command_rate, self.r0, self.h0)
        a_next = alpha + self.ts * omega
        w_next = omega + self.ts * fh
        lim = self.rate_limit_at(a_next)
        if w_next > lim:
            w_next = lim
        elif w_next < -lim:
            w_next = -lim
        return a_next, w_next, (w_next - omega) / self.ts

    def step(self, command_rad: float, command_rate_rad_s: float = 0.0) -> float:
        """Advance the planner one step (eq. 22); returns the planned acceleration used."""
        self.alpha, self.omega, acc = self._advance(
            self.alpha, self.omega, command_rad, command_rate_rad_s
        )
        return acc

    def preview(
        self,
        command_rad: float,
        alpha_out: np.ndarray,
        omega_out: np.ndarray,
        acc_out: np.ndarray,
        command_rate_rad_s: float = 0.0,
        command_limit_rad: float = math.inf,
        command_stop_rad: float = math.nan,
        command_stop_margin_rad: float = 0.0,
    ) -> None:
        """Roll the planner forward from its current state (eq. 26).

        Fills ``alpha_out[j]``, ``omega_out[j]`` (j = 0 … n, j = 0 the current planned state)
        and ``acc_out[j]`` = (ω*(j+1) − ω*(j))/Ts for j = 0 … n−1, where n + 1 is the length of
        ``alpha_out``. The command is held (``command_rate_rad_s`` = 0, eq. 26 as written) or
        extrapolated at the given rate, within ±``command_limit_rad`` and not past
        ``command_stop_rad`` (if given, in the direction of the rate: where a
        :class:`FinalApproach` creep ends; within ``command_stop_margin_rad`` of it the command
        is the stop, held, as the approach does it); fhan then tracks the moving target
        (z2 = ω* − rate). The planner's own state is not changed.
        """
        # The planner step (_advance with fhan of eq. 21) inlined: the same operations in the
        # same order, so the numbers are identical; ~2× faster than calling it per step.
        a = self.alpha
        w = self.omega
        n = alpha_out.shape[0] - 1
        c = command_rad
        rate = command_rate_rad_s
        hi, lo = command_limit_rad, -command_limit_rad
        hi_to, lo_to = hi, lo  # where the command stays once it is past hi (lo)
        if command_stop_rad == command_stop_rad:  # not NaN: the extrapolation ends there
            if rate > 0.0 and command_stop_rad - command_stop_margin_rad < hi:
                hi, hi_to = command_stop_rad - command_stop_margin_rad, command_stop_rad
            elif rate < 0.0 and command_stop_rad + command_stop_margin_rad > lo:
                lo, lo_to = command_stop_rad + command_stop_margin_rad, command_stop_rad
        ts = self.ts
        r0, h0 = self.r0, self.h0
        d = r0 * h0 * h0
        sqrt, cos = math.sqrt, math.cos
        rate_limit, kinematic, floor = self.rate_limit, self.kinematic, self._cos_floor
        a_list = [a]
        w_list = [w]
        acc_list = []
        nr0 = -r0
        for _ in range(n):
            a0 = h0 * (w - rate)
            y = (a - c) + a0
            ay = abs(y)
            a1 = sqrt(d * (d + 8.0 * ay))
            sy_ = 1.0 if y > 0.0 else (-1.0 if y < 0.0 else 0.0)
            a2 = a0 + sy_ * (a1 - d) * 0.5
            # fsg(·, d) as in fhan, with −d < y < d written |y| < d and y = ±d as |y| = d
            sy = 1.0 if ay < d else (0.5 if ay == d else 0.0)
            aa = (a0 + y - a2) * sy + a2 if sy else a2
            aa_abs = abs(aa)
            sa = 1.0 if aa_abs < d else (0.5 if aa_abs == d else 0.0)
            sg = 1.0 if aa > 0.0 else (-1.0 if aa < 0.0 else 0.0)
            fh = nr0 * (aa / d - sg) * sa - r0 * sg if sa or not sg else -r0 * sg
            a_next = a + ts * w
            w_next = w + ts * fh
            if kinematic:
                cs = cos(a_next)
                lim = rate_limit / (cs if cs > floor else floor)
            else:
                lim = rate_limit
            if w_next > lim:
                w_next = lim
            elif w_next < -lim:
                w_next = -lim
            acc_list.append((w_next - w) / ts)
            a, w = a_next, w_next
            a_list.append(a)
            w_list.append(w)
            if rate != 0.0:
                c += ts * rate
                if c > hi:
                    c, rate = hi_to, 0.0
                elif c < lo:
                    c, rate = lo_to, 0.0
        alpha_out[:] = a_list
        omega_out[:] = w_list
        acc_out[:n] = acc_list


#: Tolerance of the final approach's start test against the planner's rounding [rad]
_ROUNDING_RAD = 1e-9


class FinalApproach:
    """Held-back final approach for a set-point jump towards the streamline (docs/tuning.md).

    Moving towards 0° at speed the hydrodynamic moment (eq. 14) drives the fin, and the pump
    has to brake it; a braking shortfall (a leakage error in the model, say) then carries the
    fin past the target. On a set-point jump of at least ``min_jump_rad`` to a target nearer
    to 0° than the planned angle and on its side (0° included), the planner's command is
    held back by ``hold_back_rad`` (or the whole move, if shorter) short of the target; once
    the plan is within ``start_rad`` of that point, the held-back part shrinks at
    ``rate_rad_s``, and once it is within ``end_rad`` (the planner's stopping distance from
    the creep rate, :meth:`stopping_distance`) the command is the target, onto which fhan
    brakes. The plan thus brakes onto the held-back point at r0 (eq. 21) and slides the last
    part onto the target at the creep rate, so the braking error ends before it. Moves away
    from 0° (where the moment brakes the fin itself), moves across it, and a moving command
    (changes below ``min_jump_rad`` per step, also a command stream in 10 ms frames) are
    passed on unchanged. While the approach runs, such a small change that leaves the target
    between the plan and 0° (jitter or re-quantisation of a held set-point) moves the target
    and the approach goes on, with no more held back than is left to go; any other change
    ends it.
    """

    __slots__ = (
        "creeping",
        "direction",
        "end_rad",
        "hold_back_rad",
        "min_jump_rad",
        "rate_rad_s",
        "remaining_rad",
        "start_rad",
        "target",
    )

    def __init__(
        self,
        hold_back_rad: float,
        rate_rad_s: float,
        start_rad: float,
        end_rad: float = 0.0,
        min_jump_rad: float = 0.0,
    ) -> None:
        if not (hold_back_rad > 0.0 and rate_rad_s > 0.0):
            raise ValueError("the final approach needs a hold-back > 0 and a creep rate > 0")
        if not (start_rad >= 0.0 and end_rad >= 0.0 and min_jump_rad >= 0.0):
            raise ValueError("the final approach's start, end and minimum jump must be >= 0")
        if not end_rad < hold_back_rad:
            raise ValueError(
                f"the creep's stopping distance {math.degrees(end_rad):.3g}° is not shorter "
                f"than the hold-back {math.degrees(hold_back_rad):.3g}°: lower the creep rate "
                "or raise the hold-back"
            )
        self.hold_back_rad = hold_back_rad
        self.rate_rad_s = rate_rad_s
        self.start_rad = start_rad
        self.end_rad = end_rad
        self.min_jump_rad = min_jump_rad
        self.reset()

    @staticmethod
    def stopping_distance(rate_rad_s: float, r0: float, h0: float) -> float:
        """Distance in which fhan (eq. 21) stops a plan moving at ``rate_rad_s`` onto a held
        target: ω²/(2·r0) braking plus 2·h0·ω, twice the look-ahead h0·ω of y = z1 + h0·z2
        (the factor 2 is a measured margin, not derived). Measured at
        r0 800°/s², h0 = 1.5·Ts: at 3°/s the law's plan then stays short of the target (with
        the command run onto it, it passes by 0.025°); at 10°/s it still passes by 0.001°."""
        return rate_rad_s * rate_rad_s / (2.0 * r0) + 2.0 * h0 * rate_rad_s

    def reset(self) -> None:
        """Forget the set-point: the next one is compared with the planned angle."""
        self.target = math.nan
        self.direction = 0.0
        self.remaining_rad = 0.0
        self.creeping = False

    @property
    def active(self) -> bool:
        """Whether the planner's command differs from the target (held back or creeping)."""
        return self.remaining_rad > 0.0

    def command(self, target_rad: float, plan_rad: float, ts: float) -> float:
        """The planner's command this step for the set-point ``target_rad``; ``plan_rad`` is
        the planned angle α* at the start of the step.

        While :attr:`active` the command is held, or, once it creeps (to the end), moves at
        ``direction · rate_rad_s``; it must not be extrapolated past the target.
        """
        if target_rad != self.target:
            previous = self.target if self.target == self.target else plan_rad  # NaN: reset
            jump = abs(target_rad - previous) >= self.min_jump_rad
            towards_zero = target_rad * plan_rad >= 0.0 and abs(target_rad) < abs(plan_rad)
            if (
                self.remaining_rad > 0.0
                and not jump
                and towards_zero
                and self.direction * (target_rad - plan_rad) > 0.0
            ):
                # a small change of the approached set-point: go on towards the new value
                self.remaining_rad = min(self.remaining_rad, abs(target_rad - plan_rad))
            else:
                self.remaining_rad = 0.0
                self.creeping = False
                if jump and towards_zero:
                    self.direction = 1.0 if target_rad > plan_rad else -1.0
                    self.remaining_rad = min(self.hold_back_rad, abs(target_rad - plan_rad))
            self.target = target_rad
        if self.remaining_rad > 0.0:
            if not self.creeping:
                held = target_rad - self.direction * self.remaining_rad
                # the planner settles on the held point only to rounding (it may stay 1e-16
                # rad beyond it): a start distance of 0 must still start the creep
                self.creeping = self.direction * (held - plan_rad) <= self.start_rad + _ROUNDING_RAD
            if self.creeping:
                r = self.remaining_rad - self.rate_rad_s * ts
                self.remaining_rad = r if r > self.end_rad else 0.0
            return target_rad - self.direction * self.remaining_rad
        return target_rad
