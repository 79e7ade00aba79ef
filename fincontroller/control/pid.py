"""Fin-angle PID with integral clamp and incomplete derivative (paper eq. 42).

    u(k)  = K_fp e(k) + K_fi esum(k) + u_d(k)
    u_d(k) = β_cf u_d(k−1) + K_fd (1 − β_cf)(e(k) − e(k−1)) / T_s
    esum  = Σ e T_s, clamped to ±i_l

The paper gives the gains without units. We hold them in the paper's numbers together with
the unit reading (``error_unit_rad``: one unit of e; ``output_unit_rad``: one unit of u, in
swashplate radians) and convert to SI once, here. The clamp is applied to the accumulator
itself, so the integral unwinds as soon as the error changes sign (anti-windup), instead of
the raw sum growing behind a clamped output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fincontroller.control.base import FinLoopTelemetry


@dataclass(frozen=True, slots=True)
class PidGains:
    """Eq. 42 gains in the paper's units, plus the reading of those units."""

    kp: float
    ki: float
    kd: float
    beta: float
    integral_limit: float
    error_unit_rad: float
    output_unit_rad: float


class FinPid:
    """Eq. 42 as a :class:`~fincontroller.control.base.FinAngleLaw`."""

    __slots__ = (
        "_d",
        "_e_prev",
        "_i_lim",
        "_kd",
        "_ki",
        "_kp",
        "_span",
        "_sum",
        "gains",
        "name",
        "swash_limit_rad",
        "telemetry",
        "ts_s",
    )

    def __init__(self, name: str, gains: PidGains, ts_s: float, swash_limit_rad: float) -> None:
        if not 0.0 <= gains.beta < 1.0:
            raise ValueError("beta (β_cf) must be in [0, 1)")
        self.name = name
        self.gains = gains
        self.ts_s = ts_s
        self.swash_limit_rad = swash_limit_rad
        scale = gains.output_unit_rad / gains.error_unit_rad
        self._kp = gains.kp * scale
        self._ki = gains.ki * scale
        self._kd = gains.kd * scale
        self._i_lim = gains.integral_limit * gains.error_unit_rad  # [rad·s]
        self.telemetry = FinLoopTelemetry()
        self._sum = 0.0
        self._d = 0.0
        self._e_prev = 0.0
        self._span = 1  # fin-loop periods since the last step (more after skip())

    def reset(
        self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
    ) -> None:
        # (the rate is not needed: the PID's derivative restarts from the first error)
        self._sum = 0.0
        self._d = 0.0
        self._e_prev = 0.0
        self._span = 1
        self.telemetry = FinLoopTelemetry(
            planned_reference_rad=fin_angle_rad, rejected_inputs=self.telemetry.rejected_inputs
        )

    @property
    def integral_rad_s(self) -> float:
        """The clamped integral of the error, ∫e dt [rad·s]."""
        return self._sum

    def skip(self, command_rad: float) -> None:
        """A fin-step deadline the harness missed (a stall): the next :meth:`step` spans one
        more period. Before, it took the whole gap for one T_s: a derivative kick of the gap's
        length in periods, and an integral short by the gap."""
        self._span += 1

    def step(self, command_rad: float, fin_angle_rad: float, swash_angle_rad: float) -> float:
        """One fin-loop step of eq. 42. A non-finite command or fin angle holds the last
        set-point and the state (integral, derivative), and is counted in
        ``telemetry.rejected_inputs``.

        After :meth:`skip` (n periods since the last step) the step is what n steps would
        have given with the error moving linearly from the last one to this one, as the
        swashplate PD does across missed ticks: the rectangle sum of those n errors, clamped
        once, and the derivative over n·T_s with the filter decayed by β_cf^n. For n = 1 the
        numbers are eq. 42's exactly."""
        e = command_rad - fin_angle_rad
        t = self.telemetry
        if not math.isfinite(e):
            t.rejected_inputs += 1
            return t.swash_setpoint_rad
        n = self._span
        self._span = 1
        e_prev = self._e_prev
        ts = self.ts_s
        if n == 1:
            s = self._sum + e * ts
        else:  # Σ_{k=1..n} (e_prev + (e − e_prev)·k/n)·T_s
            s = self._sum + (n * e_prev + 0.5 * (n + 1) * (e - e_prev)) * ts
        lim = self._i_lim
        self._sum = lim if s > lim else (-lim if s < -lim else s)
        decay = self.gains.beta**n
        self._d = decay * self._d + self._kd * (1.0 - decay) * (e - e_prev) / (n * ts)
        self._e_prev = e
        u = self._kp * e + self._ki * self._sum + self._d
        umax = self.swash_limit_rad
        u = umax if u > umax else (-umax if u < -umax else u)
        if not math.isfinite(u):
            u = 0.0
        t.planned_reference_rad = command_rad
        t.swash_setpoint_rad = u
        return u
