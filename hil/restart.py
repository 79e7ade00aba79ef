"""Servo restarts in the offline simulator: the valve neutral for a while (a STANDBY with
the swashplate left out), then ``servo.reset`` with the measured angles and the fin's rate
from its last 20 ms of samples, as the daemon does on re-entering an active mode.

``python -m hil.restart`` prints, per case and controller, the metrics with the rate passed
and with the restart taken as at rest (rate 0), and the milliseconds spent on the 45° stop
after the restart (docs/tuning.md, "Restart mid-motion").
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

import numpy as np

from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from hil.scenarios import Scenario, Step
from hil.sim import simulate

#: from −43° to 43° and on: a long neutral gap lets the pump drive the fin onto the stop
ON_STOP = Scenario("m43-43-long", "step", 4.0, 0.0, -43.0, "", steps=(Step(0.1, -43.0, 43.0),))
STOP_DEG = 44.9  # beyond this the fin is on the 45° stop


class NeutralGap:
    """Wraps a FinServo: ticks ``k0`` … ``k0`` + ``gap`` give 0 A; then a reset with the rate
    of the last 20 ms of fin samples, as the daemon estimates it (or 0 with ``with_rate``
    False)."""

    def __init__(self, servo, k0: int, gap: int = 30, with_rate: bool = True) -> None:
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


@dataclass(frozen=True)
class Case:
    scenario: str | Scenario
    k0: int  # base tick (ms) at which the valve goes neutral
    gap: int  # ticks of neutral valve


#: 30 ms mid-motion at 0.3 / 0.5 s (0 → 40°) and 1.0 s (±43°); 600 ms ending on the stop
CASES = {
    "step-0-40@0.3": Case("step-0-40", 300, 30),
    "step-0-40@0.5": Case("step-0-40", 500, 30),
    "step-m43-43@1.0": Case("step-m43-43", 1000, 30),
    "on-stop@1.0+0.6": Case(ON_STOP, 1000, 600),
}


def run_case(case: Case, controller: str, with_rate: bool = True) -> dict:
    """The run's metrics plus ``on_stop_ms`` after the restart and ``fin_at_restart_deg``."""
    cfg = load_controller_config()
    servo = NeutralGap(build_fin_servo(controller, cfg), case.k0, case.gap, with_rate)
    r = simulate(case.scenario, controller, controller_config=cfg, servo=servo)
    fin = np.degrees(r.trace["fin_rad"])
    t = case.k0 + case.gap
    return {
        **r.metrics,
        "fin_at_restart_deg": round(float(fin[t]), 3),
        "on_stop_ms": int(np.count_nonzero(fin[t:] > STOP_DEG)),
        "min_after_restart_deg": round(float(fin[t:].min()), 3),
        "final_deg": round(float(fin[-1]), 3),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.restart", description=__doc__.split("\n\n")[0])
    p.add_argument("--controllers", default="mpc,pid1")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    out = []
    for name, case in CASES.items():
        for ctl in args.controllers.split(","):
            for with_rate in (True, False):
                m = run_case(case, ctl, with_rate)
                out.append({"case": name, "controller": ctl, "rate": with_rate, **m})
    if args.json:
        print(json.dumps(out))
        return 0
    for row in out:
        ts = row["settling_time_s"]
        print(
            f"{row['case']:17s} {row['controller']:5s} rate={'est' if row['rate'] else '0  '} "
            f"t_s {ts if ts is not None else math.nan:6.3f} s  os {row['overshoot_pct']:6.3f} %  "
            f"peak {row['peak_deg']:6.2f}°  on stop {row['on_stop_ms']:5d} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
