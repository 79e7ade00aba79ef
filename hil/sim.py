"""Offline lock-step simulation: a FinServo against the nonlinear plant, deterministically.

Per base tick (1 ms): sample both sensors (resolution, seeded noise, delay), call
``FinServo.tick`` — which runs the fin-angle law every 5th tick and the swashplate PD every
tick — and integrate the plant for one tick at its fine fixed step with the returned valve
current held (zero-order hold, as a DAC would).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fincontroller.control.config import ControllerConfig
from fincontroller.control.fin import FinServo
from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from fincontroller.settings import parse_override
from hil import metrics
from hil.bound import bound_settling_time_s
from hil.params import PlantParams, check_tick, load_plant_params
from hil.plant import FinEhssPlant
from hil.scenarios import DEG, Scenario, get_scenario
from hil.sensors import AngleSensor

METRIC_KEYS = (
    "scenario",
    "controller",
    "settling_time_s",
    "settling_time_5pct_s",
    "overshoot_pct",
    "peak_deg",
    "steady_state_error_deg",
    "amplitude_deg",
    "phase_lag_deg",
    "max_abs_angle_deg",
    "max_abs_swash_deg",
    "max_pressure_mpa",
    "limit_contact_s",
    "iae_deg_s",
    "bound_settling_time_s",
    "wall_s",
)
TRACE_KEYS = (
    "t_s",
    "command_rad",
    "reference_rad",
    "fin_rad",
    "fin_meas_rad",
    "swash_rad",
    "swash_meas_rad",
    "swash_setpoint_rad",
    "valve_a",
    "p_a_pa",
    "p_b_pa",
)


@dataclass
class SimResult:
    """Metrics (the ``--json`` object) and traces at the base tick (SI)."""

    metrics: dict[str, Any]
    trace: dict[str, np.ndarray]
    scenario: Scenario
    plant: FinEhssPlant


def run_plant_overrides(plant_overrides: Iterable[str], noise_deg: float | None) -> list[str]:
    """A run's plant overrides: ``plant_overrides`` and, if given, the noise of both sensors."""
    overrides = list(plant_overrides)
    if noise_deg is not None:
        overrides += [f"sensors.fin_noise_deg={noise_deg}", f"sensors.swash_noise_deg={noise_deg}"]
    return overrides


def simulate(
    scenario: str | Scenario,
    controller: str,
    *,
    plant_overrides: Iterable[str] = (),
    controller_overrides: Iterable[str] = (),
    noise_deg: float | None = None,
    seed: int = 0,
    controller_config: ControllerConfig | None = None,
    plant_params: PlantParams | None = None,
    servo: FinServo | None = None,
) -> SimResult:
    """Run ``scenario`` with ``controller`` (``pid1``, ``pid2``, ``mpc``…) and measure it."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    overrides = run_plant_overrides(plant_overrides, noise_deg)
    if plant_params is not None and overrides:
        raise ValueError("give plant_params or plant_overrides/noise_deg, not both")
    cfg = controller_config or load_controller_config(overrides=controller_overrides)
    # The plant is advanced and sampled at the controller's base tick: check it fits.
    base_dt = servo.base_ts_s if servo is not None else cfg.base_tick_s
    if plant_params is None:
        params = load_plant_params(overrides, tick_s=base_dt)
    else:
        params = plant_params
        check_tick(params, base_dt)
    # The scenario's ship speed unless the plant overrides set one (compare parsed keys:
    # the key of " ship.speed_kn=0" is "ship.speed_kn").
    if any(parse_override(o)[0] == "ship.speed_kn" for o in overrides):
        speed_kn = params.ship.speed_kn
    else:
        speed_kn = sc.speed_kn
    servo = servo or build_fin_servo(controller, cfg)
    base_dt = servo.base_ts_s

    n = round(sc.duration_s / base_dt)
    t = np.arange(n) * base_dt
    command = sc.command_rad(t, seed)

    plant = FinEhssPlant(params, speed_kn=speed_kn)
    plant.reset(sc.initial_deg * DEG, 0.0)
    rng = np.random.default_rng(seed)
    rng_fin, rng_swash = rng.spawn(2)
    s = params.sensors
    fin_sensor = AngleSensor(
        s.fin_resolution_deg * DEG,
        s.fin_noise_deg * DEG,
        round(s.fin_delay_s / base_dt),
        rng_fin,
    )
    swash_sensor = AngleSensor(
        s.swash_resolution_deg * DEG,
        s.swash_noise_deg * DEG,
        round(s.swash_delay_s / base_dt),
        rng_swash,
    )
    fin_sensor.reset(plant.fin_angle_rad)
    swash_sensor.reset(plant.swash_angle_rad)
    servo.reset(fin_sensor.sample(plant.fin_angle_rad), swash_sensor.sample(0.0))

    tr = {k: np.empty(n) for k in TRACE_KEYS}
    tr["t_s"][:] = t
    tr["command_rad"][:] = command
    ref, fin, fin_m = tr["reference_rad"], tr["fin_rad"], tr["fin_meas_rad"]
    sw, sw_m, sw_sp, valve = (
        tr["swash_rad"],
        tr["swash_meas_rad"],
        tr["swash_setpoint_rad"],
        tr["valve_a"],
    )
    p_a, p_b = tr["p_a_pa"], tr["p_b_pa"]
    telemetry = servo.telemetry
    state = plant.state
    advance, tick = plant.advance, servo.tick
    wall0 = time.perf_counter()
    for k in range(n):
        fm = fin_sensor.sample(state.fin_rad)
        sm = swash_sensor.sample(plant.swash_angle_rad)
        i = tick(float(command[k]), fm, sm)
        # Record what the controller saw and decided at this tick, then the plant moves.
        fin[k] = state.fin_rad
        sw[k] = plant.swash_angle_rad
        fin_m[k], sw_m[k], valve[k] = fm, sm, i
        sw_sp[k] = servo.swash_setpoint_rad
        ref[k] = telemetry.planned_reference_rad
        p_a[k], p_b[k] = state.p_a_pa, state.p_b_pa
        advance(i, base_dt)
        state = plant.state
    wall = time.perf_counter() - wall0

    m = scenario_metrics(sc, tr, params, plant_extremes(plant))
    m["controller"] = controller
    m["wall_s"] = round(wall, 3)
    return SimResult(metrics={k: m.get(k) for k in METRIC_KEYS}, trace=tr, scenario=sc, plant=plant)


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def plant_extremes(plant: FinEhssPlant) -> dict[str, float]:
    """The extremes the plant recorded at its integration step (finer than any trace)."""
    return {
        "max_abs_fin_rad": plant.max_abs_fin_rad,
        "max_abs_swash_rad": plant.max_abs_swash_rad,
        "max_pressure_pa": plant.max_pressure_pa,
        "stop_contact_s": plant.stop_contact_s,
    }


def scenario_metrics(
    sc: Scenario, tr: dict[str, np.ndarray], params: PlantParams, extremes: dict[str, float]
) -> dict[str, Any]:
    """The metrics of the ``--json`` object for one run (null where they do not apply).

    ``tr`` needs ``t_s`` (scenario time), ``fin_rad`` and ``command_rad``; ``extremes`` the
    keys of :func:`plant_extremes`.
    """
    t = tr["t_s"]
    y = np.degrees(tr["fin_rad"])
    cmd = np.degrees(tr["command_rad"])
    out: dict[str, Any] = {"scenario": sc.name}
    out["max_abs_angle_deg"] = _r(math.degrees(extremes["max_abs_fin_rad"]), 3)
    out["max_abs_swash_deg"] = _r(math.degrees(extremes["max_abs_swash_rad"]), 3)
    out["max_pressure_mpa"] = _r(extremes["max_pressure_pa"] / 1e6, 3)
    out["limit_contact_s"] = _r(extremes["stop_contact_s"], 4)
    out["iae_deg_s"] = _r(metrics.iae(t, cmd, y), 4)

    if sc.kind in ("step", "flapping"):
        rows = []
        for i, st in enumerate(sc.steps):
            t_end = sc.steps[i + 1].t_s if i + 1 < len(sc.steps) else t[-1] + 1.0
            w = (t >= st.t_s) & (t < t_end)
            tw, yw = t[w], y[w]
            delta = st.to_deg - st.from_deg
            rows.append(
                {
                    "settle": metrics.settling_time(tw, yw, st.t_s, st.to_deg, delta, 0.02),
                    "settle5": metrics.settling_time(tw, yw, st.t_s, st.to_deg, delta, 0.05),
                    "over": metrics.overshoot_pct(yw, st.from_deg, st.to_deg),
                    "peak": metrics.peak(yw, st.from_deg, st.to_deg),
                    "sse": metrics.steady_state_error(tw, yw, st.to_deg, 0.2),
                    "bound": bound_settling_time_s(params, st.from_deg, st.to_deg),
                }
            )

        def worst(key: str) -> float | None:
            vals = [r[key] for r in rows]
            return None if any(v is None for v in vals) else max(vals)

        out["settling_time_s"] = _r(worst("settle"))
        out["settling_time_5pct_s"] = _r(worst("settle5"))
        out["overshoot_pct"] = _r(worst("over"), 3)
        out["steady_state_error_deg"] = _r(worst("sse"))
        out["bound_settling_time_s"] = _r(max(r["bound"] for r in rows))
        peaks = [r["peak"] for r in rows]
        out["peak_deg"] = _r(max(peaks, key=abs), 3)
    elif sc.kind == "sine":
        periods = int(sc.duration_s // sc.period_s)
        t0 = (periods - 1) * sc.period_s
        w = (t >= t0) & (t < t0 + sc.period_s)
        amp, _, _ = metrics.sine_fit(t[w], y[w], sc.period_s)
        out["amplitude_deg"] = _r(amp)
        out["phase_lag_deg"] = _r(metrics.phase_lag_deg(t[w], cmd[w], y[w], sc.period_s))
        out["peak_deg"] = _r(float(np.max(np.abs(y[w]))), 3)
    return out
