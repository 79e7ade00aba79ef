"""Time-optimal settling bound: the fastest arrival *at rest* at the ±2 % band's near edge.

It is the reference that design.md §4 defines and the issue's `step-m43-43` target scales
(``settling_time_s`` ≤ 1.10 × this). It is not a strict lower bound on the ±2 % settling
time: a response may cross the near edge still moving and come to rest inside the band
(step 3 below assumes it arrives there at rest). A bang-coast-bang profile under the same
flow and slew limits that stops exactly at the target enters the band and stays 18–20 ms
earlier: 0.5985 s on 0→40° and 1.2444 s on −43→43° against 0.617 s and 1.264 s (a one-off
calculation in the tenth session's plant review, not a project command).

Method (from the plant parameters alone):

1. The fin moves no faster than the pump can displace oil: the piston speed is
   ẏ = Q/A_e with Q = Q_max·s(t), s = α_s/α_s,max ∈ [−1, 1] (eq. 9), and the fin angle
   follows the rocker geometry y = R·sin α. Leakage, compressibility, inertia and load can
   only slow it down, so they are left out.
2. The swashplate cannot jump: s(t) slews at most at 1/T_r, where T_r is the no-load time of
   a stroke from zero to full swash at the servo valve's rated flow (half of a full
   −max → +max stroke).
3. The step is settled in the ±2 % band when the fin reaches the near band edge
   α_target ∓ 0.02·|Δα| and stays — for a response without overshoot it must arrive there
   at rest, i.e. with the swashplate back at zero.

The fastest such profile of s(t) is bang-coast-bang in the slew limit: ramp to full swash,
cruise, ramp back to zero on arrival. Covering the rocker displacement D = R·|sin α_edge −
sin α_0| takes t = D/v_max + T_r when D ≥ v_max·T_r, or t = 2·√(D·T_r/v_max) for short
steps that never reach full swash, where v_max = Q_max/A_e.
"""

from __future__ import annotations

import math

from hil.params import PlantParams


def bound_settling_time_s(
    params: PlantParams, from_deg: float, to_deg: float, band: float = 0.02
) -> float:
    """The time-optimal ±``band`` settling time [s] of a step ``from_deg`` → ``to_deg``.

    Both angles must be finite and within ±90°, where y = R·sin α is monotonic (``ValueError``
    otherwise); :func:`check_step_angles` also refuses angles beyond the mechanical stop.
    """
    for name, angle in (("from_deg", from_deg), ("to_deg", to_deg)):
        if not math.isfinite(angle) or abs(angle) > 90.0:
            raise ValueError(f"{name}: {angle!r}° is not a finite angle within ±90°")
    delta = to_deg - from_deg
    if delta == 0.0:
        return 0.0
    edge = math.radians(to_deg - math.copysign(band * abs(delta), delta))
    r = params.rocker.arm_m
    distance = abs(r * (math.sin(edge) - math.sin(math.radians(from_deg))))
    v_max = params.pump_max_flow_m3_s / params.cylinder_area_m2
    t_ramp = params.swash_stroke_time_s / 2.0
    if distance >= v_max * t_ramp:
        return distance / v_max + t_ramp
    return 2.0 * math.sqrt(distance * t_ramp / v_max)


def check_step_angles(params: PlantParams, **angles_deg: float) -> None:
    """Raise ``ValueError`` naming an angle [deg] that is not finite or beyond the stop.

    The fin cannot go past ``rocker.stop_deg``, so a step there has no settling time to
    bound. ``angles_deg`` maps a name for the message (e.g. ``--to``) to the angle.
    """
    stop = params.rocker.stop_deg
    for name, angle in angles_deg.items():
        if not math.isfinite(angle):
            raise ValueError(f"{name}: expected a finite angle in degrees, got {angle!r}")
        if abs(angle) > stop:
            raise ValueError(
                f"{name}: {angle:g}° is beyond the mechanical stop at ±{stop:g}° (rocker.stop_deg)"
            )
