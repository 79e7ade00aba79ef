"""Interfaces between the control core and the harnesses that run it.

A fin-angle law (C1 of the paper's Fig. 3: PID, or TD → ESO → MPC) runs every fin-loop period
Ts and returns the swashplate set-point α_sr; a law whose observer runs at the base tick
(:class:`ObservingLaw`) also takes the samples of the ticks in between. The swashplate PD (C2,
eq. 39) runs at the base tick and turns α_sr into the servo-valve current. :class:`FinServo` in
``fin.py`` composes the two; the simulator, the HIL node and the daemon only ever call
``FinServo.tick``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable


@dataclass(slots=True)
class FinLoopTelemetry:
    """What a fin-angle law exposes after each step (read by status, diagnostics, plots).

    Mutated in place every step so that the hot path allocates nothing.
    """

    planned_reference_rad: float = 0.0
    planned_rate_rad_s: float = 0.0
    swash_setpoint_rad: float = 0.0
    disturbance_estimate: float = 0.0
    qp_iterations: int = 0
    qp_skipped: bool = False
    qp_fallbacks: int = 0
    qp_failures_in_row: int = 0
    estimator_resets: int = 0  # cumulative: the observer restarted on a non-finite estimate
    rejected_inputs: int = (
        0  # cumulative: steps whose inputs were not finite, or no fin angle (held)
    )


@runtime_checkable
class FinAngleLaw(Protocol):
    """A fin-angle control law, stepped every ``ts_s`` seconds."""

    name: str
    ts_s: float
    telemetry: FinLoopTelemetry

    def reset(
        self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
    ) -> None:
        """Start at the given measured angles, the fin moving at ``fin_rate_rad_s`` (0: at
        rest; e.g. estimated from the last fin samples), bumpless."""
        ...

    def step(self, command_rad: float, fin_angle_rad: float, swash_angle_rad: float) -> float:
        """One fin-loop step: fin angle command and measurements in, α_sr [rad] out.

        ``swash_angle_rad`` is the swashplate angle actually applied (measured), which the
        ESO of eq. 30 needs; a PID may ignore it.
        """
        ...

    def skip(self, command_rad: float) -> None:
        """A fin-step deadline passed without a step (the harness stalled): advance the
        law's own clock by one period — its planner (``command_rad`` is the newest command;
        the MPC plans on with the one it last stepped on), its observer by prediction, the
        time base of its integral and derivative — holding the set-point.
        :class:`~fincontroller.control.fin.FinServo` calls it before the late step."""
        ...


@runtime_checkable
class ObservingLaw(FinAngleLaw, Protocol):
    """A fin-angle law whose estimator runs ``observer_substeps`` times per Ts (at the base
    tick): :class:`~fincontroller.control.fin.FinServo` gives it each tick's samples between
    its fin steps through :meth:`observe`, and :meth:`step` does the last sub-step."""

    observer_substeps: int

    def step(
        self,
        command_rad: float,
        fin_angle_rad: float,
        swash_angle_rad: float,
        fin_fresh: bool = True,
    ) -> float:
        """As :meth:`FinAngleLaw.step`; ``fin_fresh`` False: the fin sample is the held value
        of an earlier tick (no new frame), which the estimator must not correct on."""
        ...

    def observe(self, fin_angle_rad: float, swash_angle_rad: float, fin_fresh: bool = True) -> None:
        """One estimator sub-step with this tick's measured fin and swashplate angles
        (``fin_fresh`` as in :meth:`step`)."""
        ...
