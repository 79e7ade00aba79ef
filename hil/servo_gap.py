"""How a stall of the controller itself (missed base ticks) disturbs an offline run.

The fin servo misses ``gap`` base ticks from ``t0`` on (the valve current and swashplate
set-point are held, as the runtime's last valve command is), then runs one tick with
``ticks = gap + 1``, as the daemon's loop does after a stall. Printed per case: the largest
departure of the fin from the same run without a gap within ``--window-s`` after the gap
(short, so that where friction happens to hold the fin at the end of a move does not
count), and the scenario's metrics::

    python -m hil.servo_gap [--scenario step-0-40] [--controller mpc] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fincontroller.control.fin import FinServo
from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from hil.sim import simulate


class StallingServo:
    """A :class:`FinServo` whose harness stalls once: ``gap`` ticks from tick ``k0`` on."""

    def __init__(self, servo: FinServo, k0: int, gap: int) -> None:
        self._servo, self._k0, self._gap = servo, k0, gap
        self._k = 0
        self._valve = 0.0

    def __getattr__(self, name: str):  # telemetry, swash_setpoint_rad, base_ts_s, reset…
        return getattr(self._servo, name)

    def tick(self, command_rad: float, fin_rad: float, swash_rad: float) -> float:
        k = self._k
        self._k += 1
        if self._k0 <= k < self._k0 + self._gap:
            return self._valve  # stalled: the last valve command stays
        ticks = self._gap + 1 if k == self._k0 + self._gap else 1
        self._valve = self._servo.tick(command_rad, fin_rad, swash_rad, True, ticks)
        return self._valve


def run(scenario: str, controller: str, t0_s: float, gap: int) -> tuple[np.ndarray, dict]:
    """The fin angle [°] at every base tick and the metrics, with ``gap`` ticks missed
    from ``t0_s`` on (``gap`` 0: no stall)."""
    cfg = load_controller_config()
    servo = build_fin_servo(controller, cfg)
    k0 = round(t0_s / servo.base_ts_s)
    result = simulate(scenario, controller, servo=StallingServo(servo, k0, gap))
    return np.degrees(result.trace["fin_rad"]), result.metrics


def departure_deg(
    scenario: str,
    controller: str,
    t0_s: float,
    gap_ms: float,
    window_s: float,
    base: np.ndarray | None = None,
) -> tuple[float, dict]:
    """The largest |fin − fin without a gap| [°] within ``window_s`` after a ``gap_ms``
    stall at ``t0_s``, and the stalled run's metrics. ``base``: the run without a gap, if
    already at hand (it is the same for every stall of a scenario)."""
    base_ts = load_controller_config().base_tick_s
    gap = round(gap_ms * 1e-3 / base_ts)
    if base is None:
        base, _ = run(scenario, controller, 0.0, 0)
    fin, m = run(scenario, controller, t0_s, gap)
    k1 = round(t0_s / base_ts) + gap
    k2 = k1 + round(window_s / base_ts)
    return float(np.abs(fin - base)[k1:k2].max()), m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="step-0-40")
    ap.add_argument("--controller", default="mpc")
    ap.add_argument("--t0", type=float, nargs="+", default=[0.15, 0.35, 0.6, 0.75])
    ap.add_argument("--gap-ms", type=int, nargs="+", default=[5, 10, 20, 50])
    ap.add_argument("--window-s", type=float, default=0.1, help="departure measured over this")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    base, _ = run(a.scenario, a.controller, 0.0, 0)  # once: the run without a gap
    for t0 in a.t0:
        for gap_ms in a.gap_ms:
            dep, m = departure_deg(a.scenario, a.controller, t0, gap_ms, a.window_s, base)
            rows.append(
                {
                    "t0_s": t0,
                    "gap_ms": gap_ms,
                    "max_departure_deg": round(dep, 3),
                    "overshoot_pct": m["overshoot_pct"],
                    "settling_time_s": m["settling_time_s"],
                }
            )
    if a.json:
        print(json.dumps(rows))
        return
    print(
        f"{a.scenario}, {a.controller}: largest departure from the run without a gap, "
        f"within {a.window_s:g} s after it"
    )
    for r in rows:
        print(
            f"  gap {r['gap_ms']:3d} ms at {r['t0_s']:.2f} s: {r['max_departure_deg']:6.3f}°"
            f"  overshoot {r['overshoot_pct']} %  settling {r['settling_time_s']} s"
        )


if __name__ == "__main__":
    main()
