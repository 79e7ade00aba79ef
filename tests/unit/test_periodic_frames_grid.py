"""The periodic frames (ControllerStatus, ControllerDiagnostics, ControllerHeartbeat) are
due at their DBC cycles counted in base deadlines: after a stall, the one that fell due in it
goes out on the first tick after it, and the next ones are back on the grid of base deadlines
(multiples of the cycle), not a whole cycle after the late one."""

from __future__ import annotations

import pytest

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
    from tests.unit.test_loop import stall_in_the_sleep
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]
    from test_loop import stall_in_the_sleep  # type: ignore[no-redef]


@pytest.mark.parametrize(
    ("frame", "cycle"),
    [("ControllerHeartbeat", 100), ("ControllerStatus", 10), ("ControllerDiagnostics", 100)],
)
def test_after_a_stall_the_frames_are_back_on_the_base_deadline_grid(frame: str, cycle: int):
    r = Rig(["supervision.overrun_trip_streak=1000", "supervision.sensor_timeout_cycles=500"])
    r.to_local()
    r.tick(50)
    sent: list[int] = []  # base deadline (ticks run + missed) of each frame sent

    def tick() -> None:
        r.tick()
        while (msg := r.node.recv(timeout=0)) is not None:
            name, _ = r.node_codec.decode(msg)
            if name == frame:
                sent.append(r.loop.ticks + r.loop.missed_ticks)

    while not sent:
        tick()
    stall_in_the_sleep(r, 155)  # ends off every grid
    for _ in range(2 * cycle + 160):
        tick()
    late = [t for t in sent if t % cycle]
    assert len(late) == 1, sent  # the one due in the stall, sent on the tick after it
    after = sent[sent.index(late[0]) + 1 :]
    assert after and all(t % cycle == 0 for t in after), sent
    r.close()
