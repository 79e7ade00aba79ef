"""Controller configuration as frozen dataclasses (degrees at this edge, SI accessors).

The YAML file ``controller.yaml`` beside this module holds the defaults; loading and
overrides live in :mod:`fincontroller.controller_config` (the core does no I/O).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from fincontroller.settings import bounded

DEG = math.pi / 180.0


@dataclass(frozen=True)
class SwashPdConfig:
    """Eq. 39 gains (SI): valve current per rad of swashplate error."""

    kp_a_per_rad: float = bounded(min=0.0, max=10.0)
    kd_a_s_per_rad: float = bounded(min=0.0, max=1.0)
    beta: float = bounded(min=0.0, max=0.99)
    current_limit_a: float = bounded(min=1e-4, max=1.0)


@dataclass(frozen=True)
class PidPreset:
    """Eq. 42 gains in the paper's numbers (units given by :class:`PidReading`)."""

    kp: float = bounded(min=0.0, max=100.0)
    ki: float = bounded(min=0.0, max=100.0)
    kd: float = bounded(min=0.0, max=10.0)
    integral_limit: float = bounded(min=0.0, max=1000.0, doc="i_l in error-units·s")
    beta: float = bounded(0.9, min=0.0, max=0.99)


@dataclass(frozen=True)
class PidReading:
    """How the paper's unit-less PID gains are read: e in error units, u in output units."""

    error_unit_deg: float = bounded(1.0, min=1e-6, max=360.0, min_exclusive=True)
    output_unit_swash_deg: float = bounded(3.0, min=1e-6, max=90.0, min_exclusive=True)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the fin servo needs; the MPC issue adds its own sections."""

    fin_loop_period_s: float = bounded(0.005, min=1e-4, max=0.1)
    base_tick_s: float = bounded(0.001, min=1e-4, max=0.01)
    swash_limit_deg: float = bounded(30.0, min=1.0, max=45.0)
    fin_limit_deg: float = bounded(43.0, min=1.0, max=45.0)
    swash_pd: SwashPdConfig = field(default_factory=lambda: SwashPdConfig(0.08, 0.0004, 0.5, 0.010))
    pid_reading: PidReading = field(default_factory=PidReading)
    pid_presets: dict[str, PidPreset] = field(default_factory=dict)
    mpc: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)

    @property
    def swash_limit_rad(self) -> float:
        return self.swash_limit_deg * DEG

    @property
    def fin_limit_rad(self) -> float:
        return self.fin_limit_deg * DEG
