"""Build a :class:`FinServo` by controller name from a :class:`ControllerConfig`."""

from __future__ import annotations

from fincontroller.control.config import DEG, ControllerConfig
from fincontroller.control.fin import FinServo
from fincontroller.control.pid import FinPid, PidGains
from fincontroller.control.swashplate import SwashPdGains, SwashplatePD


def swash_pd_from_config(cfg: ControllerConfig) -> SwashplatePD:
    pd = cfg.swash_pd
    return SwashplatePD(
        SwashPdGains(
            kp_a_per_rad=pd.kp_a_per_rad,
            kd_a_s_per_rad=pd.kd_a_s_per_rad,
            beta=pd.beta,
            ts_s=cfg.base_tick_s,
            current_limit_a=pd.current_limit_a,
        )
    )


def pid_from_config(name: str, cfg: ControllerConfig) -> FinPid:
    p = cfg.pid_presets[name]
    gains = PidGains(
        kp=p.kp,
        ki=p.ki,
        kd=p.kd,
        beta=p.beta,
        integral_limit=p.integral_limit,
        error_unit_rad=cfg.pid_reading.error_unit_deg * DEG,
        output_unit_rad=cfg.pid_reading.output_unit_swash_deg * DEG,
    )
    return FinPid(name, gains, cfg.fin_loop_period_s, cfg.swash_limit_rad)


def available_controllers(cfg: ControllerConfig) -> list[str]:
    """Names accepted by :func:`build_fin_servo`: the PID presets, and ``mpc`` when configured."""
    names = sorted(cfg.pid_presets)
    if cfg.mpc:
        names.append("mpc")
    return names


def build_fin_servo(name: str, cfg: ControllerConfig) -> FinServo:
    """The fin servo for controller ``name`` (e.g. ``pid1``, ``pid2``, ``mpc``)."""
    if name in cfg.pid_presets:
        law = pid_from_config(name, cfg)
    elif name == "mpc" and cfg.mpc:
        from fincontroller.control.eso_mpc import build_eso_mpc

        law = build_eso_mpc(cfg)
    else:
        known = ", ".join(available_controllers(cfg))
        raise ValueError(f"unknown controller {name!r} (available: {known})")
    return FinServo(law, swash_pd_from_config(cfg))
