"""A moving command that arrives in CAN frames (the CCU's CcuCommand every 10 ms) is tracked
as smoothly as one sampled every tick (fincontroller/control/eso_mpc.py, _command_stream).

Before: the MPC's feed-forward took the command's change over one 5 ms fin step, so a command
held for two steps read as twice its rate, then zero: on the 26° / 9 s sine the swashplate
set-point jumped by 3.26° rms from step to step (0.20° unframed) and the phase lag was 0.88°,
beyond the 0.7° target (0.04° unframed).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hil.scenarios import Scenario, get_scenario
from hil.sim import simulate

FRAME_S = 0.010  # DBC GenMsgCycleTime of CcuCommand


class FramedScenario(Scenario):
    """The scenario's command as a CCU sends it: a new value every ``FRAME_S``, held between."""

    def command_rad(self, t: np.ndarray, seed: int = 0) -> np.ndarray:
        return super().command_rad(np.floor(t / FRAME_S + 1e-9) * FRAME_S, seed)


def _framed(name: str) -> FramedScenario:
    base = get_scenario(name)
    return FramedScenario(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})


def _setpoint_step_rms_deg(result, after_s: float = 1.0) -> float:
    tr = result.trace
    every = 5  # fin steps (Ts = 5 ms) of the 1 ms trace
    t, sp = tr["t_s"][::every], tr["swash_setpoint_rad"][::every]
    steps = np.diff(sp)[t[1:] > after_s]
    return math.degrees(float(np.sqrt(np.mean(steps**2))))


def test_a_sine_in_10ms_frames_is_tracked_without_chatter() -> None:
    framed = simulate(_framed("sine-26-9s"), "mpc")
    sampled = simulate("sine-26-9s", "mpc")
    m = framed.metrics
    assert abs(m["amplitude_deg"] - 26.0) <= 0.1, m
    assert abs(m["phase_lag_deg"]) <= 0.7, m
    rms_framed, rms_sampled = _setpoint_step_rms_deg(framed), _setpoint_step_rms_deg(sampled)
    assert rms_framed <= 1.5 * rms_sampled, (rms_framed, rms_sampled)
