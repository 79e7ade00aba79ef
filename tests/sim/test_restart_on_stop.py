"""A servo restart with the fin resting on the 45° stop (a long valve-neutral STANDBY left the
swashplate out and the pump drove it there), the command at 43°: the fin must come off the
stop about as fast as with PID1. Before, the MPC's observer started with a disturbance that
balanced the 28.5° swashplate and held the fin on the stop for 1.97 s (PID1: 0.13 s)."""

from __future__ import annotations

import numpy as np
import pytest

from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from hil.scenarios import Scenario, Step
from hil.sim import simulate

SCENARIO = Scenario("m43-43-long", "step", 4.0, 0.0, -43.0, "", steps=(Step(0.1, -43.0, 43.0),))
K0, GAP = 1000, 600  # valve neutral from 1.0 to 1.6 s: the fin ends on the stop


class NeutralGap:
    def __init__(self, servo) -> None:
        self.servo, self.k = servo, 0

    base_ts_s = property(lambda self: self.servo.base_ts_s)
    telemetry = property(lambda self: self.servo.telemetry)
    swash_setpoint_rad = property(lambda self: self.servo.swash_setpoint_rad)

    def reset(self, fin: float, swash: float) -> None:
        self.servo.reset(fin, swash)

    def tick(self, command: float, fin: float, swash: float) -> float:
        k = self.k
        self.k += 1
        if K0 <= k < K0 + GAP:
            return 0.0
        if k == K0 + GAP:
            self.servo.reset(fin, swash)  # at rest on the stop: rate 0
        return self.servo.tick(command, fin, swash)


@pytest.mark.parametrize("controller", ["mpc", "pid1"])
def test_restarted_on_the_stop_the_fin_comes_off_it(controller: str) -> None:
    cfg = load_controller_config()
    r = simulate(
        SCENARIO,
        controller,
        controller_config=cfg,
        servo=NeutralGap(build_fin_servo(controller, cfg)),
    )
    fin = np.degrees(r.trace["fin_rad"])
    t = K0 + GAP
    assert fin[t] > 44.9  # the restart really is on the stop
    on_stop_ms = int(np.count_nonzero(fin[t:] > 44.9))
    assert on_stop_ms <= 250, on_stop_ms
    assert abs(fin[-1] - 43.0) < 0.1 and fin[t:].min() > 42.5  # onto the command, no dip
