"""hil.chatter's measure on a synthetic trace (exact numbers)."""

from __future__ import annotations

import math

import numpy as np

from hil.chatter import chatter


def test_setpoint_step_rms_and_swash_peak_to_peak_in_the_window():
    t = np.arange(0.0, 1.0, 0.001)
    # set-point alternating ±1° every fin-loop step (5 ticks), 0 outside [0.2, 0.8)
    k = (np.arange(t.size) // 5) % 2
    sp = np.where((t >= 0.2) & (t < 0.8), np.where(k == 0, 1.0, -1.0), 0.0)
    swash = np.where(t < 0.5, 0.5, -1.5)
    trace = {"t_s": t, "swash_setpoint_rad": np.radians(sp), "swash_rad": np.radians(swash)}
    out = chatter(trace, 0.2, 0.8)
    assert math.isclose(out["setpoint_step_rms_deg"], 2.0)  # every step changes by 2°
    assert math.isclose(out["swash_p2p_deg"], 2.0)
    quiet = chatter(trace, 0.85, 1.0)
    assert quiet == {"setpoint_step_rms_deg": 0.0, "swash_p2p_deg": 0.0}
