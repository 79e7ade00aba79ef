"""A servo restart mid-motion: the valve neutral for 30 ms (a short STANDBY, the swashplate
holding its angle, the fin coasting on the pump's flow), then ``servo.reset`` with the
measured angles and the fin's rate from its samples, as the daemon does on re-entering an
active mode. Before the rate was passed, the MPC restarted as if at rest: 7.2 % overshoot on
0 → 40° and 0.47 s on the 45° stop on ±43°, where the PIDs were unaffected."""

from __future__ import annotations

import numpy as np
import pytest

from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from hil.scenarios import Scenario, Step
from hil.sim import simulate

GAP_TICKS = 30


class NeutralGap:
    """Wraps a FinServo: ticks ``k0`` … ``k0`` + ``gap`` give 0 A; then a reset with the rate
    of the last 20 ms of fin samples, as the daemon estimates it (or 0 with ``with_rate``
    False)."""

    def __init__(self, servo, k0: int, gap: int = GAP_TICKS, with_rate: bool = True) -> None:
        self.servo, self.k0, self.gap, self.with_rate = servo, k0, gap, with_rate
        self.k = 0
        self.fin: list[float] = []

    base_ts_s = property(lambda self: self.servo.base_ts_s)
    telemetry = property(lambda self: self.servo.telemetry)
    swash_setpoint_rad = property(lambda self: self.servo.swash_setpoint_rad)

    def reset(self, fin: float, swash: float) -> None:
        self.servo.reset(fin, swash)

    def tick(self, command: float, fin: float, swash: float) -> float:
        k = self.k
        self.k += 1
        self.fin.append(fin)
        if self.k0 <= k < self.k0 + self.gap:
            return 0.0
        if k == self.k0 + self.gap:
            rate = (fin - self.fin[-21]) / 0.020 if self.with_rate else 0.0
            self.servo.reset(fin, swash, rate)
        return self.servo.tick(command, fin, swash)


@pytest.mark.parametrize(
    ("scenario", "k0"), [("step-0-40", 300), ("step-0-40", 500), ("step-m43-43", 1000)]
)
def test_mpc_restarted_mid_motion_with_the_fins_rate_does_not_overshoot(
    scenario: str, k0: int
) -> None:
    cfg = load_controller_config()
    servo = NeutralGap(build_fin_servo("mpc", cfg), k0)
    m = simulate(scenario, "mpc", controller_config=cfg, servo=servo).metrics
    assert m["overshoot_pct"] <= 0.5 and m["limit_contact_s"] == 0.0, m
    assert m["max_abs_angle_deg"] < 44.0


def test_restarted_as_if_at_rest_it_overshoots() -> None:
    """The mechanism the rate removes (so the test above cannot pass for another reason)."""
    cfg = load_controller_config()
    servo = NeutralGap(build_fin_servo("mpc", cfg), 300, with_rate=False)
    m = simulate("step-0-40", "mpc", controller_config=cfg, servo=servo).metrics
    assert m["overshoot_pct"] > 5.0


#: from −43° to 43° and on: valve neutral from 1.0 to 1.6 s, the pump drives the fin onto the
#: 45° stop and holds it there
ON_STOP = Scenario("m43-43-long", "step", 4.0, 0.0, -43.0, "", steps=(Step(0.1, -43.0, 43.0),))


@pytest.mark.parametrize("controller", ["mpc", "pid1"])
def test_restarted_on_the_stop_the_fin_comes_off_it(controller: str) -> None:
    """A restart with the fin resting on the 45° stop (a long valve-neutral STANDBY left the
    swashplate out), the command at 43°: off the stop about as fast as with PID1. Before, the
    MPC's observer started with a disturbance that balanced the 28.5° swashplate and held the
    fin on the stop for 1.97 s (PID1: 0.13 s)."""
    cfg = load_controller_config()
    k0, gap = 1000, 600
    servo = NeutralGap(build_fin_servo(controller, cfg), k0, gap)
    fin = np.degrees(
        simulate(ON_STOP, controller, controller_config=cfg, servo=servo).trace["fin_rad"]
    )
    t = k0 + gap
    assert fin[t] > 44.9  # the restart really is on the stop
    on_stop_ms = int(np.count_nonzero(fin[t:] > 44.9))
    assert on_stop_ms <= 250, on_stop_ms
    assert abs(fin[-1] - 43.0) < 0.1 and fin[t:].min() > 42.5  # onto the command, no dip
