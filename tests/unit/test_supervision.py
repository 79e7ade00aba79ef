"""Supervisor: each fault's warning/trip condition, counters, first-seen, latch and reset."""

from __future__ import annotations

import math

import pytest

from fincontroller.runtime.supervision import FAULT_NAMES, Inputs, Level, Limits, Supervisor

MS = 1_000_000
LIM = Limits(fin_timeout_s=0.002, swash_timeout_s=0.002, hpu_timeout_s=0.02)


class Rig:
    """A supervisor fed with healthy inputs every 1 ms tick, which tests then spoil."""

    def __init__(self, limits: Limits = LIM) -> None:
        self.sup = Supervisor(limits)
        self.x = Inputs()
        x = self.x
        x.in_init = False
        x.system_pressure_pa = 10e6
        x.charge_pressure_pa = 1.5e6
        x.oil_temp_c = 40.0
        x.oil_level = 0.8
        self.fresh = {"fin", "swash", "hpu"}

    def tick(self, n: int = 1) -> list[str]:
        tripped = []
        for _ in range(n):
            x = self.x
            x.now_ns += MS
            if "fin" in self.fresh:
                x.fin_last_ns = x.now_ns
                x.fin_new = True
            else:
                x.fin_new = False
            if "swash" in self.fresh:
                x.swash_last_ns = x.now_ns
            if "hpu" in self.fresh:
                x.hpu_last_ns = x.now_ns
            t = self.sup.update(x)
            if t is not None:
                tripped.append(t.name)
        return tripped

    def level(self, name: str) -> Level:
        return self.sup.by_name[name].level


def test_names_are_the_fifteen_of_the_issue_then_internal() -> None:
    # pinned here, not imported from faults.py (that could not fail): the 15 names of the
    # issue keep their bits (the wire format of ActiveFaults)
    assert FAULT_NAMES[:15] == (
        "fin_sensor_timeout",
        "swash_sensor_timeout",
        "fin_sensor_e2e",
        "swash_sensor_e2e",
        "fin_out_of_range",
        "follow_up",
        "over_travel",
        "hpu_overpressure",
        "charge_pressure_low",
        "oil_temperature_high",
        "oil_level_low",
        "solver",
        "overrun",
        "non_finite",
        "bus",
    )
    assert FAULT_NAMES[15:] == ("internal",) and len(set(FAULT_NAMES)) == 16


def test_healthy_inputs_raise_nothing() -> None:
    r = Rig()
    assert r.tick(100) == []
    assert r.sup.active() == [] and r.sup.bits() == 0 and r.sup.trip_cause() is None


@pytest.mark.parametrize(
    ("sensor", "name"), [("fin", "fin_sensor_timeout"), ("swash", "swash_sensor_timeout")]
)
def test_sensor_timeout_within_three_cycles(sensor: str, name: str) -> None:
    r = Rig()
    r.tick(10)
    last = r.x.now_ns
    r.fresh.discard(sensor)
    tripped: list[str] = []
    while not tripped:
        tripped = r.tick()
    assert tripped == [name]
    assert r.x.now_ns - last <= 3 * MS  # cycle time 1 ms
    f = r.sup.by_name[name]
    assert f.latched and f.count == 1 and f.trips == 1 and f.first_seen_ns == r.x.now_ns
    assert r.sup.trip_cause() == name
    r.fresh.add(sensor)
    r.tick()
    assert r.sup.trip_cause() is None
    assert name in r.sup.active()  # still latched until reset
    r.sup.reset()
    assert r.sup.active() == []
    assert f.count == 1 and f.first_seen_ns >= 0  # history kept


def test_startup_grace() -> None:
    sup = Supervisor(LIM)
    x = Inputs()
    x.start_ns = 0
    for t in range(1, 1000):
        x.now_ns = t * MS
        assert sup.update(x) is None
    x.now_ns = 1001 * MS
    assert sup.update(x).name == "fin_sensor_timeout"
    assert {"fin_sensor_timeout", "swash_sensor_timeout", "bus"} <= set(sup.latched())


def test_e2e_warning_then_trip_after_consecutive_bad_frames() -> None:
    r = Rig()
    r.tick()
    r.x.fin_e2e_bad = True
    r.x.fin_e2e_bad_in_row = 1
    assert r.tick() == [] and r.level("fin_sensor_e2e") is Level.WARNING
    r.x.fin_e2e_bad = False
    r.x.fin_e2e_bad_in_row = 0
    r.tick()
    assert r.level("fin_sensor_e2e") is Level.NONE
    assert r.sup.by_name["fin_sensor_e2e"].count == 1
    r.x.swash_e2e_bad = True
    r.x.swash_e2e_bad_in_row = 3
    assert r.tick() == ["swash_sensor_e2e"]


def test_fin_out_of_range_and_implausible_rate() -> None:
    r = Rig()
    r.x.servo_active = True
    r.tick()
    r.x.fin_rad = math.radians(50.0)  # beyond the sensor's plausible range (and a jump)
    assert r.tick() == []
    assert r.level("fin_out_of_range") is Level.WARNING
    assert r.tick(2) == ["fin_out_of_range"]
    assert r.level("over_travel") is Level.NONE  # implausible samples judge no over-travel
    r2 = Rig()
    r2.tick()
    for i in range(3):  # +1° per ms = 1000°/s: implausible
        r2.x.fin_rad = math.radians(i + 1.0)
        out = r2.tick()
    assert out == ["fin_out_of_range"]


def test_burst_of_fin_frames_is_not_a_jump() -> None:
    """Frames arriving together after transport jitter: the newest is several sensor cycles
    newer than the last tick's, so its difference is judged over those cycles."""
    r = Rig()
    r.tick()
    for i in range(5):  # 0.2° per tick at 100°/s: two 1 ms sensor samples per tick
        r.x.fin_rad = math.radians(0.2 * (i + 1))
        r.x.fin_samples = 2
        assert r.tick() == []
        assert r.level("fin_out_of_range") is Level.NONE
    r2 = Rig()
    r2.tick()
    for i in range(3):  # the same jumps from single samples: 200°/s, implausible
        r2.x.fin_rad = math.radians(0.2 * (i + 1))
        r2.x.fin_samples = 1
        out = r2.tick()
    assert out == ["fin_out_of_range"]


def test_one_corrupt_sample_beyond_the_limit_is_no_over_travel_trip() -> None:
    """Before: a single CRC-valid reading of 44.5° from a fin at 0° (44 500°/s) tripped
    over_travel at once, although the range check needs 3 implausible samples in a row."""
    r = Rig()
    r.x.servo_active = True
    r.tick()
    r.x.fin_rad = math.radians(44.5)
    assert r.tick() == [] and r.level("over_travel") is Level.NONE
    assert r.level("fin_out_of_range") is Level.WARNING
    r.x.fin_rad = 0.0  # the next sample is the fin again: plausible against the last good one
    assert r.tick() == [] and r.level("fin_out_of_range") is Level.NONE
    assert r.sup.latched() == []


def test_a_fin_reading_that_jumps_and_stays_is_judged_against_the_last_plausible_one() -> None:
    """Before, the rate was judged against the previous sample even when that one had been
    rejected: a reading that jumped and stayed was implausible once, then plausible."""
    r = Rig()
    r.x.servo_active = True
    r.tick()
    r.x.fin_rad = math.radians(10.0)  # 10° in 1 ms, and it stays there
    assert r.tick() == [] and r.level("fin_out_of_range") is Level.WARNING
    assert r.tick() == [] and r.level("fin_out_of_range") is Level.WARNING
    assert r.tick() == ["fin_out_of_range"]
    # plausible again once the time since the last good sample allows the jump at 150°/s
    ticks = 3
    while r.level("fin_out_of_range") is not Level.NONE:
        r.tick()
        ticks += 1
    assert ticks == math.ceil(10.0 / 150.0 * 1000.0)  # the 67th sample after the last good one


def ramp_to(r: Rig, deg: float, deg_per_tick: float = 0.1) -> None:
    """Move the fin reading to ``deg`` at a plausible rate (0.1°/tick = 100°/s), a tick a step."""
    value = math.degrees(r.x.fin_rad)
    while abs(deg - value) > 1e-9:
        value += max(-deg_per_tick, min(deg_per_tick, deg - value))
        r.x.fin_rad = math.radians(value)
        r.tick()


def test_over_travel_threshold() -> None:
    r = Rig()
    r.x.servo_active = True
    r.x.fin_rad = math.radians(43.9)
    r.tick()
    assert r.level("over_travel") is Level.NONE
    r.x.fin_rad = math.radians(44.05)
    assert r.tick() == ["over_travel"]


def test_over_travel_at_rest_beyond_the_limit_lets_a_reset_bring_it_back() -> None:
    r = Rig()
    r.x.servo_active = True
    r.x.fin_rad = math.radians(43.95)
    r.tick()
    r.x.fin_rad = math.radians(44.05)  # overshoot into the stop while driven (100°/s): trip
    assert r.tick() == ["over_travel"]
    r.x.servo_active = False  # FAULT: valve neutral, the fin rests at the stop
    ramp_to(r, 45.0)
    r.tick(3)
    assert r.level("over_travel") is Level.WARNING
    assert r.sup.trip_cause() is None  # so a reset is accepted …
    r.sup.reset()
    r.x.servo_active = True  # … and the servo drives it back in: no new trip
    for i in range(1, 30):  # 50°/s inward
        r.x.fin_rad = math.radians(45.0 - 0.05 * i)
        assert r.tick() == []
    assert r.level("over_travel") is Level.NONE
    out: list[str] = []
    for i in range(1, 10):  # driven out again at 100°/s: trips on crossing the limit
        r.x.fin_rad = math.radians(43.55 + 0.1 * i)
        out = r.tick()
        if out:
            break
    assert out == ["over_travel"] and r.x.fin_rad > LIM.over_travel_rad


def test_over_travel_recovery_tolerates_sensor_noise_at_the_stop() -> None:
    """After the reset the fin is still at rest at the stop for a few ms: noise is no trip.

    Judged sample to sample, one noisy sample a quantum further out re-tripped at once,
    which brought back the deadlock in FAULT that the recovery exists to avoid.
    """
    import random

    r = Rig()
    r.x.servo_active = True
    r.x.fin_rad = math.radians(43.95)
    r.tick()
    r.x.fin_rad = math.radians(44.05)
    assert r.tick() == ["over_travel"]
    r.x.servo_active = False
    ramp_to(r, 45.0)
    r.tick(3)
    r.sup.reset()
    r.x.servo_active = True
    rng = random.Random(1)
    for _ in range(40):  # at rest, ±0.004° of noise (two DBC quanta)
        r.x.fin_rad = math.radians(45.0 + rng.gauss(0.0, 0.004))
        assert r.tick() == []
    for i in range(1, 30):  # then driven back in
        r.x.fin_rad = math.radians(45.0 - 0.05 * i)
        assert r.tick() == []
    assert r.level("over_travel") is Level.NONE
    # but driven further out during the recovery, beyond the band, it trips
    r.x.servo_active = False
    ramp_to(r, 45.0)
    r.x.servo_active = True
    r.x.fin_rad = math.radians(45.0) + LIM.over_travel_band_rad + math.radians(0.01)
    assert r.tick() == ["over_travel"]


def test_follow_up_warning_then_trip_only_when_active() -> None:
    r = Rig()
    r.x.command_rad = math.radians(10.0)
    r.tick(5000)  # servo inactive: no follow-up supervision
    assert r.level("follow_up") is Level.NONE
    r.x.servo_active = True
    r.tick(999)
    assert r.level("follow_up") is Level.NONE
    r.tick(2)
    assert r.level("follow_up") is Level.WARNING
    out = []
    for _ in range(2000):
        out += r.tick()
    assert out == ["follow_up"]
    r.x.command_rad = math.radians(1.0)  # within the 3° band
    r.tick()
    assert r.level("follow_up") is Level.NONE


@pytest.mark.parametrize(
    ("field", "warn", "trip", "name"),
    [
        ("system_pressure_pa", 14.8e6, 16e6, "hpu_overpressure"),
        ("charge_pressure_pa", 1.0e6, 0.5e6, "charge_pressure_low"),
        ("oil_temp_c", 65.0, 75.0, "oil_temperature_high"),
        ("oil_level", 0.2, 0.1, "oil_level_low"),
    ],
)
def test_hpu_warning_and_trip_levels(field: str, warn: float, trip: float, name: str) -> None:
    r = Rig()
    r.tick()
    setattr(r.x, field, warn)
    assert r.tick() == [] and r.level(name) is Level.WARNING
    assert name in r.sup.active() and not r.sup.by_name[name].latched
    setattr(r.x, field, trip)
    assert r.tick() == [name] and r.sup.by_name[name].latched


def test_hpu_status_missing_trips_bus() -> None:
    r = Rig()
    r.tick()
    r.fresh.discard("hpu")
    out = []
    for _ in range(25):
        out += r.tick()
    assert out == ["bus"]


def test_bus_unhealthy_warning_then_trip() -> None:
    r = Rig()
    r.x.bus_healthy = False
    r.tick()
    assert r.level("bus") is Level.WARNING
    out = []
    for _ in range(100):
        out += r.tick()
    assert out == ["bus"]


def test_solver_overrun_non_finite() -> None:
    r = Rig()
    r.x.servo_active = True
    r.x.solver_fallbacks = 1
    r.tick()
    assert r.level("solver") is Level.WARNING
    r.tick()
    assert r.level("solver") is Level.NONE
    r.x.solver_failures_in_row = 5
    assert r.tick() == ["solver"]
    r.x.overran = True
    r.x.overruns_in_row = 1
    r.tick()
    assert r.level("overrun") is Level.WARNING
    r.x.overruns_in_row = 5
    assert r.tick() == ["overrun"]
    r.x.non_finite = True
    assert r.tick() == ["non_finite"]
    assert r.sup.trip_cause() == "solver"
    assert r.sup.bits() == (1 << 11) | (1 << 12) | (1 << 13)


def test_counter_counts_occurrences_not_ticks() -> None:
    r = Rig()
    for _ in range(3):
        r.x.oil_temp_c = 65.0
        r.tick(10)
        r.x.oil_temp_c = 40.0
        r.tick(10)
    f = r.sup.by_name["oil_temperature_high"]
    assert f.count == 3 and f.trips == 0
    d = f.as_dict()
    assert d["count"] == 3 and d["level"] == "none" and d["first_seen_ns"] == 1 * MS


def test_internal_error_trips_latches_and_only_a_reset_clears_it() -> None:
    r = Rig()
    r.tick(10)
    r.sup.internal_error(r.x.now_ns)
    f = r.sup.by_name["internal"]
    assert f.latched and f.level is Level.TRIP and f.count == 1 and f.trips == 1
    assert r.sup.trip_cause() == "internal"  # until a tick gets through to supervision
    assert r.sup.bits() == 1 << 15
    assert r.tick(5) == []  # the condition is gone, the latch stays
    assert f.level is Level.NONE and f.latched and r.sup.bits() == 1 << 15
    assert r.sup.trip_cause() is None
    r.sup.reset()
    assert r.sup.bits() == 0 and r.sup.active() == []


def test_a_debounced_flag_takes_its_first_sample_at_once_and_a_change_after_n_in_a_row() -> None:
    from fincontroller.runtime.supervision import DebouncedFlag

    f = DebouncedFlag(3)
    assert f.value == -1 and f.update(1) and f.value == 1 and f.previous == -1
    assert [f.update(s) for s in (0, 1, 0, 0, 1)] == [False] * 5 and f.value == 1  # chatter
    assert [f.update(0) for _ in range(3)] == [False, False, True]
    assert f.value == 0 and f.previous == 1


def test_the_e2e_window_trips_at_exactly_its_count_and_a_pending_run_stays_a_warning() -> None:
    """Pinned at the boundary (a mutation review: the loop test's bound let a trip at the
    6th bad frame pass): 4 bad among the last 20 do not trip, 5 do; and a tick with no
    new frame after a bad one keeps the warning (it must not flicker to NONE)."""
    r = Rig()
    x = r.x
    x.fin_e2e_window = 0b1000_1000_1000_1000  # 4 scattered bad frames, none in a row
    assert r.tick() == [] and r.level("fin_sensor_e2e") is not Level.TRIP
    x.fin_e2e_window = 0b1_1000_1000_1000_1000  # a fifth
    assert r.tick() == ["fin_sensor_e2e"]
    r2 = Rig()
    r2.x.fin_e2e_bad_in_row = 1  # a bad frame last tick, none this tick
    r2.tick()
    assert r2.level("fin_sensor_e2e") is Level.WARNING


def test_the_follow_up_timer_restarts_when_the_fin_is_back_in_its_band() -> None:
    """2.5 s out of the band, one tick in it, 2.5 s out again: no trip (a mutation review:
    a timer that kept running across the return tripped after 0.5 s of the second spell)."""
    r = Rig()
    r.x.servo_active = True
    out: list[str] = []
    r.x.command_rad = math.radians(10.0)
    for _ in range(2500):
        out += r.tick()
    r.x.command_rad = math.radians(1.0)
    out += r.tick()
    r.x.command_rad = math.radians(10.0)
    for _ in range(2500):
        out += r.tick()
    assert out == [] and r.level("follow_up") is Level.WARNING
