"""``python -m hil.jitter``: a stall is one late tick and counted missed deadlines."""

from __future__ import annotations

from hil.jitter import measure


class FakeClock:
    """Time advances only in sleep(); one sleep overruns by ``stall_s`` once."""

    def __init__(self, stall_at: int, stall_s: float) -> None:
        self.t = 0.0
        self.sleeps = 0
        self.stall_at = stall_at
        self.stall_s = stall_s

    def now(self) -> float:
        return self.t

    def sleep(self, d: float) -> None:
        self.t += d
        self.sleeps += 1
        if self.sleeps == self.stall_at:
            self.t += self.stall_s


def test_a_50_ms_stall_is_one_late_tick_and_counted_missed_deadlines() -> None:
    """Before: every one of the ~50 catch-up ticks after the stall counted as late (one 50 ms
    stall in 2 s gave p99 30.2 ms); the daemon's loop skips them and so does the tool now."""
    c = FakeClock(stall_at=500, stall_s=0.0505)
    out = measure(2.0, clock=c.now, sleep=c.sleep)
    assert out["missed_deadlines"] == 50
    assert out["ticks"] == 2000 - 50
    assert out["max"] > 50.0  # the stalled tick itself
    assert out["p99"] < 1e-6 and out["late_over_1ms_pct"] == round(100.0 / 1950, 3)


def test_no_stall_no_missed_deadline() -> None:
    c = FakeClock(stall_at=-1, stall_s=0.0)
    out = measure(0.5, clock=c.now, sleep=c.sleep)
    assert out["missed_deadlines"] == 0 and out["ticks"] == 500
    assert out["max"] < 1e-6
