"""LOCAL's fin limit under way (above ``modes.zero_speed_max_kn``, not at it) is the
smaller of ``modes.local_limit_deg`` and the CONVENTIONAL speed limit (never raised above the
local limit by a more generous speed table); a set-point beyond the local limit is refused
with its value in full; and the status tells each sensor's freshness by its own timeout."""

from __future__ import annotations

import math

import pytest

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]

DEG = math.pi / 180.0


def test_under_way_the_local_limit_is_not_raised_by_the_speed_table() -> None:
    """At 10 kn the packaged table allows 30°; with ``modes.local_limit_deg: 20`` LOCAL's
    limit stays 20°."""
    r = Rig(["modes.local_limit_deg=20"])
    r.script.send_ccu = True
    r.script.ship_speed_kn = 10.0
    r.to_local()
    r.tick(50)
    assert r.request("setpoint", 20.0 * DEG).accepted
    r.tick(20)
    assert r.status()["limit_deg"] == pytest.approx(20.0)
    assert r.loop.limit_rad == pytest.approx(20.0 * DEG)
    r.close()


def test_a_set_point_beyond_the_local_limit_is_refused_with_its_value_in_full() -> None:
    r = Rig()
    r.to_local()
    r.tick(50)
    req = r.request("setpoint", math.radians(43.004))
    assert not req.accepted
    assert "setpoint 43.004 deg beyond the local limit ±43 deg" in req.reason, req.reason
    r.close()


def test_the_swashplate_sample_state_uses_the_swashplate_timeout() -> None:
    r = Rig()
    r.to_local()
    r.tick(50)
    r.loop._fin_timeout_ns = 10**12  # the fin's (status-only) timeout far longer
    r.script.send_swash = False
    r.tick(30)
    s = r.status()
    assert (s["fin_sample"], s["swash_sample"]) == ("fresh", "stale")
    r.close()


def test_at_the_zero_speed_maximum_local_keeps_its_own_limit() -> None:
    """At exactly ``modes.zero_speed_max_kn`` (3 kn) the ship is not under way (ZERO_SPEED
    is allowed there too): LOCAL takes 40° unheld, not the speed table's 30°."""
    r = Rig()
    r.script.send_ccu = True
    r.script.ship_speed_kn = 3.0
    r.to_local()
    r.tick(50)
    assert r.loop.ship_speed_kn == r.cfg.modes.zero_speed_max_kn == 3.0
    req = r.request("setpoint", 40.0 * DEG)
    assert req.accepted and req.reason == "", req.reason
    r.tick(20)
    assert r.loop.limit_rad == pytest.approx(43.0 * DEG)
    r.close()
