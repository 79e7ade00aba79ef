"""Composition of the fin servo: fin-angle law (every Ts) → swashplate PD (every base tick).

This is the one object that the offline simulator, the HIL node and the daemon all run:
each base tick they call :meth:`FinServo.tick` with the newest samples and write the valve
current it returns. A law whose observer runs at the base tick
(:class:`~fincontroller.control.base.ObservingLaw`, the MPC with ``mpc.eso.rate: base_tick``)
gets the samples of the ticks between its fin steps too. No harness-specific branches live here.
"""

from __future__ import annotations

from fincontroller.control.base import FinAngleLaw, FinLoopTelemetry
from fincontroller.control.swashplate import SwashplatePD

#: After a stall the law skips at most this many missed fin steps (100 ms at Ts = 5 ms; for
#: the MPC a planner step each, a preview of N_p steps when the command moves), so that the
#: tick after a long stall stays short; beyond it the law runs behind real time by the
#: rest, as it did before skipping existed.
MAX_SKIPPED_FIN_STEPS = 20


class FinServo:
    """Multi-rate fin servo: ``law`` every ``decimation`` ticks, ``pd`` every tick.

    A law with ``observer_substeps`` > 1 (the ESO at the base tick) also gets the samples of
    the ticks in between, through its ``observe(fin_angle_rad, swash_angle_rad,
    fin_fresh)``, and is told on every tick, fin steps included, when the fin sample is a
    held one (``fin_fresh`` False), so that its estimator does not correct on it; any other
    law just gets the held value.
    """

    __slots__ = (
        "_count",
        "_observe",
        "decimation",
        "fin_step_due",
        "fin_steps_missed",
        "law",
        "pd",
        "swash_setpoint_rad",
    )

    def __init__(self, law: FinAngleLaw, pd: SwashplatePD) -> None:
        ratio = law.ts_s / pd.gains.ts_s
        decimation = round(ratio)
        if decimation < 1 or abs(ratio - decimation) > 1e-9:
            raise ValueError(
                f"fin-loop period {law.ts_s} s must be a whole multiple of the base tick "
                f"{pd.gains.ts_s} s"
            )
        substeps = getattr(law, "observer_substeps", 1)
        if substeps not in (1, decimation):
            raise ValueError(
                f"the law observes {substeps} times per fin step, the servo ticks {decimation}"
            )
        # A law whose observer runs at the base tick gets every tick's samples (observe()),
        # and only it may skip a held sample's correction: with one correction per Ts
        # (``observer_substeps`` 1) the fin step corrects on the newest sample, held or not,
        # as it always did. A law with sub-steps is an ObservingLaw: its step() takes
        # ``fin_fresh`` as its observe() does.
        self._observe = law.observe if substeps > 1 else None
        self.law = law
        self.pd = pd
        self.decimation = decimation
        self._count = 0
        self.swash_setpoint_rad = 0.0
        self.fin_step_due = True
        self.fin_steps_missed = 0  # fin-step deadlines the last tick found passed (a gap)

    @property
    def telemetry(self) -> FinLoopTelemetry:
        return self.law.telemetry

    @property
    def base_ts_s(self) -> float:
        return self.pd.gains.ts_s

    def reset(
        self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
    ) -> None:
        """Bumpless start from the measured state (the fin moving at ``fin_rate_rad_s``: a
        restart mid-motion); the next tick runs the fin law."""
        self.law.reset(fin_angle_rad, swash_angle_rad, fin_rate_rad_s)
        self.pd.reset(0.0)
        self._count = 0
        self.fin_step_due = True
        self.swash_setpoint_rad = swash_angle_rad

    def tick(
        self,
        command_rad: float,
        fin_angle_rad: float,
        swash_angle_rad: float,
        fin_fresh: bool = True,
        ticks: int = 1,
    ) -> float:
        """One base tick; returns the servo-valve current [A]. ``fin_fresh`` False: no new
        fin sample arrived this tick and ``fin_angle_rad`` is the held one.

        ``ticks`` > 1: the harness missed ``ticks`` − 1 base ticks before this one (a stall).
        The fin steps stay on their grid of ``decimation`` base deadlines: the skipped ticks
        advance the phase, and a fin-step deadline that fell into the gap is counted in
        ``fin_steps_missed`` and the fin law runs on this tick instead (late, at once, not
        up to ``decimation`` − 1 ticks later); the PD takes the gap as its time step.
        Before, the phase counted executed ticks only, so a gap shifted every later fin step
        and a fin step due in the gap waited for the shifted grid, uncounted. The law's
        :meth:`~fincontroller.control.base.FinAngleLaw.skip` is called for each missed
        deadline but the one it runs for (at most ``MAX_SKIPPED_FIN_STEPS``), so that its
        planner and observer stay on time."""
        dec = self.decimation
        phase = self._count  # this tick's place on the grid (0: a fin-step deadline)
        missed = 0
        if ticks > 1:
            # fin-step deadlines among the skipped ticks (phases phase … phase + ticks − 2)
            missed = (phase + ticks - 2) // dec - (phase - 1) // dec
            phase = (phase + ticks - 1) % dec
        self.fin_steps_missed = missed
        if missed:
            # keep the law on time: each missed deadline but the one run late now (all of
            # them when this tick is itself a deadline) is skipped, with no measurement
            skip = self.law.skip
            for _ in range(min(missed if phase == 0 else missed - 1, MAX_SKIPPED_FIN_STEPS)):
                skip(command_rad)
        if phase == 0 or missed:
            if fin_fresh or self._observe is None:
                sp = self.law.step(command_rad, fin_angle_rad, swash_angle_rad)
            else:
                sp = self.law.step(command_rad, fin_angle_rad, swash_angle_rad, False)
            self.swash_setpoint_rad = sp
        elif self._observe is not None:
            self._observe(fin_angle_rad, swash_angle_rad, fin_fresh)
        phase += 1
        self._count = 0 if phase >= dec else phase
        self.fin_step_due = self._count == 0
        return self.pd.step(self.swash_setpoint_rad, swash_angle_rad, ticks)
