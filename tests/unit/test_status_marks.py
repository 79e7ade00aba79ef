"""finctl's text status marks: an angle gets no mark when its sample state is fresh or not
given at all (a daemon that does not report it), and the "STATUS … OLD" mark follows the
status period the daemon reports, with a copy exactly at the limit not yet old."""

from __future__ import annotations

from fincontroller import finctl


def _status(**over) -> dict:
    s = {
        "mode": "LOCAL", "authority": "LOCAL", "controller": "mpc", "fin_angle_deg": 1.0,
        "command_deg": 1.0, "limit_deg": 30.0, "swash_deg": 0.5, "swash_setpoint_deg": 0.5,
        "valve_ma": 0.1, "ship_speed_kn": 0.0, "loop": {"rate_hz": 1000, "ticks": 10},
    }  # fmt: skip
    s.update(over)
    return s


def test_an_angle_without_a_reported_sample_state_has_no_mark() -> None:
    text = finctl.format_status(_status())  # no fin_sample / swash_sample keys
    lines = text.splitlines()
    assert "(no sample)" not in text and "(stale)" not in text
    assert lines[1].startswith("fin angle        1.00 deg   command")
    assert finctl._sample_mark(None) == finctl._sample_mark("fresh") == ""


def test_the_old_mark_uses_the_reported_status_period() -> None:
    """1.0 s old at a reported 0.5 s period: within three periods, no mark (at 20 ms it
    would be); 1.6 s: marked."""
    assert "OLD" not in finctl.format_status(_status(age_s=1.0, status_period_s=0.5))
    assert "OLD" in finctl.format_status(_status(age_s=1.6, status_period_s=0.5))
    assert "OLD" in finctl.format_status(_status(age_s=1.0))  # no period reported: 20 ms


def test_a_copy_exactly_at_the_limit_is_not_old() -> None:
    assert finctl._age_mark(finctl.STALE_STATUS_S, 0.02) == ""
    assert finctl._age_mark(1.5, 0.5) == ""
    assert "OLD" in finctl._age_mark(0.201, 0.02)
