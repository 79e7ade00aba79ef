"""Angle sensors of the rig: quantisation, seeded Gaussian noise and a pure delay."""

from __future__ import annotations

import math
from collections import deque

import numpy as np


class AngleSensor:
    """Samples a true angle once per base tick; returns what the sensor would report.

    ``delay_ticks`` whole base ticks of transport delay, additive Gaussian noise of
    ``noise_rad`` (from a seeded generator, so runs are reproducible), then quantisation to
    ``resolution_rad`` (0 = ideal).
    """

    def __init__(
        self,
        resolution_rad: float,
        noise_rad: float,
        delay_ticks: int,
        rng: np.random.Generator,
    ) -> None:
        if delay_ticks < 0:
            raise ValueError("delay_ticks must be ≥ 0")
        self.resolution_rad = resolution_rad
        self.noise_rad = noise_rad
        self.delay_ticks = delay_ticks
        self._rng = rng
        self._history: deque[float] = deque(maxlen=delay_ticks + 1)

    def reset(self, angle_rad: float) -> None:
        self._history.clear()
        self._history.extend([angle_rad] * (self.delay_ticks + 1))

    def sample(self, true_angle_rad: float) -> float:
        self._history.append(true_angle_rad)
        value = self._history[0]
        if self.noise_rad > 0.0:
            value += self.noise_rad * float(self._rng.standard_normal())
        q = self.resolution_rad
        if q > 0.0:
            value = q * math.floor(value / q + 0.5)
        return value
