"""Swashplate set-point chatter caused by sensor noise, offline (docs/tuning.md).

    python -m hil.chatter [--controller mpc] [--noise-deg 0.02] [--seed 0] [--set KEY=VALUE]…

Runs ``step-0-40`` and ``step-m43-43`` with sensor noise and prints, for the fin at rest after
the step ("hold", t = 1.5–2.6 s) and for the full-flow cruise of the flap ("cruise",
t = 0.6–0.9 s): the rms of the set-point's change from one fin-loop step to the next
(``setpoint_step_rms_deg``) and the peak-to-peak of the real swashplate
(``swash_p2p_deg``). The target matrix lives in ``tests/sim``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence

import numpy as np

from hil.sim import simulate

WINDOWS = {"hold": ("step-0-40", 1.5, 2.6), "cruise": ("step-m43-43", 0.6, 0.9)}


def chatter(
    trace: dict[str, np.ndarray], t0: float, t1: float, fin_loop_ticks: int = 5
) -> dict[str, float]:
    """Set-point step rms (one value per fin-loop step) and swashplate p2p in [t0, t1)."""
    t = trace["t_s"]
    w = (t >= t0) & (t < t1)
    sp = np.degrees(trace["swash_setpoint_rad"][w])[::fin_loop_ticks]
    return {
        "setpoint_step_rms_deg": round(float(np.sqrt(np.mean(np.diff(sp) ** 2))), 4),
        "swash_p2p_deg": round(float(np.ptp(np.degrees(trace["swash_rad"][w]))), 3),
    }


def measure(
    controller: str = "mpc", noise_deg: float = 0.02, seed: int = 0, overrides: Sequence[str] = ()
) -> dict[str, dict[str, float]]:
    """Chatter in each window of :data:`WINDOWS` for ``controller`` with sensor noise."""
    out = {}
    for name, (scenario, t0, t1) in WINDOWS.items():
        r = simulate(
            scenario, controller, controller_overrides=overrides, noise_deg=noise_deg, seed=seed
        )
        out[name] = chatter(r.trace, t0, t1)
    return out


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m hil.chatter", description=__doc__)
    p.add_argument("--controller", default="mpc")
    p.add_argument("--noise-deg", type=float, default=0.02)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    res = measure(args.controller, args.noise_deg, args.seed, args.set)
    print(json.dumps({"controller": args.controller, "noise_deg": args.noise_deg, **res}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
