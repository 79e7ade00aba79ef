"""The MPC's command stream leaves only the fin steps a stall skipped *in the current frame
interval* out of the sender's pause: once the next command value has arrived, those skips
are spent, and a later pause longer than ``command_frame_max_s`` is a set-point jump again
(held, no feed-forward rate), as without the stall."""

from __future__ import annotations

import math

from fincontroller.control.eso_mpc import build_eso_mpc
from fincontroller.controller_config import load_controller_config

DEG = math.radians(1.0)


def _feed_forward_rate_after_a_pause(stall: bool) -> float:
    law = build_eso_mpc(load_controller_config())
    assert law._frame_max_steps == 4  # command_frame_max_s 20 ms at Ts = 5 ms
    law.reset(10.0 * DEG, 0.0)
    cmd = 10.0 * DEG
    for _ in range(3):
        law.step(cmd, 10.0 * DEG, 0.0)
    for _ in range(4):  # a stream: +0.1° every second step (10°/s, well within the pump)
        cmd += 0.1 * DEG
        law.step(cmd, 10.0 * DEG, 0.0)
        law.step(cmd, 10.0 * DEG, 0.0)
    cmd += 0.1 * DEG
    law.step(cmd, 10.0 * DEG, 0.0)
    if stall:
        law.skip(cmd)  # the harness stalled over one fin-step deadline
    else:
        law.step(cmd, 10.0 * DEG, 0.0)
    cmd += 0.1 * DEG
    law.step(cmd, 10.0 * DEG, 0.0)  # the next frame: the stall's skip is accounted for
    assert law._cmd_rate != 0.0
    for _ in range(4):  # then the sender pauses: 5 steps between changes, beyond 4
        law.step(cmd, 10.0 * DEG, 0.0)
    cmd += 0.1 * DEG
    law.step(cmd, 10.0 * DEG, 0.0)
    return law._cmd_rate  # the feed-forward rate the planner took for the new value


def test_a_pause_after_the_frame_following_a_stall_is_a_set_point_jump() -> None:
    assert _feed_forward_rate_after_a_pause(stall=False) == 0.0
    assert _feed_forward_rate_after_a_pause(stall=True) == 0.0


def test_a_final_approach_spends_the_skips_of_a_stall_before_it() -> None:
    """A stall, then a jump towards 0° that the final approach holds back and creeps onto:
    the stream restarts after the approach, so a pause of five steps after it is a jump
    again (the stall's skips do not shorten it)."""
    law = build_eso_mpc(load_controller_config())
    assert law.approach is not None and law._frame_max_steps == 4
    law.reset(10.0 * DEG, 0.0)
    for _ in range(5):
        law.step(10.0 * DEG, 10.0 * DEG, 0.0)
    law.skip(10.0 * DEG)
    law.skip(10.0 * DEG)
    law.step(0.0, 10.0 * DEG, 0.0)  # a jump towards 0°: held back
    assert law.approach.active
    for _ in range(2000):
        if not law.approach.active:
            break
        law.step(0.0, 0.0, 0.0)
    assert not law.approach.active
    for _ in range(4):
        law.step(0.0, 0.0, 0.0)
    law.step(0.1 * DEG, 0.0, 0.0)  # five steps after the approach's end
    assert law._cmd_rate == 0.0
