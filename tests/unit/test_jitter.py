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


def test_the_busy_loop_rests_inside_the_rt_budget_and_counts_only_busy_time() -> None:
    """At SCHED_FIFO a loop busy for whole seconds measured the kernel's RT throttling (a
    ~50 ms gap a second); it now rests 0.2 s of every second and measures only while busy."""
    from hil.jitter import busy_gaps

    t = [0.0]
    rests: list[tuple[float, float]] = []
    reads = [0]

    def clock() -> float:
        reads[0] += 1
        t[0] += 0.0001
        if reads[0] == 20_000:  # one 10 ms gap of the machine while busy
            t[0] += 0.010
        return t[0]

    def sleep(d: float) -> None:
        rests.append((t[0], d))
        t[0] += d

    out = busy_gaps(3.0, clock=clock, sleep=sleep)
    assert out["busy_gaps_over_2ms"] == 1 and out["busy_gap_max_ms"] == 10.1  # + one read
    # 10 ms lost of 2.4 s busy (3 s: three windows of 0.8 s busy + 0.2 s rest)
    assert 0.40 <= out["busy_lost_pct"] <= 0.45
    assert [d for _, d in rests] == [0.2, 0.2, 0.2]
    starts = [0.0] + [s + d for s, d in rests]
    busy = [b - a for a, b in zip(starts, [s for s, _ in rests], strict=False)]
    assert all(abs(b - 0.8) < 0.02 for b in busy)  # busy 0.8 s of every second
