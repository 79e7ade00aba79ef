"""Paper-style figures (matplotlib, headless): fin angle vs time with reference and
swashplate angle, in degrees (plots are an edge)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hil.sim import SimResult


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(res: SimResult, path: str | Path) -> Path:
    """One run: command, planned reference, fin angle; swashplate angle below."""
    return plot_comparison([res], path, title=f"{res.scenario.description}")


def plot_comparison(results: Sequence[SimResult], path: str | Path, title: str = "") -> Path:
    """Several controllers on one scenario, like the paper's Fig. 5, 6 and 8."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    first = results[0]
    t = first.trace["t_s"]
    ax1.plot(t, np.degrees(first.trace["command_rad"]), "k--", lw=1, label="command")
    for res in results:
        name = res.metrics["controller"]
        line = ax1.plot(t, np.degrees(res.trace["fin_rad"]), lw=1.4, label=f"{name} fin angle")
        if name == "mpc":
            ax1.plot(
                t,
                np.degrees(res.trace["reference_rad"]),
                ":",
                lw=1,
                color=line[0].get_color(),
                label="mpc planned reference (TD)",
            )
        ax2.plot(
            t, np.degrees(res.trace["swash_rad"]), lw=1, color=line[0].get_color(), label=f"{name}"
        )
    ax1.set_ylabel("fin angle [deg]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc="best", fontsize=8)
    ax1.set_title(title, fontsize=10)
    ax2.set_ylabel("swashplate [deg]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
