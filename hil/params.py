"""Plant parameters: one YAML file of {value, unit, source, min, max} records.

``load_plant_params(overrides=["fluid.bulk_modulus_pa=5e8"])`` returns a
:class:`PlantParams` with one attribute per group (``params.fluid.bulk_modulus_pa``).
Unknown keys, values outside a parameter's physical range, an integration step that does
not divide the base tick into whole steps and sensor delays that are not whole base ticks
are refused with a :class:`~fincontroller.settings.ConfigError` naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from fincontroller.settings import ConfigError, apply_overrides, load_yaml

DEFAULT_PLANT_FILE = Path(__file__).with_name("plant.yaml")
RECORD_KEYS = {"value", "unit", "source", "min", "max"}
KN = 1852.0 / 3600.0  # m/s per knot
#: The base tick [s] the plant is advanced and its sensors are sampled in: the plant node's
#: fixed tick and the controller's default ``base_tick_s`` (the offline simulation passes the
#: controller's own tick).
TICK_S = 0.001
#: Sensor delays, counted in whole base ticks (hil/sensors.py ``AngleSensor.delay_ticks``).
DELAY_KEYS = ("sensors.fin_delay_s", "sensors.swash_delay_s")


@dataclass(frozen=True)
class PlantParams:
    """Validated plant parameters (grouped) plus the derived quantities the model uses."""

    groups: dict[str, SimpleNamespace]
    records: dict[str, dict[str, Any]]

    def __getattr__(self, name: str) -> SimpleNamespace:
        try:
            return self.__dict__["groups"][name]
        except KeyError:
            raise AttributeError(name) from None

    def value(self, key: str) -> float:
        """The value of dotted ``key`` (e.g. ``"pump.speed_rpm"``)."""
        try:
            return self.records[key]["value"]
        except KeyError:
            raise ConfigError(f"{key}: unknown plant parameter") from None

    # --- derived quantities (SI) -------------------------------------------------------
    @property
    def max_swash_rad(self) -> float:
        return math.radians(self.pump.max_swash_deg)

    @property
    def pump_max_flow_m3_s(self) -> float:
        """Q_max = n_p d_p at full swash (eq. 9)."""
        return self.pump.displacement_m3_per_rev * self.pump.speed_rpm / 60.0

    @property
    def cylinder_area_m2(self) -> float:
        """Equivalent area of the force couple: cap + annulus (design.md §4)."""
        c = self.cylinder
        cap = math.pi / 4.0 * c.piston_diameter_m**2
        rod = math.pi / 4.0 * c.rod_diameter_m**2
        return cap + (cap - rod)

    @property
    def ship_speed_m_s(self) -> float:
        return self.ship.speed_kn * KN

    @property
    def swash_stroke_time_s(self) -> float:
        """No-load time for a full −max → +max swashplate stroke at rated valve flow."""
        s = self.swashplate
        y_max = s.lever_m * math.tan(self.max_swash_rad)
        return 2.0 * y_max * s.piston_area_m2 / s.valve_rated_flow_m3_s


def load_plant_params(
    overrides: Iterable[str] = (), path: str | Path | None = None, tick_s: float = TICK_S
) -> PlantParams:
    """Read the plant file, apply ``KEY=VALUE`` overrides to the values, validate ranges.

    ``tick_s`` is the base tick the parameters are checked against (:func:`check_tick`).
    """
    tree = load_yaml(path or DEFAULT_PLANT_FILE)
    tree = apply_overrides(tree, overrides, leaf="value")
    groups: dict[str, SimpleNamespace] = {}
    records: dict[str, dict[str, Any]] = {}
    for gname, group in tree.items():
        if not isinstance(group, dict):
            raise ConfigError(f"{gname}: expected a group of parameters")
        values: dict[str, float] = {}
        for pname, rec in group.items():
            key = f"{gname}.{pname}"
            _check_record(key, rec)
            values[pname] = float(rec["value"])
            records[key] = dict(rec, value=float(rec["value"]))
        groups[gname] = SimpleNamespace(**values)
    params = PlantParams(groups=groups, records=records)
    _check_consistency(params)
    check_tick(params, tick_s)
    return params


def _whole_multiple(x: float, unit: float) -> int | None:
    """``x / unit`` if it is a whole number (to 1 ns, as ``FinEhssPlant.advance``), else None."""
    n = round(x / unit)
    return n if abs(n * unit - x) <= 1e-9 else None


def check_tick(params: PlantParams, tick_s: float = TICK_S) -> None:
    """Refuse parameters that cannot run at the base tick ``tick_s`` [s].

    The plant is advanced one tick at a time in whole integration steps, and the sensors
    delay their samples by whole ticks (a fraction would silently be rounded away).
    """
    tick = f"{tick_s * 1e3:g} ms"
    step = params.integration.step_s
    if _whole_multiple(tick_s, step) is None:
        raise ConfigError(
            f"integration.step_s: {step:g} s does not divide the {tick} base tick into whole "
            f"steps ({tick_s:g} s / {step:g} s = {tick_s / step:.4g})"
        )
    for key in DELAY_KEYS:
        delay = params.value(key)
        if _whole_multiple(delay, tick_s) is None:
            raise ConfigError(
                f"{key}: {delay:g} s is not a whole number of {tick} base ticks "
                f"(the sensor delays its samples by whole ticks; {delay / tick_s:.4g} ticks)"
            )


def _check_record(key: str, rec: Any) -> None:
    if not isinstance(rec, dict) or set(rec) != RECORD_KEYS:
        raise ConfigError(f"{key}: a parameter needs exactly the fields {sorted(RECORD_KEYS)}")
    v = rec["value"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key}: expected a finite number, got {v!r}")
    lo, hi = rec["min"], rec["max"]
    if not lo <= v <= hi:
        raise ConfigError(
            f"{key}: {v!r} {rec['unit']} is outside the physical range [{lo:g}, {hi:g}]"
        )


def _check_consistency(p: PlantParams) -> None:
    c = p.cylinder
    if c.rod_diameter_m >= c.piston_diameter_m:
        raise ConfigError("cylinder.rod_diameter_m: must be smaller than the piston diameter")
    if p.friction.mu_static < p.friction.mu_coulomb:
        raise ConfigError("friction.mu_static: must be at least friction.mu_coulomb")
    reach = c.stroke_m / 2.0 / p.rocker.arm_m
    if reach < math.sin(math.radians(p.rocker.stop_deg)) - 1e-3:
        raise ConfigError(
            "rocker.stop_deg: the cylinders' half stroke does not reach the mechanical stop "
            f"(R sin(stop) = {p.rocker.arm_m * math.sin(math.radians(p.rocker.stop_deg)):.4f} m "
            f"> stroke/2 = {c.stroke_m / 2:.4f} m)"
        )
    if p.circuit.charge_pressure_pa >= p.circuit.relief_pressure_pa:
        raise ConfigError("circuit.charge_pressure_pa: must be below the relief pressure")
    _check_integration_step(p)


#: explicit Euler's stability limit on a decay mode (and symplectic Euler's on an
#: oscillator) is step × rate = 2; refused well before it (it oscillates from 1 on)
STEP_RATE_LIMIT = 1.5


def _check_integration_step(p: PlantParams) -> None:
    """Refuse parameters whose fastest modes the explicit integration cannot follow.

    Swashplate stage: the control pressure of eq. 2 decays at 4β(K_sc + C_stc)/V_st, the
    piston mass on the oil column (eq. 2–3) rings at √(4β·A_s²/(V_st·m_s)) and its velocity
    decays at b_sc/m_s. Closed circuit: a line's pressure relaxes through its check valve at
    β·K_chk/V and through the relief at β·K_rel/V (V at the end of the stroke, the smallest).
    Fin at the mechanical stop: it rings at √(k_stop/J), its velocity decays at c_stop/J.
    With step × rate beyond about 2 an update diverges (the swashplate froze with K_sc =
    1e-9; b_sc/m_s 3.3 per step drove the swashplate at 32 m/s) or chatters (a 0.2 l line:
    p_A between 1.47 and 1.78 MPa instead of 1.50), or the stop creates energy (c_stop/J 3.3
    per step: a 1 rad/s impact rebounded at 2.3 rad/s). At the defaults the largest is the
    check valve, 0.93 per step.
    """
    s, dt, beta = p.swashplate, p.integration.step_s, p.fluid.bulk_modulus_pa
    k_st = 4.0 * beta / s.total_volume_m3
    c = p.circuit
    y_end = p.rocker.arm_m * math.sin(math.radians(p.rocker.stop_deg))
    v_line = c.line_volume_m3 + max(0.0, p.cylinder_area_m2 * (p.cylinder.stroke_m / 2.0 - y_end))
    j = p.fin.inertia_kg_m2
    for group, what, rate in (
        ("swashplate", "the control-pressure decay 4β(K_sc + C_stc)/V_st",
         k_st * (s.valve_pressure_coefficient + s.leakage)),
        ("swashplate", "the piston's oil-column frequency √(4β·A_s²/(V_st·m_s))",
         math.sqrt(k_st * s.piston_area_m2**2 / s.mass_kg)),
        ("swashplate", "the piston's velocity decay b_sc/m_s",
         s.viscous_damping_ns_per_m / s.mass_kg),
        ("circuit", "a line's check-valve relaxation β·K_chk/V_line",
         beta * c.check_valve_conductance / v_line),
        ("circuit", "a line's relief relaxation β·K_rel/V_line",
         beta * c.relief_conductance / v_line),
        ("rocker", "the fin's frequency on the stop √(k_stop/J)",
         math.sqrt(p.rocker.stop_stiffness_nm_per_rad / j)),
        ("rocker", "the fin's velocity decay on the stop c_stop/J",
         p.rocker.stop_damping_nms_per_rad / j),
    ):  # fmt: skip
        if dt * rate > STEP_RATE_LIMIT:
            raise ConfigError(
                f"{group}: {what} is {rate:.4g} 1/s, too fast for integration.step_s "
                f"{dt:g} s (step × rate {dt * rate:.3g} > {STEP_RATE_LIMIT}); use a step of at "
                f"most {STEP_RATE_LIMIT / rate:.3g} s, or other parameters"
            )
