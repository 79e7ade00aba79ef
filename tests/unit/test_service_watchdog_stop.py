"""The supervising thread feeds WATCHDOG=1 at every healthy check until the loop is
stopping, and never once it is (valve neutral, final frames: the shutdown's work).

The check right after the loop's shutdown began still finds the tick counter advanced
since the check before (the loop's last ticks ran in between): healthy by the counter,
but the loop is stopping, so no WATCHDOG=1 goes out then or at any later check.
"""

from __future__ import annotations

import threading
from types import SimpleNamespace

import structlog

from fincontroller.runtime.modes import Mode
from fincontroller.runtime.service import Service
from fincontroller.service_config import service_config_from

FEEDS_BEFORE_STOP = 3
CHECKS_WHILE_STOPPING = 3


class _Loop:
    """A loop that ticks between any two looks at its counter until it is stopping."""

    def __init__(self) -> None:
        self._ticks = 0
        self.stopping = False
        self.overruns_in_row = 0
        self.modes = SimpleNamespace(mode=Mode.STANDBY)
        self.looks_while_stopping = 0
        self.wound_down = threading.Event()  # the supervisor checked it while stopping

    @property
    def ticks(self) -> int:
        if self.stopping:
            self.looks_while_stopping += 1
            if self.looks_while_stopping >= CHECKS_WHILE_STOPPING:
                self.wound_down.set()
        else:
            self._ticks += 1
        return self._ticks

    def shut_down(self) -> None:
        """The last ticks after a check, then the shutdown (as ControlLoop.run's end)."""
        self._ticks += 2
        self.stopping = True

    def status(self) -> dict:
        return {
            "mode": "STANDBY",
            "authority": "REMOTE",
            "fin_angle_deg": 0.0,
            "faults": [],
            "loop": {"lateness_p99_us": 1.0, "overruns": 0},
        }


def test_no_watchdog_is_fed_once_the_loop_is_stopping() -> None:
    """WATCHDOG=1 at each of the healthy checks before the loop's shutdown, none at the
    check right after it (ticks advanced, but stopping) nor at any later one."""
    tree = {"can": {"interface": "virtual", "channel": "unused"}}
    tree["service"] = {"socket": "/tmp/unused.sock"}
    cfg = service_config_from(tree)  # nothing is opened: the supervision alone runs
    assert cfg.service.watchdog
    loop = _Loop()
    fed: list[bool] = []  # loop.stopping at each WATCHDOG=1

    def watchdog() -> bool:
        fed.append(loop.stopping)
        if len(fed) == FEEDS_BEFORE_STOP:
            loop.shut_down()  # on the supervising thread: the next check sees it for sure
        return True

    notifier = SimpleNamespace(
        watchdog_interval_s=0.001,  # shorter than the supervisor's 20 ms wait: every turn
        ready=lambda _s="": True,
        status=lambda _s: True,
        watchdog=watchdog,
    )
    svc = Service(cfg, None, structlog.get_logger("test"))

    def rt_thread() -> None:  # as Service._rt_main: the loop's thread ends, stop is set
        loop.wound_down.wait(5.0)
        svc.stop.set()

    rt = threading.Thread(target=rt_thread)
    rt.start()
    assert svc._supervise(rt, loop, notifier) == 0
    assert loop.wound_down.is_set()  # checks were made while the loop was stopping
    # one WATCHDOG=1 at each healthy check before the shutdown, none at or after it
    assert fed == [False] * FEEDS_BEFORE_STOP
