"""After a long stall the fin law skips at most 100 ms of missed fin steps (20 at the
packaged Ts = 5 ms), whatever the stall's length: a 2 s stall costs the late tick 20
planner steps, not 399 (≈ 3 ms)."""

from __future__ import annotations

from fincontroller.control.fin import FinServo
from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config


def test_a_two_second_stall_skips_100_ms_of_fin_steps() -> None:
    cfg = load_controller_config()
    inner = build_fin_servo("pid1", cfg)
    assert inner.decimation == 5 and inner.law.ts_s == 0.005
    skips: list[float] = []

    class CountingLaw:
        name, ts_s, telemetry = "count", inner.law.ts_s, inner.law.telemetry

        def reset(self, fin, swash, rate=0.0):
            pass

        def skip(self, cmd):
            skips.append(cmd)

        def step(self, *a):
            return 0.0

    servo = FinServo(CountingLaw(), inner.pd)
    servo.reset(0.0, 0.0)
    servo.tick(0.1, 0.0, 0.0)
    servo.tick(0.1, 0.0, 0.0, True, 2000)  # 1999 ticks missed, tick 2000 a deadline
    assert servo.fin_steps_missed == 399
    assert len(skips) == 20  # 100 ms of fin steps
