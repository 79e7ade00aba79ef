"""Response metrics of the paper's §4, as pure functions on sampled signals (degrees in,
degrees and seconds out; the simulator converts at this edge)."""

from __future__ import annotations

import math

import numpy as np


def settling_time(
    t: np.ndarray, y: np.ndarray, t_step: float, target: float, step_size: float, band: float
) -> float | None:
    """Time after ``t_step`` from which ``y`` stays within ±band·|step_size| of ``target``.

    None if it is outside the band at the end of the record.
    """
    tol = band * abs(step_size)
    mask = t >= t_step
    tt, yy = t[mask], y[mask]
    outside = np.abs(yy - target) > tol
    if outside[-1]:
        return None
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    return float(tt[last + 1] - t_step)


def overshoot_pct(y: np.ndarray, start: float, target: float) -> float:
    """Largest excursion beyond ``target`` in the step's direction, % of the step (≥ 0)."""
    d = target - start
    if d == 0.0:
        return 0.0
    beyond = np.max(np.sign(d) * (y - target))
    return float(max(0.0, beyond) / abs(d) * 100.0)


def peak(y: np.ndarray, start: float, target: float) -> float:
    """The extreme value in the step's direction."""
    return float(np.max(y) if target >= start else np.min(y))


def steady_state_error(t: np.ndarray, y: np.ndarray, target: float, window_s: float) -> float:
    """|mean(y) − target| over the last ``window_s`` of the record."""
    w = t >= t[-1] - window_s
    return float(abs(np.mean(y[w]) - target))


def sine_fit(t: np.ndarray, y: np.ndarray, period_s: float) -> tuple[float, float, float]:
    """Least-squares fit y ≈ c + a·sin(ωt) + b·cos(ωt); returns (amplitude, phase [deg], c)."""
    w = 2.0 * math.pi / period_s
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(a, b)), math.degrees(math.atan2(b, a)), float(c)


def phase_lag_deg(t: np.ndarray, reference: np.ndarray, y: np.ndarray, period_s: float) -> float:
    """Phase of ``reference`` minus phase of ``y`` at the period's frequency, in degrees."""
    _, ph_r, _ = sine_fit(t, reference, period_s)
    _, ph_y, _ = sine_fit(t, y, period_s)
    return float((ph_r - ph_y + 180.0) % 360.0 - 180.0)


def iae(t: np.ndarray, reference: np.ndarray, y: np.ndarray) -> float:
    """Integral of |reference − y| dt (trapezoidal)."""
    e = np.abs(reference - y)
    return float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(t)))
