"""A law reset after a stall starts afresh: the stall's skipped periods (``skip()``) leave
nothing behind that the first steps after the reset would act on."""

from __future__ import annotations

import math

import pytest

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.control.pid import FinPid, PidGains
from fincontroller.controller_config import load_controller_config


def _pid() -> FinPid:
    gains = PidGains(0.5, 3.0, 0.2, 0.4, 1.0, error_unit_rad=1.0, output_unit_rad=1.0)
    return FinPid("t", gains, ts_s=0.01, swash_limit_rad=10.0)


def test_a_pid_reset_after_skipped_periods_steps_over_one_period() -> None:
    """``skip()`` three times, then ``reset()``: the next step spans one period (eq. 42's
    numbers), as a fresh law's does, not the four periods counted before the reset."""
    stalled, fresh = _pid(), _pid()
    for c in (stalled, fresh):
        c.reset(0.0, 0.0)
    stalled.step(0.1, 0.0, 0.0)
    for _ in range(3):
        stalled.skip(0.1)
    stalled.reset(0.0, 0.0)
    for fin in (0.3, 0.1, -0.05):
        assert stalled.step(0.1, fin, 0.0) == pytest.approx(fresh.step(0.1, fin, 0.0), rel=1e-12)
    assert stalled.integral_rad_s == pytest.approx(fresh.integral_rad_s, rel=1e-12)


def test_an_mpc_reset_forgets_the_last_command_for_a_stall_before_its_first_step() -> None:
    """A stall right after ``reset()`` (before any step): ``skip()`` plans with the command
    it is given, as a fresh law does, not with the command the law stepped on before the
    reset (it belongs to a run that ended)."""
    cfg = load_controller_config()
    used, fresh = build_eso_mpc(cfg), build_eso_mpc(cfg)
    used.reset(0.0, 0.0)
    for _ in range(40):
        used.step(math.radians(-30.0), 0.0, 0.0)
    for law in (used, fresh):
        law.reset(0.0, 0.0)
        for _ in range(4):
            law.skip(math.radians(20.0))
    assert used.td.alpha == pytest.approx(fresh.td.alpha, abs=1e-12)
    assert used.td.omega == pytest.approx(fresh.td.omega, abs=1e-12)
    assert fresh.td.alpha > 0.0  # planned towards +20°, not towards the old −30°
