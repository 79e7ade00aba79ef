"""Swashplate PD controller with incomplete derivative (paper eq. 39).

    u_sc(k) = K_sp e_sr(k) + u_sd(k)
    u_sd(k) = β_cs u_sd(k−1) + K_sd (1 − β_cs) (e_sr(k) − e_sr(k−1)) / T_s

e_sr = α_sr − α_s is the swashplate angle error [rad]; the output is the servo-valve
current [A] (the amplifier of eq. 7 is folded into the gains), clipped to ±current_limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SwashPdGains:
    """Gains of eq. 39 in SI: A/rad, A·s/rad; ``beta`` is β_cs ∈ [0, 1)."""

    kp_a_per_rad: float
    kd_a_s_per_rad: float
    beta: float
    ts_s: float
    current_limit_a: float


class SwashplatePD:
    """Eq. 39 at the base tick: swashplate set-point and angle in, valve current out."""

    __slots__ = ("_d", "_e_prev", "gains", "output_a")

    def __init__(self, gains: SwashPdGains) -> None:
        if not 0.0 <= gains.beta < 1.0:
            raise ValueError("beta (β_cs) must be in [0, 1)")
        self.gains = gains
        self._d = 0.0
        self._e_prev = 0.0
        self.output_a = 0.0

    def reset(self, error_rad: float = 0.0) -> None:
        """Clear the derivative state; ``error_rad`` seeds e(k−1) to avoid a derivative kick."""
        self._d = 0.0
        self._e_prev = error_rad
        self.output_a = 0.0

    def step(self, setpoint_rad: float, swash_angle_rad: float, ticks: int = 1) -> float:
        """One base tick of eq. 39: the valve current [A]. A non-finite set-point or angle
        gives a neutral valve (0 A) and leaves the state as it was, so that one bad sample
        does not stay in the derivative; the harness counts and faults it.

        ``ticks`` > 1: that many base periods passed since the last step (the loop missed
        ticks): the error difference is taken over ``ticks``·T_s and the filter memory
        decays by β_cs^ticks, the exact result for an error that moved linearly over the
        gap. Divided by one T_s instead, a 40 ms stall put a 17-fold derivative kick on the
        valve (full reverse current for two ticks)."""
        g = self.gains
        e = setpoint_rad - swash_angle_rad
        if not math.isfinite(e):
            self.output_a = 0.0
            return 0.0
        decay = g.beta**ticks  # β_cs for one tick, as eq. 39 (the same numbers exactly)
        slope = (e - self._e_prev) / (ticks * g.ts_s)
        self._d = decay * self._d + g.kd_a_s_per_rad * (1.0 - decay) * slope
        self._e_prev = e
        u = g.kp_a_per_rad * e + self._d
        lim = g.current_limit_a
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.output_a = u
        return u
