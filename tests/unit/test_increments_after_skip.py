"""After ``skip()`` the MPC's next step takes its increments over one period: the
disturbance increment d̂ (eq. 20's Δd) and the swashplate state's increment (the lagged
model's Δα_s) are measured from the skipped deadline, not from the last step before the
stall (which would add the stall's whole change to one period's)."""

from __future__ import annotations

import math

import pytest

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.controller_config import load_controller_config

DEG = math.radians(1.0)


def test_the_step_after_a_skip_takes_its_increments_from_the_skipped_deadline(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    law = build_eso_mpc(load_controller_config())
    assert law.lagged and law.observer_substeps == 5  # the packaged configuration
    seen: list[tuple[float, float]] = []
    mpc_type = type(law.mpc)
    real = mpc_type.update_stacked

    def spy(self, z, u_prev, dhat, scale=1.0):
        seen.append((float(z[3]), float(dhat)))  # Δα_s (lagged model), d̂
        return real(self, z, u_prev, dhat, scale)

    monkeypatch.setattr(mpc_type, "update_stacked", spy)
    law.reset(0.0, 0.0)
    fin = 0.0
    for k in range(20):  # a move under way, the swashplate out
        law.step(20.0 * DEG, fin, 4.0 * DEG)
        for _ in range(4):
            fin += 0.01 * DEG
            law.observe(fin, (4.0 + 0.1 * k) * DEG)
    swash_known = 5.9 * DEG  # the last swashplate sample before the stall
    law.observe(fin, swash_known)
    law.skip(20.0 * DEG)  # one fin-step deadline missed
    d_at_deadline = law.eso.d
    cos_at_deadline = math.cos(fin)  # the last sample's (kinematic input transformation)
    swash_now = 8.0 * DEG
    fin += 0.05 * DEG
    law.step(20.0 * DEG, fin, swash_now)
    d_swash, dhat = seen[-1]
    assert dhat == pytest.approx(law.eso.d - d_at_deadline, rel=1e-9, abs=1e-15)
    expected = swash_now / math.cos(fin) - swash_known / cos_at_deadline
    assert d_swash == pytest.approx(expected, rel=1e-9, abs=1e-15)
