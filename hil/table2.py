"""``fin-hil table2``: the paper's Table 2 and sine-tracking figures beside ours.

Every available controller (PID presets, and the MPC when configured) runs both steps and
the 9 s sine on the calibrated plant; each settling time is also shown as a ratio to the
time-optimal bound of :mod:`hil.bound`. Paper-style figures are written as PNG.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fincontroller.control.registry import available_controllers
from fincontroller.controller_config import load_controller_config
from hil.sim import SimResult, simulate

# Paper, Table 2 (simulation / experiment) and §4.2 sine figures.
PAPER_STEPS: dict[tuple[str, str], dict[str, Any]] = {
    ("pid1", "step-0-40"): {"sim": (1.08, 0.00), "exp": (1.13, 0.00)},
    ("pid1", "step-m43-43"): {"sim": (1.30, 1.95), "exp": (1.37, 1.98)},
    ("pid2", "step-0-40"): {"sim": (0.72, 3.26), "exp": (0.92, 2.81)},
    ("pid2", "step-m43-43"): {"sim": (1.21, 5.01), "exp": None},
    ("mpc", "step-0-40"): {"sim": (0.70, 0.00), "exp": (0.79, 0.00)},
    ("mpc", "step-m43-43"): {"sim": (1.20, 0.00), "exp": (1.26, 0.00)},
}
PAPER_SINE = {"pid1": (25.67, 11.60), "pid2": (26.02, 1.20), "mpc": (25.99, 0.70)}
STEPS = ("step-0-40", "step-m43-43")


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def run_table2(json_out: bool = False, plot_dir: str | Path | None = "out/table2") -> int:
    cfg = load_controller_config()
    controllers = available_controllers(cfg)
    runs: dict[tuple[str, str], SimResult] = {}
    for name in controllers:
        for sc in (*STEPS, "sine-26-9s"):
            runs[(name, sc)] = simulate(sc, name, controller_config=cfg)

    rows = []
    for name in controllers:
        for sc in STEPS:
            m = runs[(name, sc)].metrics
            paper = PAPER_STEPS.get((name, sc), {})
            ts, bound = m["settling_time_s"], m["bound_settling_time_s"]
            rows.append(
                {
                    "controller": name,
                    "instruction": sc,
                    "paper_sim": paper.get("sim"),
                    "paper_exp": paper.get("exp"),
                    "settling_time_s": ts,
                    "overshoot_pct": m["overshoot_pct"],
                    "peak_deg": m["peak_deg"],
                    "bound_settling_time_s": bound,
                    "ratio_to_bound": None if ts is None else round(ts / bound, 3),
                }
            )
    sine = []
    for name in controllers:
        m = runs[(name, "sine-26-9s")].metrics
        sine.append(
            {
                "controller": name,
                "paper": PAPER_SINE.get(name),
                "amplitude_deg": m["amplitude_deg"],
                "phase_lag_deg": m["phase_lag_deg"],
            }
        )

    figures = []
    if plot_dir:
        from hil.plots import plot_comparison

        out = Path(plot_dir)
        for sc in (*STEPS, "sine-26-9s"):
            results = [runs[(n, sc)] for n in controllers]
            path = plot_comparison(
                results, out / f"{sc}.png", title=results[0].scenario.description
            )
            figures.append(str(path))

    if json_out:
        print(json.dumps({"steps": rows, "sine": sine, "figures": figures}))
        return 0
    print(
        "Table 2 — step responses "
        "(paper: settling time s / overshoot %; ours on the calibrated plant)"
    )
    head = (
        f"{'controller':<10} {'instruction':<12} {'paper sim':>12} {'paper exp':>12} "
        f"{'ours t_s':>9} {'overshoot':>9} {'peak':>7} {'bound':>7} {'t_s/bound':>9}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        ps = "—" if r["paper_sim"] is None else f"{r['paper_sim'][0]:.2f}/{r['paper_sim'][1]:.2f}"
        pe = "—" if r["paper_exp"] is None else f"{r['paper_exp'][0]:.2f}/{r['paper_exp'][1]:.2f}"
        print(
            f"{r['controller']:<10} {r['instruction']:<12} {ps:>12} {pe:>12} "
            f"{_fmt(r['settling_time_s'], '.3f'):>9} {_fmt(r['overshoot_pct'], '.2f'):>8}% "
            f"{_fmt(r['peak_deg'], '.2f'):>7} {r['bound_settling_time_s']:>7.3f} "
            f"{_fmt(r['ratio_to_bound'], '.2f'):>9}"
        )
    print()
    print("Sine 26°, 9 s (paper §4.2: amplitude deg / phase lag deg)")
    print(f"{'controller':<10} {'paper':>14} {'ours amplitude':>15} {'ours lag':>9}")
    for s in sine:
        p = "—" if s["paper"] is None else f"{s['paper'][0]:.2f}/{s['paper'][1]:.2f}"
        print(
            f"{s['controller']:<10} {p:>14} {s['amplitude_deg']:>15.3f} {s['phase_lag_deg']:>9.3f}"
        )
    if figures:
        print()
        print("figures: " + ", ".join(figures))
    return 0
