"""The loop publishes its status every ``service.status_period_s`` (20 ms): on the ticks
of that period, not on every tick; and also on the first tick at least one period of time
after the last publish, even when that is only one tick later (a late wake-up)."""

from __future__ import annotations

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]


def _rig() -> Rig:
    r = Rig(["service.status_period_s=0.02", "supervision.overrun_trip_streak=1000"])
    r.to_local()
    r.tick(60)
    return r


def _published_ticks(r: Rig) -> int:
    return r.status()["loop"]["ticks"]


def test_the_status_is_not_published_on_every_tick() -> None:
    r = _rig()
    r.until(lambda: _published_ticks(r) == r.loop.ticks, 40)  # a publish, just now
    for k in range(1, 10):
        r.tick()
        assert _published_ticks(r) == r.loop.ticks - k  # the copy of that publish still
    r.close()


def test_one_tick_a_period_late_publishes_at_once() -> None:
    """A single wake-up 30 ms late (one period and a half): that tick publishes, though it
    is one executed tick after the last publish and off the 20-tick grid."""
    r = _rig()
    r.until(lambda: _published_ticks(r) == r.loop.ticks, 40)
    r.tick()  # one on: not published (see above)
    r.clock.lag_ns = 30_000_000
    r.tick()
    r.clock.lag_ns = 0
    assert (r.loop.ticks + r.loop.missed_ticks) % 20 != 0  # not published by the grid
    assert _published_ticks(r) == r.loop.ticks
    r.close()
