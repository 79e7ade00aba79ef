"""Controller configuration as frozen dataclasses (degrees at this edge, SI accessors).

The YAML file ``controller.yaml`` beside this module holds the defaults; loading and
overrides live in :mod:`fincontroller.controller_config` (the core does no I/O).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fincontroller.settings import ConfigError, bounded

DEG = math.pi / 180.0


@dataclass(frozen=True)
class SwashPdConfig:
    """Eq. 39 gains (SI): valve current per rad of swashplate error."""

    kp_a_per_rad: float = bounded(min=0.0, max=10.0, min_exclusive=True, doc="0: no loop")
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
class ModelConfig:
    """The controller's own nominal fin-loop model (eq. 17–19); never the plant's truth file."""

    pump_displacement_ml_rev: float = bounded(130.0, min=1.0, max=5000.0)
    pump_speed_rpm: float = bounded(1460.0, min=10.0, max=10000.0)
    swash_full_deg: float = bounded(30.0, min=1.0, max=45.0, doc="swashplate of full displacement")
    area_m2: float = bounded(9.606e-3, min=1e-5, max=1.0, doc="A_e of the force couple")
    rocker_radius_m: float = bounded(0.3005, min=0.01, max=5.0)
    bulk_modulus_pa: float = bounded(7.0e8, min=1e7, max=1e10)
    line_volume_m3: float = bounded(3.5e-3, min=1e-6, max=1.0)
    inertia_kg_m2: float = bounded(1000.0, min=1.0, max=1e7)
    leakage_m3_s_pa: float = bounded(1.1e-11, min=0.0, max=1e-8)
    viscous_n_m_s_rad: float = bounded(0.0, min=0.0, max=1e9)
    discretisation: str = bounded("euler", choices=("euler", "zoh"))
    kinematic_compensation: bool = True
    swash_time_constant_s: float = bounded(0.0, min=0.0, max=0.5, doc="swashplate loop lag")

    @property
    def pump_flow_max_m3_s(self) -> float:
        return self.pump_displacement_ml_rev * 1e-6 * self.pump_speed_rpm / 60.0


@dataclass(frozen=True)
class TdConfig:
    """Command planner (eq. 21–22): acceleration bound r0 and the planned-rate clamp."""

    r0_deg_s2: float = bounded(800.0, min=1.0, max=1e5)
    h0_ts: float = bounded(
        1.0,
        min=1.0,
        max=50.0,
        doc="fhan filter step h0 in units of Ts (below 1 the planner rings; at ½ it never settles)",
    )
    rate_fraction: float = bounded(0.95, min=0.05, max=1.5, doc="of the no-load pump rate")
    kinematic_rate_limit: bool = True
    command_feedforward: bool = True
    command_frame_max_s: float = bounded(
        0.02,
        min=0.0,
        max=1.0,
        doc="longest command frame period treated as a moving command (CCU: 10 ms)",
    )
    approach_hold_back_deg: float = bounded(
        0.0, min=0.0, max=5.0, doc="final approach towards 0°: hold-back (0 = off)"
    )
    approach_rate_deg_s: float = bounded(
        3.0, min=0.1, max=100.0, min_exclusive=True, doc="creep rate onto the target"
    )
    approach_start_deg: float = bounded(
        0.5, min=0.0, max=5.0, doc="creep starts with the plan this near the held-back point"
    )
    approach_min_jump_deg: float = bounded(
        1.0, min=0.0, max=90.0, doc="smallest set-point jump that engages the approach"
    )


@dataclass(frozen=True)
class EsoConfig:
    """Nonlinear ESO (eq. 30–32): θ, k_o1…k_o4 (M_K Hurwitz), γ and λ of fal."""

    theta: float = bounded(40.0, min=1e-3, max=1e4, min_exclusive=True)
    k: tuple[float, ...] = (4.0, 6.0, 4.0, 1.0)
    gamma: float = bounded(0.95, min=0.75, max=1.0, min_exclusive=True)
    lam: float = bounded(1.0, min=1e-9, max=1e9, min_exclusive=True)
    input: str = bounded("setpoint", choices=("setpoint", "measured"))
    discretisation: str = bounded("euler", choices=("euler", "zoh"))
    rate: str = bounded(
        "fin_loop", choices=("fin_loop", "base_tick"), doc="ESO sampled every Ts or every tick"
    )


@dataclass(frozen=True)
class QpConfig:
    """QP backend and its hardening (design notes §7)."""

    backend: str = bounded("proxqp", choices=("proxqp", "daqp"))
    eps_abs: float = bounded(1e-9, min=1e-14, max=1e-3)
    eps_duality_gap: float = bounded(1e-9, min=1e-14, max=1e-3)
    max_iter: int = bounded(200, min=1, max=100000)
    max_iter_in: int = bounded(200, min=1, max=100000)
    mu_in: float = bounded(1e-2, min=1e-9, max=1.0)
    refinement_steps: int = bounded(2, min=0, max=100, doc="ProxQP iterative refinement")
    feasibility_tol: float = bounded(1e-7, min=0.0, max=1e-2)


@dataclass(frozen=True)
class MpcConfig:
    """ESO-based MPC (eq. 23–38): horizon, weights, swashplate increment limit, TD, ESO, QP."""

    horizon: int = bounded(20, min=1, max=200)
    q_angle: float = bounded(
        1.0e4, min=0.0, min_exclusive=True, doc="Q on α_f − α*_fr [1/rad²] (0: no stabilising S)"
    )
    q_rate: float = bounded(1.0e2, min=0.0, doc="Q on ω_f − ω*_fr [s²/rad²]")
    r: float = bounded(1000.0, min=0.0, min_exclusive=True, doc="R on ū [1/rad²]")
    p: float = bounded(1000.0, min=0.0, min_exclusive=True, doc="P on Φ·v̄ [1/rad²]")
    swash_rate_deg_s: float = bounded(750.0, min=1.0, max=1e5, doc="increment limit / Ts")
    td: TdConfig = field(default_factory=lambda: TdConfig())
    eso: EsoConfig = field(default_factory=lambda: EsoConfig())
    solver: QpConfig = field(default_factory=lambda: QpConfig())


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
    mpc: MpcConfig | None = None
    model: ModelConfig = field(default_factory=lambda: ModelConfig())

    def __post_init__(self) -> None:
        if self.swash_limit_deg > self.model.swash_full_deg:
            # the model's flow gain is linear in the swashplate angle: beyond full
            # displacement the MPC would plan on flow the pump cannot give
            raise ConfigError(
                f"swash_limit_deg: {self.swash_limit_deg:g} must not exceed "
                f"model.swash_full_deg ({self.model.swash_full_deg:g}), the swashplate "
                "angle of full pump displacement"
            )
        for name, preset in self.pid_presets.items():
            if name == "mpc":  # the controller name of the ESO-based MPC: it would be shadowed
                raise ConfigError("pid_presets.mpc: 'mpc' names the MPC controller; choose another")
            if preset.kp == preset.ki == preset.kd == 0.0:
                raise ConfigError(f"pid_presets.{name}: kp, ki and kd are all 0 (no control)")
        ratio = self.fin_loop_period_s / self.base_tick_s
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"base_tick_s: {self.base_tick_s} s does not divide fin_loop_period_s "
                f"{self.fin_loop_period_s} s into a whole number of ticks (ratio {ratio:.6g})"
            )

    @property
    def swash_limit_rad(self) -> float:
        return self.swash_limit_deg * DEG

    @property
    def fin_limit_rad(self) -> float:
        return self.fin_limit_deg * DEG
