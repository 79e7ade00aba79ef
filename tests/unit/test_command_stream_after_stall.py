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


def test_a_stall_long_after_a_ramp_ended_leaves_the_plan_on_the_held_command() -> None:
    """A ramp to 10° (20°/s in 10 ms frames), then the command held for 1 s, then a 100 ms
    stall: the planner stays on 10°. The ramp's last rate is kept (unused while the command
    is held); a skip extrapolated with it from the ramp's end, 1 s back, and sent the plan
    away from 10° (found by a review). Only a command still streaming when the stall began
    is extrapolated."""
    law = build_eso_mpc(load_controller_config())
    law.reset(0.0, 0.0)
    cmd = 0.0
    while cmd < 10.0 * DEG - 1e-12:  # +0.2° every second step (every 10 ms): 20°/s
        cmd = min(cmd + 0.2 * DEG, 10.0 * DEG)
        for _ in range(2):
            law.step(cmd, law.td.alpha, 0.0)
    for _ in range(200):  # held for 1 s: the plan settles on it
        law.step(cmd, law.td.alpha, 0.0)
    assert abs(law.td.alpha - cmd) < 1e-6 and abs(law.td.omega) < 1e-6
    for _ in range(20):  # a 100 ms stall
        law.skip(cmd)
    assert abs(law.td.alpha - cmd) < 1e-6 and abs(law.td.omega) < 1e-6


def test_a_skip_right_after_a_reset_is_not_taken_for_a_pause_of_the_sender() -> None:
    """The first command after a reset reaches the planner in a skip: the skip is that
    change, not a pause inside a frame interval. Then 5 steps without a change are a pause
    beyond ``command_frame_max_s`` (4 steps), so the next value is a set-point jump (no
    feed-forward rate), as when the first call is a step. Before, the skip was counted
    as skipped and the pause taken for a frame of a stream."""

    def rate(first_is_skip: bool) -> float:
        law = build_eso_mpc(load_controller_config())
        law.reset(10.0 * DEG, 0.0)
        if first_is_skip:
            law.skip(10.0 * DEG)
        else:
            law.step(10.0 * DEG, 10.0 * DEG, 0.0)
        for _ in range(4):
            law.step(10.0 * DEG, 10.0 * DEG, 0.0)
        law.step(10.5 * DEG, 10.0 * DEG, 0.0)
        return law._cmd_rate

    assert rate(first_is_skip=False) == 0.0
    assert rate(first_is_skip=True) == 0.0
