"""The daemon's loop over the virtual bus against a scripted sensor stream (lock-step).

Every fault name is provoked and seen in status and counters; on a trip the valve command
of that very tick is neutral; reset works only once the cause is gone.
"""

from __future__ import annotations

import errno
import itertools
import json
import math
from collections.abc import Callable, Iterator

import can
import pytest

from fincontroller import finctl
from fincontroller.can.bus import BusConfig, open_bus
from fincontroller.can.codec import LOOP_INPUTS
from fincontroller.control.base import FinLoopTelemetry
from fincontroller.control.fin import FinServo
from fincontroller.control.registry import swash_pd_from_config
from fincontroller.faults import FAULT_BITS
from fincontroller.runtime import loop as loop_mod
from fincontroller.runtime.modes import Authority, Mode
from fincontroller.service_config import controller_config

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]

DEG = math.pi / 180.0


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def active_rig(r: Rig, setpoint_deg: float = 0.0) -> Rig:
    r.to_local()
    if setpoint_deg:
        assert r.request("setpoint", setpoint_deg * DEG).accepted
    r.tick(50)
    assert r.mode is Mode.LOCAL and r.status()["faults"] == []
    return r


def trip_and_check(r: Rig, name: str, limit: int = 10_000) -> int:
    """Tick until FAULT; check the fault is named, counted and the valve went neutral at once."""
    n = r.until(lambda: r.mode is Mode.FAULT, limit)
    r.flush()
    assert r.valve[-1] == (0, 0.0), "valve not neutral in the tick of the trip"
    assert r.loop.valve_a == 0.0
    s = r.status()
    assert name in s["faults"], s["faults"]
    assert s["fault_counts"][name] >= 1
    assert s["mode"] == "FAULT"
    assert r.loop.sup.by_name[name].latched
    assert any(e == "fault_trip" and name in f["tripped"] for e, f in r.events)
    r.tick(5)  # and it stays neutral while latched
    r.flush()
    assert all(v == (0, 0.0) for v in r.valve[-5:])
    return n


# -- start-up ---------------------------------------------------------------------------


def test_init_waits_for_every_sensor_then_standby(rig: Rig) -> None:
    rig.script.send_hpu = False
    rig.tick(100)
    assert rig.mode is Mode.INIT
    rig.script.send_hpu = True
    rig.tick(11)
    assert rig.mode is Mode.STANDBY
    rig.flush()
    assert all(v == (0, 0.0) for v in rig.valve)  # INIT and STANDBY write neutral


def test_sensor_missing_after_grace_is_a_fault(rig: Rig) -> None:
    rig.script.send_fin = False
    rig.tick(999)
    assert rig.mode is Mode.INIT
    n = trip_and_check(rig, "fin_sensor_timeout", 10)
    assert 999 + n <= 1001  # tick k is at k ms after start; the grace ends at 1000 ms


def test_a_trip_in_init_is_not_reset_before_every_sensor_was_seen(rig: Rig) -> None:
    """Else a reset inside the start-up grace left INIT's check behind: an active mode ran
    the servo on a fin angle never received (the 0.0 placeholder)."""
    rig.script.send_fin = False
    rig.script.corrupt_crc = {"SwashAngleSensor": 3}
    rig.tick(5)
    assert rig.mode is Mode.FAULT  # swash_sensor_e2e, still inside the grace period
    rig.tick(5)  # good swash frames again: no trip condition present
    assert rig.loop.sup.trip_cause() is None
    r = rig.request("reset")
    assert not r.accepted and "since start" in r.reason and rig.mode is Mode.FAULT
    rig.script.send_fin = True
    rig.tick(2)
    assert rig.request("reset").accepted and rig.mode is Mode.STANDBY


def test_grace_is_configurable() -> None:
    r = Rig(["supervision.startup_grace_s=0.2"])
    r.script.send_swash = False
    trip_and_check(r, "swash_sensor_timeout", 250)
    r.close()


# -- every fault -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "name"), [("send_fin", "fin_sensor_timeout"), ("send_swash", "swash_sensor_timeout")]
)
def test_sensor_timeout_within_three_cycles(rig: Rig, flag: str, name: str) -> None:
    active_rig(rig, 5.0)
    setattr(rig.script, flag, False)
    n = trip_and_check(rig, name, 10)
    # the last frame arrived in the tick before the first silent one: cycle = 1 ms = 1 tick
    assert n <= 3
    r = rig.request("reset")
    assert not r.accepted and name in r.reason  # still silent
    setattr(rig.script, flag, True)
    rig.tick(2)
    r = rig.request("reset")
    assert r.accepted, r.reason
    assert rig.mode is Mode.STANDBY and rig.status()["faults"] == []


@pytest.mark.parametrize(
    ("frame", "name", "how"),
    [
        ("FinAngleSensor", "fin_sensor_e2e", "crc"),
        ("SwashAngleSensor", "swash_sensor_e2e", "crc"),
        ("FinAngleSensor", "fin_sensor_e2e", "counter"),
        ("SwashAngleSensor", "swash_sensor_e2e", "counter"),
        ("FinAngleSensor", "fin_sensor_e2e", "range"),
        ("SwashAngleSensor", "swash_sensor_e2e", "range"),
    ],
)
def test_e2e_failures(rig: Rig, frame: str, name: str, how: str) -> None:
    """``range``: good CRC and counter, the angle one LSB beyond the DBC's ±60° / ±45°."""

    def inject(frames: int) -> None:
        if how == "range":
            signal = "FinAngle" if frame == "FinAngleSensor" else "SwashAngle"
            raw = rig.node_codec.layout(frame).signals[0].raw_range[1] + 1
            rig.script.raw_signal[frame] = (signal, raw, frames)
        else:
            getattr(rig.script, "corrupt_crc" if how == "crc" else "repeat_counter")[frame] = frames

    active_rig(rig, 5.0)
    # one bad frame: a warning, counted, no trip
    inject(1)
    rig.tick(3)
    assert rig.mode is Mode.LOCAL
    assert rig.status()["fault_counts"][name] == 1
    assert name in rig.status()["recent_warnings"]
    assert rig.status()["e2e_errors"] >= 1
    # three in a row: trip
    inject(3)
    trip_and_check(rig, name, 10)
    rig.tick(25)  # good frames again: the cause is gone once fewer than 5 of the last 20 are bad
    assert rig.request("reset").accepted
    assert rig.mode is Mode.STANDBY


@pytest.mark.parametrize(
    ("frame", "name"),
    [("FinAngleSensor", "fin_sensor_e2e"), ("SwashAngleSensor", "swash_sensor_e2e")],
)
def test_intermittent_corruption_trips_by_its_share_of_the_last_frames(
    rig: Rig, frame: str, name: str
) -> None:
    """Every other frame corrupt: never three in a row. Before, that stayed a warning for
    good (the valve enabled, the law fed every other sample); now five bad ones among the
    last 20 trip. One in ten (two in any 20) stays a warning."""
    active_rig(rig, 5.0)
    ticks = iter(range(1, 1_000_000))
    every = [10]

    def corrupt(_d: object) -> None:
        if next(ticks) % every[0] == 0:
            rig.script.corrupt_crc[frame] = 1

    rig.clock.hooks.append(corrupt)
    rig.tick(1000)  # one second at one bad frame in ten
    assert rig.mode is Mode.LOCAL
    assert rig.status()["e2e_errors_by_frame"][frame] >= 90
    every[0] = 2
    n = trip_and_check(rig, name, 40)
    assert n <= 12  # the fifth bad frame in the window (every other tick)


@pytest.mark.parametrize(("frame", "name"), [("FinAngleSensor", "fin_sensor_e2e")])
def test_a_sender_replaying_two_frames_trips_e2e(rig: Rig, frame: str, name: str) -> None:
    active_rig(rig, 5.0)
    rig.script.replay_pair[frame] = 1000
    n = trip_and_check(rig, name, 20)
    assert n <= 6  # three rejected frames in a row (before: every second one got through)


@pytest.mark.parametrize("every", [2, 3, 4])
@pytest.mark.parametrize(
    ("frame", "signal", "flag", "timeout"),
    [
        ("FinAngleSensor", "FinAngle", "send_fin", "fin_sensor_timeout"),
        ("SwashAngleSensor", "SwashAngle", "send_swash", "swash_sensor_timeout"),
    ],
)
def test_a_stuck_sender_repeating_one_frame_trips(
    rig: Rig, frame: str, signal: str, flag: str, timeout: str, every: int
) -> None:
    """A stuck sensor re-sends one frame (same counter, same value) every ``every`` ticks,
    around its 2-tick timeout. Before, a repeat arriving just after the timeout (every 3
    ticks) re-synchronised the alive counter in the very tick the timeout was due, before
    supervision ran: each repeat was taken as fresh, neither fault ever tripped and the law
    ran on the frozen value."""
    active_rig(rig, 5.0)
    stuck = rig.node_codec.encode(frame, {signal: 1.0})
    setattr(rig.script, flag, False)
    ticks = iter(range(1, 10_000))
    rig.clock.hooks.append(lambda _d: next(ticks) % every or rig.node.send(stuck))
    n = trip_and_check(rig, timeout, 10)  # the first repeat is no fresh sample
    assert n <= 6
    if every <= 3:  # a repeat before the trip: counted as an E2E error
        assert rig.status()["e2e_errors_by_frame"][frame] >= 1


def test_a_stuck_hpu_repeating_one_frame_just_slower_than_its_timeout_trips(rig: Rig) -> None:
    """The same for HpuStatus (20 ms timeout): one frame again every 21 ms was taken as fresh
    every time; after the reset of the first trip, frozen pressures and oil values went
    unnoticed."""
    active_rig(rig)
    stuck = rig.node_codec.encode(
        "HpuStatus",
        {
            "FilterClogged": 0,
            "MotorRunning": 1,
            "LinePressureA": 8.0,
            "LinePressureB": 1.5,
            "ChargePressure": 1.5,
            "OilLevel": 80.0,
            "OilTemperature": 40.0,
        },
    )
    rig.script.send_hpu = False
    ticks = iter(range(1, 10_000))
    rig.clock.hooks.append(lambda _d: next(ticks) % 21 or rig.node.send(stuck))
    trip_and_check(rig, "bus", 60)  # the switch-over's gap
    rig.request("reset")  # accepted or not: the repeats must not pass for fresh frames
    rig.tick(200)
    assert rig.mode is Mode.FAULT and "bus" in rig.status()["faults"]
    assert rig.status()["e2e_errors_by_frame"]["HpuStatus"] >= 1


@pytest.mark.parametrize("authority", ["local", "remote"])
def test_status_before_the_first_tick_names_mode_and_authority(authority: str) -> None:
    """Before: ``"authority": "?"`` until the first tick published."""
    r = Rig([f"modes.initial_authority={authority}"])
    s = r.status()
    assert s["mode"] == "INIT" and s["authority"] == authority.upper()
    r.close()


def test_recent_warnings_lists_warnings_not_reset_trips(rig: Rig) -> None:
    """Before: after a reset the timeout that had tripped (it has no warning level) was
    listed under ``recent_warnings``."""
    rig.to_standby()
    rig.script.send_fin = False
    rig.tick(5)
    assert rig.mode is Mode.FAULT
    rig.script.send_fin = True
    rig.tick(5)
    assert rig.request("reset").accepted
    rig.tick(25)
    s = rig.status()
    assert s["faults"] == [] and s["recent_warnings"] == []
    rig.script.corrupt_crc["FinAngleSensor"] = 1  # a real warning still shows
    rig.tick(3)
    assert rig.status()["recent_warnings"] == ["fin_sensor_e2e"]


def test_status_shows_no_plan_or_set_point_without_a_running_servo(rig: Rig) -> None:
    """Before: in STANDBY ``finctl status`` still showed the last LOCAL run's 30° plan and
    swashplate set-point, while ControllerStatus on CAN said 0 and the fin angle."""
    active_rig(rig, 30.0)
    rig.tick(100)
    s = rig.status()
    assert s["planned_deg"] == pytest.approx(30.0, abs=0.5) and s["swash_setpoint_deg"] != 0.0
    assert rig.request("mode", Mode.STANDBY).accepted
    rig.tick(5)
    rig.flush()
    s = rig.status()
    assert s["swash_setpoint_deg"] == 0.0 and s["planned_deg"] == s["fin_angle_deg"]
    frame = rig.status_frames[-1]
    assert frame["SwashCommand"] == 0.0
    assert frame["PlannedReference"] == pytest.approx(s["planned_deg"], abs=0.025)  # 0.05° LSB


def test_one_duplicated_hpu_frame_is_no_fault(rig: Rig) -> None:
    """A repeated alive counter costs that frame only. (For one commit of this session the
    next frame was rejected too, and one duplicated HpuStatus left a 30 ms gap: over its
    20 ms timeout, a bus trip with every frame on time.)"""
    active_rig(rig)
    rig.script.repeat_counter["HpuStatus"] = 1
    rig.tick(60)
    assert rig.mode is Mode.LOCAL and rig.status()["faults"] == []


def test_fin_out_of_range_implausible_rate(rig: Rig) -> None:
    active_rig(rig)
    values = iter([5.0, -5.0, 5.0, -5.0, 5.0])
    rig.clock.hooks.insert(0, lambda _d: setattr(rig.script, "fin_override_deg", next(values, 0.0)))
    trip_and_check(rig, "fin_out_of_range", 10)
    assert "over_travel" not in rig.status()["faults"]


def test_a_fin_sensor_that_jumps_and_stays_trips_and_is_never_fed_to_the_law(rig: Rig) -> None:
    """Judged against the previous sample, rejected or not, a jump that stays (5° → 35° in
    1 ms) was implausible once and fed to the law from the next sample on: the servo drove
    the real fin to the stop and only ``follow_up`` tripped, 3 s later."""
    active_rig(rig, 5.0)
    rig.tick(500)
    fed = rig.loop._fin_for_law
    rig.script.fin_override_deg = 35.0
    for _ in range(3):
        rig.tick()
        assert rig.loop._fin_for_law == fed  # the last plausible sample, held
    trip_and_check(rig, "fin_out_of_range", 5)
    assert abs(math.degrees(rig.plant.fin) - 5.0) < 1.0


def test_a_two_sample_fin_spike_is_not_fed_to_the_law(rig: Rig) -> None:
    active_rig(rig, 5.0)
    rig.tick(500)
    fed = rig.loop._fin_for_law
    for value in (40.0, 40.0):
        rig.script.fin_override_deg = value
        rig.tick()
        assert rig.loop._fin_for_law == fed
    rig.script.fin_override_deg = None
    rig.tick(3)
    assert rig.mode is Mode.LOCAL  # two in a row: warnings, no trip
    assert rig.status()["fault_counts"]["fin_out_of_range"] == 1


def test_a_swashplate_sample_beyond_its_travel_is_dropped_counted_and_times_out(
    rig: Rig,
) -> None:
    """A frame with a good CRC and counter but a swashplate angle beyond ±33° (the pump's
    travel is ±30°) is no sample: counted, not used; if they go on, the swashplate sensor
    times out and the valve goes neutral (before: 40° went into the PD unnoticed)."""
    active_rig(rig, 5.0)
    values = iter([40.0])  # one implausible sample: counted, no trip
    rig.clock.hooks.insert(
        0, lambda _d: setattr(rig.script, "swash_override_deg", next(values, None))
    )
    rig.tick(5)
    s = rig.status()
    assert s["implausible_samples"] == 1 and rig.mode is Mode.LOCAL
    assert abs(s["swash_deg"]) < 33.0
    rig.clock.hooks.pop(0)
    rig.script.swash_override_deg = -40.0
    trip_and_check(rig, "swash_sensor_timeout", 10)
    assert rig.status()["implausible_samples"] >= 3
    assert abs(rig.status()["swash_deg"]) < 33.0  # the last plausible sample
    rig.script.swash_override_deg = None
    rig.tick(2)
    assert rig.request("reset").accepted


@pytest.mark.parametrize(("rate_hz", "fin_rate_hz"), [(1000, 200), (2000, 400), (1500, 300)])
def test_heartbeat_keeps_its_dbc_cycle_at_any_loop_rate(rate_hz: int, fin_rate_hz: int) -> None:
    """ControllerHeartbeat every 100 ms (its DBC cycle) whatever the loop rate; before, it
    went out only on ticks that also sent status (every 200 ms at 250 Hz, 800 ms at 750 Hz;
    rates below the ValveCommand's 1 kHz are now refused, test_service_config.py)."""
    r = Rig([f"loop.rate_hz={rate_hz}", f"loop.fin_rate_hz={fin_rate_hz}"])
    try:
        beats: list[int] = []
        ticks = 2 * rate_hz  # 2 s
        for k in range(ticks):
            r.tick()
            while (msg := r.node.recv(timeout=0)) is not None:
                name, _sig = r.node_codec.decode(msg)
                if name == "ControllerHeartbeat":
                    beats.append(k)
        assert len(beats) in (19, 20, 21), beats
        gaps = {b - a for a, b in itertools.pairwise(beats)}
        assert gaps <= {round(0.1 * rate_hz) - 1, round(0.1 * rate_hz), round(0.1 * rate_hz) + 1}
    finally:
        r.close()


def test_heartbeat_node_state_follows_mode_and_warnings(rig: Rig) -> None:
    """BOOT in INIT, OPERATIONAL when healthy, DEGRADED while a warning is present, FAULT
    when latched (before, no test read DEGRADED: reporting OPERATIONAL instead passed)."""

    def node_state(ticks: int = 120) -> int:
        state = -1
        for _ in range(ticks):
            rig.tick()
            while (msg := rig.node.recv(timeout=0)) is not None:
                name, sig = rig.node_codec.decode(msg)
                if name == "ControllerHeartbeat":
                    state = int(sig["NodeState"])
        return state

    names = rig.node_codec.choices("ControllerHeartbeat", "NodeState")
    rig.script.send_hpu = False
    assert names[node_state()] == "BOOT" and rig.mode is Mode.INIT  # waits for the HPU
    rig.script.send_hpu = True
    assert names[node_state()] == "OPERATIONAL"
    rig.script.oil_temperature_c = 65.0  # above the 60 °C warning, below the 70 °C trip
    assert names[node_state()] == "DEGRADED" and rig.mode is Mode.STANDBY
    rig.script.oil_temperature_c = 75.0
    assert names[node_state()] == "FAULT" and rig.mode is Mode.FAULT


def ramp_fin_sensor(rig: Rig, start_deg: float, end_deg: float, deg_per_tick: float) -> None:
    """Move the fin reading from ``start_deg`` towards ``end_deg`` at a plausible rate (the
    loop ticks at 1 kHz: 0.05°/tick is 50°/s), one tick a step, stopping at ``end_deg``."""
    step = deg_per_tick if end_deg > start_deg else -deg_per_tick
    value = start_deg
    while (end_deg - value) * step > 0:
        value = min(value + step, end_deg) if step > 0 else max(value + step, end_deg)
        rig.script.fin_override_deg = value
        rig.tick()


def test_over_travel(rig: Rig) -> None:
    active_rig(rig)
    # pushed out at 50°/s (a jump there would be an implausible sample, fin_out_of_range)
    ramp_fin_sensor(rig, math.degrees(rig.plant.fin), 43.9, 0.05)
    assert rig.mode is Mode.LOCAL
    ramp_fin_sensor(rig, 43.9, 44.5, 0.05)
    trip_and_check(rig, "over_travel", 5)
    # At rest beyond the limit with the valve neutral the cause no longer drives the fin
    # outward: reset is accepted (STANDBY, the warning still shown) so that the servo can
    # bring the fin back in.
    rig.tick(5)
    r = rig.request("reset")
    assert r.accepted, r.reason
    assert rig.mode is Mode.STANDBY and "over_travel" in rig.status()["faults"]
    ramp_fin_sensor(rig, 44.5, 10.0, 0.05)
    rig.tick(5)
    assert rig.status()["faults"] == []


def test_follow_up_warning_then_trip(rig: Rig) -> None:
    active_rig(rig)
    rig.script.freeze_plant = True  # the fin no longer moves
    assert rig.request("setpoint", 20.0 * DEG).accepted
    rig.tick(1100)
    assert rig.mode is Mode.LOCAL
    assert "follow_up" in rig.status()["faults"]  # warning
    n = trip_and_check(rig, "follow_up", 3000)
    assert 1800 <= n <= 2000  # trip at 3 s after the error left the band


@pytest.mark.parametrize(
    ("field", "warn", "trip", "name"),
    [
        ("line_pressure_mpa", 14.8, 16.0, "hpu_overpressure"),
        ("charge_pressure_mpa", 1.0, 0.5, "charge_pressure_low"),
        ("oil_temperature_c", 65.0, 75.0, "oil_temperature_high"),
        ("oil_level_pct", 20.0, 10.0, "oil_level_low"),
    ],
)
def test_hpu_warning_then_trip(rig: Rig, field: str, warn: float, trip: float, name: str) -> None:
    active_rig(rig)
    setattr(rig.script, field, warn)
    rig.tick(20)
    s = rig.status()
    assert rig.mode is Mode.LOCAL and name in s["faults"]
    setattr(rig.script, field, trip)
    trip_and_check(rig, name, 20)
    assert not rig.request("reset").accepted
    setattr(rig.script, field, warn)  # back to warning level: the trip cause is gone
    rig.tick(20)
    assert rig.request("reset").accepted
    assert rig.status()["faults"] == [name]  # the warning is still reported


def test_hpu_status_lost_trips_bus(rig: Rig) -> None:
    active_rig(rig)
    rig.script.send_hpu = False
    n = trip_and_check(rig, "bus", 40)
    assert n <= 30  # 2 × 10 ms cycle, plus the phase of the last frame


class FlakyBus:
    """ManagedBus whose health a test can force to False (frames still pass)."""

    def __init__(self, bus: object) -> None:
        self._bus = bus
        self.force_unhealthy = False

    @property
    def healthy(self) -> bool:
        return self._bus.healthy and not self.force_unhealthy

    def __getattr__(self, name: str) -> object:
        return getattr(self._bus, name)


def test_bus_unhealthy_warning_then_trip() -> None:
    r = Rig(bus_wrapper=FlakyBus)
    active_rig(r)
    r.bus.force_unhealthy = True
    r.tick(50)
    assert r.mode is Mode.LOCAL and "bus" in r.status()["faults"]
    trip_and_check(r, "bus", 100)
    r.bus.force_unhealthy = False
    r.tick()
    assert r.request("reset").accepted
    r.close()


def test_a_down_bus_is_reopened_off_the_tick_and_swapped_in() -> None:
    """Before: ``step()`` called ``bus.reconnect`` (a blocking python-can open, up to 24 ms
    measured for serial) inside the tick every 100 ticks while the bus was down."""
    in_tick = [False]
    opens_in_tick: list[bool] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        opens_in_tick.append(in_tick[0])
        return open_bus(cfg, LOOP_INPUTS, install_filters=False)

    r = Rig(opener=opener)
    step = r.loop.step

    def traced_step(now: int, deadline: int | None = None) -> None:
        in_tick[0] = True
        try:
            step(now, deadline)
        finally:
            in_tick[0] = False

    r.loop.step = traced_step  # type: ignore[method-assign]
    active_rig(r)
    r.loop.bus.bus.shutdown()  # the device goes away under the bus
    r.tick(400)
    r.flush()
    assert opens_in_tick == [False], opens_in_tick  # the first open only; none in a tick
    assert not r.loop.bus.healthy and r.mode is Mode.FAULT and "bus" in r.status()["faults"]
    assert r.loop.bus.send_failures >= 400  # valve commands not sent while down
    # the worker's part, run synchronously between two ticks (in the clock's sleep)
    rc = r.loop.bus.reconnect_in_background(clock=lambda: r.clock.now_ns * 1e-9, thread=False)
    r.clock.hooks.insert(0, lambda deadline: rc.work())
    n_valve = len(r.valve)
    r.tick(3)
    r.flush()
    assert opens_in_tick == [False, False] and r.loop.bus.reconnects == 1
    assert r.loop.bus.healthy and len(r.valve) > n_valve  # swapped in: frames flow again
    r.tick(5)
    assert r.request("reset").accepted
    active_rig(r)
    r.close()


class _SendDeadBus(can.BusABC):
    """A bus that opens and receives, but whose every send finds the device down."""

    def __init__(self, inner: can.BusABC) -> None:
        super().__init__(channel="send-dead")
        self._inner = inner

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout=0), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit") from OSError(errno.ENETDOWN, "down")

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


def test_a_bus_that_reopens_but_cannot_send_backs_off_and_trips() -> None:
    """Before: each reopen reset the backoff and counted as healthy for one tick, so such a
    bus was reopened every other tick (501 opens in 1 s) and the bus fault never tripped."""
    opens: list[int] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        bus = open_bus(cfg, LOOP_INPUTS, install_filters=False)
        opens.append(1)
        return bus if len(opens) == 1 else _SendDeadBus(bus)

    r = Rig(opener=opener)
    active_rig(r)
    rc = r.loop.bus.reconnect_in_background(clock=lambda: r.clock.now_ns * 1e-9, thread=False)
    r.clock.hooks.insert(0, lambda deadline: rc.work())
    r.loop.bus.bus.shutdown()  # the device goes away; it comes back unable to send
    r.tick(1000)
    r.flush()
    assert r.mode is Mode.FAULT and "bus" in r.status()["faults"]
    # reopened at once, then after 0.1, 0.2, 0.4 s of backoff (reconnect_initial_s 0.1)
    assert 3 <= len(opens) - 1 <= 5, opens
    assert not r.loop.bus.proven
    r.close()


def first_open_wrapped(wrapper: type) -> Callable[[BusConfig], can.BusABC]:
    """An opener whose first bus is wrapped in ``wrapper`` (a faulty device), later ones not."""
    opens: list[int] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        bus = open_bus(cfg, LOOP_INPUTS, install_filters=False)
        opens.append(1)
        return wrapper(bus) if len(opens) == 1 else bus

    return opener


def test_sends_failing_in_a_row_take_the_bus_down_while_frames_still_arrive() -> None:
    """Before: every successful receive reset the error streak, so a bus that could not send
    (ENOBUFS: transmit queue full) but still received stayed healthy for ever."""
    r = Rig(opener=first_open_wrapped(_FullQueueBus))
    for _ in range(20):  # the node's frames keep arriving; no valve frame leaves
        r.tick()
        if not r.loop.bus.healthy:
            break
    assert not r.loop.bus.healthy
    assert r.loop.bus.send_failures >= 3 and r.loop.bus.frames_received > 0
    r.close()


class _EverySecondSendFailsBus(_SendDeadBus):
    """Sends alternately fail (ENOBUFS) and go through: never three failures in a row."""

    def __init__(self, inner: can.BusABC) -> None:
        super().__init__(inner)
        self.sends = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sends += 1
        if self.sends % 2 == 0:
            raise can.CanOperationError("Failed to transmit") from OSError(errno.ENOBUFS, "full")
        self._inner.send(msg, timeout)


def test_error_frames_are_a_counted_logged_bus_warning(rig: Rig) -> None:
    """Before: error frames (SocketCAN's bus-off / error-passive reports) were counted inside
    ManagedBus only — no fault level, no status field, no log event."""
    active_rig(rig)
    error = can.Message(is_error_frame=True, arbitration_id=0x040, data=bytes(8))  # BUSOFF
    rig.node.send(error)
    rig.tick()
    s = rig.status()
    assert "bus" in s["faults"] and rig.mode is Mode.LOCAL  # a warning, not a trip
    assert s["fault_counts"]["bus"] == 1
    assert s["can"]["error_frames"] == 1 and "0x40" in s["can"]["last_error"]
    events = [f for e, f in rig.events if e == "bus_errors"]
    assert events and events[-1]["error_frames"] == 1 and events[-1]["new"] == 1
    rig.tick()
    assert "bus" not in rig.status()["faults"]  # gone with the errors
    for _ in range(50):  # more of them: one event a second at most, every one counted
        rig.node.send(error)
        rig.tick()
    assert len([e for e, _ in rig.events if e == "bus_errors"]) == 1
    assert rig.status()["can"]["error_frames"] == 51
    rig.tick(1000)
    last = [f for e, f in rig.events if e == "bus_errors"][-1]
    assert last["error_frames"] == 51 and last["new"] == 50


def test_failed_sends_that_leave_the_bus_up_are_a_counted_bus_warning() -> None:
    """Every second valve command lost (ENOBUFS), never three in a row, so the bus stays up:
    before, nothing but ManagedBus's own counter showed it."""
    r = Rig(opener=first_open_wrapped(_EverySecondSendFailsBus))
    r.until(lambda: r.mode is Mode.STANDBY, 100)
    r.tick(20)
    s = r.status()
    assert r.loop.bus.healthy and r.mode is Mode.STANDBY
    assert s["fault_counts"].get("bus", 0) >= 1 and s["can"]["send_failures"] >= 10
    assert any(e == "bus_errors" for e, _ in r.events)
    r.close()


class _FullQueueBus(_SendDeadBus):
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit") from OSError(errno.ENOBUFS, "full")


class RaisingBus(FlakyBus):
    """ManagedBus whose ``drain`` raises while ``raise_ticks`` > 0 (a bug anywhere in a tick)."""

    raise_ticks = 0

    def drain(self, max_frames: int, into: object = None) -> object:
        if self.raise_ticks:
            self.raise_ticks -= 1
            raise RuntimeError("drain exploded")
        return self._bus.drain(max_frames, into)


def test_exception_anywhere_in_a_tick_is_neutral_and_fault_not_a_dead_loop() -> None:
    r = Rig(bus_wrapper=RaisingBus)
    active_rig(r, 5.0)
    r.flush()
    assert r.valve[-1][0] == 1
    r.bus.raise_ticks = 3
    r.tick()  # raised inside the tick: this tick's valve command is neutral
    r.flush()
    assert r.valve[-1] == (0, 0.0) and r.mode is Mode.FAULT
    r.tick(100)  # the loop keeps ticking, latched
    r.flush()
    assert r.mode is Mode.FAULT and all(v == (0, 0.0) for v in r.valve[-100:])
    assert r.loop.tick_errors == 3 and r.status()["loop"]["tick_errors"] == 3
    assert [e for e, _ in r.events].count("tick_error") == 1  # at most one a second
    r.bus.raise_ticks = 0
    for _ in range(25):  # an error every 10th tick for 0.25 s: counted, not logged each time
        r.bus.raise_ticks = 1
        r.tick(10)
    assert r.loop.tick_errors == 28
    assert [e for e, _ in r.events].count("tick_error") == 1
    r.tick(1000)
    r.bus.raise_ticks = 1
    r.tick()
    assert [f["tick_errors"] for e, f in r.events if e == "tick_error"] == [1, 29]
    r.tick()  # a clean tick: the `internal` fault's cause is gone
    assert r.request("reset").accepted
    active_rig(r)
    r.close()


def test_an_exception_in_a_tick_is_the_internal_fault_on_can_and_in_finctl() -> None:
    """Before: FAULT latched with no fault bit on CAN and no name in status/faults."""
    from fincontroller.faults import FAULT_MASK, mask_to_faults

    r = Rig(bus_wrapper=RaisingBus)
    active_rig(r)
    r.bus.raise_ticks = 1
    r.tick()
    assert r.mode is Mode.FAULT
    r.tick(20)
    r.flush()
    active = r.status_frames[-1]["ActiveFaults"]
    assert active == FAULT_MASK["internal"] == 1 << 15, mask_to_faults(int(active))
    s = r.status()
    assert s["faults"] == ["internal"] and s["fault_counts"] == {"internal": 1}
    assert "internal" in finctl.format_status(s)
    detail = r.loop.faults_detail()["faults"]["internal"]
    assert detail["latched"] and detail["trips"] == 1 and detail["first_seen_s"] is not None
    row = [
        ln for ln in finctl.format_faults(r.loop.faults_detail()).splitlines() if "internal" in ln
    ]
    assert row and row[0].split()[-1] == "yes", row  # latched
    # only a reset clears it: refused in the tick right after an error, then accepted
    r.bus.raise_ticks = 1
    r.tick()
    refused = r.request("reset")
    assert not refused.accepted and "internal" in refused.reason
    assert r.request("reset").accepted and r.mode is Mode.STANDBY
    r.tick(20)
    r.flush()
    assert r.status_frames[-1]["ActiveFaults"] == 0 and r.status()["faults"] == []
    assert r.status()["fault_counts"] == {"internal": 2}
    r.close()


def test_an_exception_while_publishing_status_leaves_the_status_board_readable() -> None:
    """Before: the board's sequence count stayed odd ('writer active') after a raise inside
    the publish, and every status() afterwards failed (no consistent read)."""
    r = Rig()
    r.tick(50)
    loop = r.loop
    bits = loop.sup.bits
    calls = []

    def bits_raising_once() -> int:
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("injected")
        return bits()

    loop.sup.bits = bits_raising_once
    r.tick()
    assert loop.tick_errors == 1 and loop.board.seq % 2 == 0
    r.tick(20)
    s = r.status()  # raised RuntimeError before the fix
    assert s["mode"] == "FAULT" and s["faults"] == ["internal"]
    r.close()


class StubLaw:
    """A fin law whose solver failures and output a test controls."""

    name = "stub"

    def __init__(self, ts_s: float) -> None:
        self.ts_s = ts_s
        self.telemetry = FinLoopTelemetry()
        self.output = 0.0
        self.failures = 0

    def reset(
        self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
    ) -> None:
        self.telemetry.qp_failures_in_row = 0

    def skip(self, command_rad: float) -> None:
        pass

    def step(self, command_rad: float, fin_angle_rad: float, swash_angle_rad: float) -> float:
        self.telemetry.qp_failures_in_row = self.failures
        if self.failures:
            self.telemetry.qp_fallbacks += 1
        return self.output


def stub_rig(law_cls: type[StubLaw] = StubLaw) -> tuple[Rig, StubLaw]:
    """A loop rig whose fin servo runs a ``law_cls`` law (and the configured swashplate PD)."""
    base = Rig()
    ccfg = controller_config(base.cfg)
    base.close()
    law = law_cls(ccfg.fin_loop_period_s)
    r = Rig(servo=FinServo(law, swash_pd_from_config(ccfg)))
    return r, law


class ObservingStub(StubLaw):
    """An observing law (as the MPC's ESO at the base tick) that records what it is given."""

    observer_substeps = 5

    def __init__(self, ts_s: float) -> None:
        super().__init__(ts_s)
        self.seen: list[tuple[str, float, bool]] = []

    def step(
        self,
        command_rad: float,
        fin_angle_rad: float,
        swash_angle_rad: float,
        fin_fresh: bool = True,
    ) -> float:
        self.seen.append(("step", fin_angle_rad, fin_fresh))
        return super().step(command_rad, fin_angle_rad, swash_angle_rad)

    def observe(self, fin_angle_rad: float, swash_angle_rad: float, fin_fresh: bool = True) -> None:
        assert math.isfinite(swash_angle_rad)
        self.seen.append(("observe", fin_angle_rad, fin_fresh))


def test_an_observer_is_told_which_fin_samples_are_held() -> None:
    """An observing law (the MPC's ESO at the base tick) is told on every tick, the fin steps
    included, whether a new fin frame arrived (``fin_fresh``): a tick without one gets the
    held value flagged, so that its sub-step is predicted, not corrected on it. The
    swashplate sample is passed on every tick."""

    r, law = stub_rig(ObservingStub)
    assert isinstance(law, ObservingStub)
    active_rig(r)
    seen = law.seen
    r.until(lambda: r.servo.fin_step_due, 10)
    i = len(seen)
    r.tick()  # the fin step; the next tick is one in between
    r.script.send_fin = False
    r.tick()
    r.script.send_fin = True
    r.tick()
    (k1, f1, n1), (k2, f2, n2), (k3, f3, n3) = seen[i : i + 3]
    assert (k1, k2, k3) == ("step", "observe", "observe")
    assert (n1, n2, n3) == (True, False, True)
    assert f2 == f1 and math.isfinite(f3)  # the held value, flagged
    r.until(lambda: r.servo.fin_step_due, 10)
    i = len(seen)
    r.script.send_fin = False
    r.tick()  # a fin step without a new fin frame
    r.script.send_fin = True
    r.tick()
    (k4, f4, n4), (k5, _, n5) = seen[i : i + 2]
    assert (k4, n4) == ("step", False) and f4 == seen[i - 1][1]  # held on the fin step too
    assert (k5, n5) == ("observe", True)
    assert r.mode is Mode.LOCAL and r.status()["faults"] == []  # missing frames are no fault
    r.close()


def test_an_implausible_fin_sample_is_held_from_the_law() -> None:
    """Before: a CRC-valid spike (here 30° from a fin at 0°) went into the MPC's observer
    and moved the fin by 0.12° (swashplate 4.9°). Now the law gets the last plausible
    sample, flagged as held, as on a tick without a frame; the spike is counted."""
    r, law = stub_rig(ObservingStub)
    active_rig(r)
    seen = law.seen
    i = len(seen)
    r.script.fin_override_deg = 30.0
    r.tick()
    r.script.fin_override_deg = None
    r.tick(3)  # back near the last plausible sample: fine again
    (_, f1, n1), (_, f2, n2), (_, f3, n3), (_, _, n4) = seen[i : i + 4]
    assert (n1, n2, n3, n4) == (False, True, True, True)
    assert f1 == seen[i - 1][1] and abs(f1) < 0.01 and abs(f2) < 0.01 and abs(f3) < 0.01
    assert r.status()["fault_counts"]["fin_out_of_range"] == 1 and r.mode is Mode.LOCAL
    # a lasting shift (a sensor re-zeroed by 1°): held, judged against the last plausible
    # sample, so three in a row trip (before: one sample held, then the shift was followed)
    i = len(seen)
    r.script.fin_override_deg = 1.0
    trip_and_check(r, "fin_out_of_range", 3)
    assert all(not n and abs(f) < 0.01 for _, f, n in seen[i:])
    r.close()


def test_solver_failure_streak() -> None:
    r, law = stub_rig()
    active_rig(r)
    law.failures = 1
    r.tick(10)
    assert "solver" in r.status()["faults"] and r.mode is Mode.LOCAL  # warning
    law.failures = 5
    trip_and_check(r, "solver", 10)
    law.failures = 0
    assert r.request("reset").accepted  # not running in FAULT: the streak is no cause
    r.close()


def test_non_finite_output() -> None:
    r, law = stub_rig()
    active_rig(r)
    law.output = math.nan
    trip_and_check(r, "non_finite", 10)
    assert r.request("reset").accepted  # the servo is not running in FAULT: no NaN now
    law.output = 0.0
    active_rig(r)  # and it runs again, finite
    r.close()


@pytest.mark.parametrize("field", ["planned_reference_rad", "disturbance_estimate"])
def test_non_finite_telemetry_trips_and_never_kills_the_loop(field: str) -> None:
    """A NaN in the law's telemetry is a non_finite trip, not a crash in the status frame.
    (The disturbance estimate goes out in ControllerDiagnostics; before, only the planned
    reference was tested: dropping the estimate's check passed.)"""
    r, law = stub_rig()
    active_rig(r)
    setattr(law.telemetry, field, math.nan)  # the output itself stays finite
    trip_and_check(r, "non_finite", 10)
    r.tick(200)  # status frames keep going out (they used to raise on the NaN)
    assert r.mode is Mode.FAULT
    setattr(law.telemetry, field, 0.0)
    assert r.request("reset").accepted
    r.close()


def test_an_observer_reset_in_the_law_is_a_non_finite_trip() -> None:
    """The law recovers from a non-finite estimate by itself; the loop still trips on it."""
    r, law = stub_rig()
    active_rig(r)
    law.telemetry.estimator_resets += 1  # as EsoMpcLaw does when its ESO went non-finite
    trip_and_check(r, "non_finite", 10)
    assert r.request("reset").accepted
    active_rig(r)  # the count does not move any more: no new trip
    r.close()


def test_the_fin_laws_counts_are_in_the_status() -> None:
    """Solver fallbacks, estimator resets and rejected inputs of the law reach ``status``
    (and the text of ``finctl status``). A new estimator reset is also a non_finite trip
    (see the test above), so the counts are read in FAULT: they are published in any mode."""

    r, law = stub_rig()
    active_rig(r)
    assert r.status()["fin_law"] == {
        "solver_fallbacks": 0,
        "estimator_resets": 0,
        "rejected_inputs": 0,
    }
    law.telemetry.qp_fallbacks = 3
    law.telemetry.estimator_resets = 2
    law.telemetry.rejected_inputs = 1
    r.tick(5)
    s = r.status()
    assert s["fin_law"] == {
        "solver_fallbacks": 3,
        "estimator_resets": 2,
        "rejected_inputs": 1,
    }
    assert s["mode"] == "FAULT" and "non_finite" in s["faults"]
    text = finctl.format_status(s)
    assert "solver fallbacks 3, estimator resets 2, rejected inputs 1" in text
    r.close()


class RaisingLaw(StubLaw):
    def step(self, command_rad: float, fin_angle_rad: float, swash_angle_rad: float) -> float:
        if self.failures:
            raise RuntimeError("solver exploded")
        return super().step(command_rad, fin_angle_rad, swash_angle_rad)


def test_law_exception_trips_in_the_same_tick_and_the_loop_keeps_running() -> None:
    r, law = stub_rig(RaisingLaw)
    active_rig(r)
    law.failures = 1
    trip_and_check(r, "non_finite", 10)
    assert r.loop.servo_errors == 1
    assert any(e == "servo_error" and "solver exploded" in f["error"] for e, f in r.events)
    r.tick(100)
    assert r.mode is Mode.FAULT  # latched; the loop is still ticking
    assert r.request("reset").accepted  # the servo does not run in FAULT: no cause now
    law.failures = 0
    active_rig(r)
    r.close()


def test_overrun_streak(rig: Rig) -> None:
    active_rig(rig)
    rig.clock.lag_ns = (
        1_200_000  # every wake-up 1.2 ms late: each tick ends after the next deadline
    )
    rig.tick(1)
    assert rig.loop.overruns >= 1
    trip_and_check(rig, "overrun", 10)
    rig.clock.lag_ns = 0
    rig.tick(3)
    assert rig.status()["loop"]["overruns"] >= 5
    assert rig.request("reset").accepted


def test_missed_ticks_and_late_fin_steps_are_counted() -> None:
    """A wake-up 3.5 ms late misses the three deadlines it slept through (counted, skipped,
    not run late: the tick runs for the newest passed deadline); wake-ups 6 ms late make fin
    steps end beyond their 5 ms period. Before, no test read either counter (removing the
    increments passed), and the stale tick ran late with the next one right after it."""
    r = Rig(["supervision.overrun_trip_streak=1000"])
    active_rig(r, 5.0)
    r.until(lambda: r.servo.fin_step_due, 10)
    r.tick()  # the fin step; the next tick is phase 1 of 5
    before = r.status()["loop"]
    r.clock.lag_ns = 3_500_000  # skips phases 1, 2, 3: no fin-step deadline among them
    r.tick(1)
    r.clock.lag_ns = 0
    r.tick(2)
    mid = r.status()["loop"]
    assert mid["missed_ticks"] - before["missed_ticks"] == 3
    assert mid["fin_deadline_misses"] == before["fin_deadline_misses"] == 0
    r.clock.lag_ns = 6_000_000
    r.tick(10)  # at least one fin step among them
    r.clock.lag_ns = 0
    r.tick(2)
    assert r.status()["loop"]["fin_deadline_misses"] >= 1
    r.close()


def stall_in_the_sleep(rig: Rig, ms: int) -> None:
    """The next sleep oversleeps by ``ms`` while the sensor node keeps sending (one node
    step per ms: its frames queue up as on a real bus)."""
    armed = [True]

    def hook(deadline: int) -> None:
        if armed[0]:
            armed[0] = False
            for _ in range(ms):
                rig._node(deadline)
            rig.clock.now_ns += ms * 1_000_000

    rig.clock.hooks.insert(0, hook)


def test_after_a_stall_only_the_newest_deadline_runs() -> None:
    """Before: after a 20 ms oversleep the stale deadline's tick ran 19 ms late and the
    newest one at once after it, two ticks 0 ns apart (each a full period to the PD)."""
    r = Rig()
    active_rig(r, 5.0)
    starts: list[tuple[int, int | None]] = []
    step = r.loop.step

    def traced(now: int, deadline: int | None = None) -> None:
        starts.append((now, deadline))
        step(now, deadline)

    r.loop.step = traced  # type: ignore[method-assign]
    before = r.status()["loop"]
    r.tick()
    stall_in_the_sleep(r, 20)
    r.tick(3)
    after = r.status()["loop"]
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(starts)]
    assert gaps == [20_000_000, 1_000_000, 1_000_000]  # the stale ticks did not run
    assert all(now == deadline for now, deadline in starts)  # each on its (newest) deadline
    assert after["missed_ticks"] - before["missed_ticks"] == 19
    assert after["overruns"] - before["overruns"] == 1
    # 19 skipped base deadlines hold 3 or 4 fin-step deadlines (by phase): all counted
    assert after["fin_deadline_misses"] - before["fin_deadline_misses"] in (3, 4)
    r.close()


def test_after_a_stall_the_valve_gets_no_derivative_kick() -> None:
    """The PD takes the gap as its time step. Before, a 40 ms stall in a 20° move divided the
    error's change over 40 ms by 1 ms: a derivative term of −40.6 mA (the current limit is
    10 mA), against −2.3 mA with the real time step."""
    r = Rig()
    active_rig(r)
    assert r.request("setpoint", 20.0 * DEG).accepted
    r.tick(30)
    pd = r.servo.pd
    stall_in_the_sleep(r, 40)
    e_before = pd._e_prev
    r.tick()
    gap_s = 40 * 1e-3
    g = pd.gains
    slope = (pd._e_prev - e_before) / gap_s
    assert abs(pd._d) <= abs(g.kd_a_s_per_rad * slope) + 1e-4  # no more than the real rate
    assert abs(pd._d) < 0.005
    r.close()


def test_after_a_stall_the_swash_zero_safe_state_gets_no_derivative_kick() -> None:
    """The safe state's PD (STANDBY with ``swash_zero``) takes the gap too. Before, a 40 ms
    stall gave it a 55 mA derivative term: full reverse valve, +10 mA for −10."""
    r = Rig(["supervision.safe_state=swash_zero"])
    active_rig(r)
    assert r.request("setpoint", 30.0 * DEG).accepted
    r.tick(100)
    assert r.request("mode", Mode.STANDBY).accepted
    r.tick(3)
    stall_in_the_sleep(r, 40)
    r.tick()
    r.flush()
    assert abs(r.servo.pd._d) < 0.004 and r.valve[-1] == (1, -10.0)
    r.close()


def test_a_tick_that_overslept_and_ran_long_is_one_overrun() -> None:
    """Before: +2 a tick (the oversleep and the long run), so the 5-in-a-row trip came after
    3 ticks."""
    r = Rig()
    active_rig(r, 5.0)
    step = r.loop.step

    def slow(now: int, deadline: int | None = None) -> None:
        step(now, deadline)
        r.clock.now_ns += 1_200_000

    r.loop.step = slow  # type: ignore[method-assign]
    r.clock.lag_ns = 1_500_000
    counts = []
    for _ in range(6):
        before = r.loop.overruns
        r.tick()
        counts.append(r.loop.overruns - before)
        if r.mode is Mode.FAULT:
            break
    assert counts == [1, 1, 1, 1, 1] and r.mode is Mode.FAULT
    r.close()


def test_no_bus_errors_events_while_the_bus_is_down() -> None:
    """Down, the bus fault tells; before, a bus_errors event a second counted the down bus's
    refused sends."""
    r = Rig()
    active_rig(r)
    r.loop.bus.bus.shutdown()  # the device goes away (no reconnect worker here)
    r.tick(3000)
    assert not r.loop.bus.healthy and r.mode is Mode.FAULT
    assert len([e for e, _ in r.events if e == "bus_errors"]) <= 1  # the error that took it down
    r.close()


def test_after_a_stall_the_law_gets_the_newest_sample_not_the_backlog() -> None:
    """Before: after a 300 ms stall the ~660 queued frames were read 64 a tick, oldest first,
    each stamped with the reading tick: the law ran for 9 ticks on samples up to 15° old."""
    r = Rig()
    active_rig(r)
    assert r.request("setpoint", 30.0 * DEG).accepted
    r.tick(20)
    stall_in_the_sleep(r, 300)
    r.tick()
    sent = r.plant.fin  # the plant moved on in the stall; its newest frame is this angle
    assert r.loop.fin_rad == pytest.approx(sent, abs=0.01 * DEG)
    assert r.bus.drain(64) == []  # nothing left over
    r.close()


def test_every_fault_name_is_covered_above() -> None:
    """Every fault is tripped by a test of this module through ``trip_and_check`` (named in
    the call, or in the parametrize list of a test that calls it), except ``internal``,
    whose trip is checked by the two tests named below. Before: a name anywhere in the
    source counted, a negative assertion (``"over_travel" not in …``) included."""
    import ast
    import inspect
    import sys

    tree = ast.parse(inspect.getsource(sys.modules[__name__]))
    tripped: set[str] = set()
    tests = {f.name: f for f in tree.body if isinstance(f, ast.FunctionDef)}
    for fn in tests.values():
        calls = [
            c
            for c in ast.walk(fn)
            if isinstance(c, ast.Call) and getattr(c.func, "id", "") == "trip_and_check"
        ]
        for call in calls:
            arg = call.args[1]
            if isinstance(arg, ast.Constant):
                tripped.add(arg.value)
            else:  # a parameter: the string constants of the test's parametrize lists
                for dec in fn.decorator_list:
                    tripped |= {
                        n.value
                        for n in ast.walk(dec)
                        if isinstance(n, ast.Constant) and n.value in FAULT_BITS
                    }
    internal = {
        "test_exception_anywhere_in_a_tick_is_neutral_and_fault_not_a_dead_loop",
        "test_an_exception_in_a_tick_is_the_internal_fault_on_can_and_in_finctl",
    }
    assert internal <= set(tests)
    assert set(FAULT_BITS) - tripped == {"internal"}, set(FAULT_BITS) - tripped


# -- modes through the loop -------------------------------------------------------------


def ccu_rig() -> Rig:
    r = Rig()
    r.script.send_ccu = True
    r.to_standby()
    r.tick(20)
    return r


def test_a_held_ccu_request_does_not_engage_after_a_restart() -> None:
    """The first CCU frame after start only primes the edge detector.

    Before: a CCU still sending ModeRequest=CONVENTIONAL from before a daemon restart engaged
    the fin when its first frame happened to arrive after INIT ended (HPU and CCU frames have
    independent phases), and not when it arrived during INIT.
    """
    r = Rig()
    r.to_standby()  # INIT over before the first CCU frame arrives
    r.script.send_ccu = True
    r.script.ccu_mode = int(Mode.CONVENTIONAL)  # held across the restart
    r.script.ccu_command_deg = 5.0
    r.tick(50)
    assert r.mode is Mode.STANDBY
    ccu_request_anew(r, Mode.CONVENTIONAL)  # a new request acts
    assert r.mode is Mode.CONVENTIONAL
    r.close()


def ccu_request_anew(r: Rig, mode: Mode) -> None:
    """The CCU asks for ``mode`` as a new request (edge-triggered): 0 for 20 ms, then it."""
    r.script.ccu_mode = 0
    r.tick(20)
    r.script.ccu_mode = int(mode)
    r.tick(20)


def test_conventional_tracks_ccu_with_speed_limit() -> None:
    r = ccu_rig()
    r.script.ship_speed_kn = 18.0
    r.script.ccu_command_deg = 30.0
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.CONVENTIONAL
    s = r.status()
    assert s["command_deg"] == pytest.approx(22.0, abs=1e-6)  # limit at 18 kn
    r.script.ship_speed_kn = 0.0
    r.tick(20)
    assert r.status()["command_deg"] == pytest.approx(30.0, abs=1e-6)
    r.script.ccu_command_deg = -10.0
    r.tick(20)
    assert r.status()["command_deg"] == pytest.approx(-10.0, abs=0.01)
    r.close()


def test_zero_speed_needs_low_speed_and_allows_43() -> None:
    r = ccu_rig()
    r.script.ship_speed_kn = 10.0
    r.script.ccu_mode = int(Mode.ZERO_SPEED)
    r.tick(20)
    assert r.mode is Mode.STANDBY
    ev = [f for e, f in r.events if e == "ccu_mode_request"]
    assert ev and not ev[-1]["accepted"] and "ship speed" in ev[-1]["reason"]
    r.script.ship_speed_kn = 0.0
    r.script.ccu_mode = 0  # edge-triggered: withdraw, then ask again
    r.tick(20)
    r.script.ccu_mode = int(Mode.ZERO_SPEED)
    r.script.ccu_command_deg = 45.0
    r.tick(20)
    assert r.mode is Mode.ZERO_SPEED
    assert r.status()["command_deg"] == pytest.approx(43.0)
    # the ship speeds up beyond zero_speed_max_kn: the conventional table's limit applies
    # as well (22° at 18 kn), as docs/operator.md says (before: no test held it)
    r.script.ship_speed_kn = 18.0
    r.tick(20)
    assert r.mode is Mode.ZERO_SPEED
    assert r.status()["command_deg"] == pytest.approx(22.0)
    assert r.status()["limit_deg"] == pytest.approx(22.0)
    r.close()


@pytest.mark.parametrize(
    ("signal", "beyond"),
    [("FinAngleCommand", +1), ("FinAngleCommand", -1), ("ModeRequest", +1), ("ShipSpeed", +1)],
)
def test_a_ccu_frame_beyond_the_dbc_range_is_counted_and_not_used(signal: str, beyond: int) -> None:
    """Good CRC and counter, one signal one LSB beyond its DBC range (e.g. 60.002°, mode
    5, 40.01 kn): the whole frame is dropped and counted; the last good command stays. Go
    on sending such frames and the CCU times out: the fin parks (before: 65° was taken as
    the command, mode 5..15 ignored silently, any ship speed up to 655 kn accepted)."""
    r = ccu_rig()
    r.script.ccu_command_deg = 10.0
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.CONVENTIONAL
    sl = next(x for x in r.node_codec.layout("CcuCommand").signals if x.name == signal)
    raw = sl.raw_range[1] + 1 if beyond > 0 else sl.raw_range[0] - 1
    before = r.status()["e2e_errors"]
    r.script.raw_signal["CcuCommand"] = (signal, raw, 1)
    r.tick(20)
    s = r.status()
    assert s["e2e_errors"] == before + 1
    assert s["e2e_errors_by_frame"]["CcuCommand"] == 1  # named by frame
    assert s["e2e_errors_by_frame"]["FinAngleSensor"] == 0
    assert r.mode is Mode.CONVENTIONAL and s["ccu"]["fresh"]
    assert s["ccu"]["command_deg"] == pytest.approx(10.0, abs=0.01)
    r.script.raw_signal["CcuCommand"] = (signal, raw, 1000)
    r.tick(120)
    s = r.status()
    assert r.mode is Mode.PARK and s["ccu"]["lost"] == 1
    assert s["e2e_errors"] >= before + 12
    r.close()


def test_ccu_lost_while_following_parks() -> None:
    r = ccu_rig()
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.CONVENTIONAL
    r.script.send_ccu = False
    r.tick(120)
    assert r.mode is Mode.PARK
    assert r.status()["ccu"]["lost"] == 1 and r.status()["command_deg"] == 0.0
    r.close()


def test_a_ccu_whose_heartbeat_reports_a_fault_is_not_followed() -> None:
    """Before: CcuHeartbeat was filtered away unread; a CCU reporting FAULT (or STOPPING)
    kept steering the fin in CONVENTIONAL."""
    from fincontroller.runtime.loop import NODE_FAULT, NODE_OPERATIONAL, NODE_STOPPING

    r = ccu_rig()
    r.script.ccu_node_state = NODE_OPERATIONAL
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.script.ccu_command_deg = 5.0
    r.tick(120)
    assert r.mode is Mode.CONVENTIONAL and r.status()["ccu"]["node_state"] == "OPERATIONAL"
    r.script.ccu_node_state = NODE_FAULT
    r.until(lambda: r.mode is not Mode.CONVENTIONAL, 101)  # with its next heartbeat
    s = r.status()
    assert r.mode is Mode.PARK and s["ccu"]["node_state"] == "FAULT" and s["ccu"]["lost"] == 1
    lost = [f for e, f in r.events if e == "ccu_lost"]
    assert lost[-1]["reason"] == "the CCU's heartbeat reports a fault"
    # asked for again while it still reports the fault: refused, with that reason
    r.script.ccu_mode = 0
    r.tick(20)
    refused = r.status()["refused_requests"]
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.PARK and r.status()["refused_requests"] == refused + 1
    # STOPPING counts as well; OPERATIONAL again: followed again on a new request
    r.script.ccu_node_state = NODE_STOPPING
    r.tick(120)
    assert r.status()["ccu"]["node_state"] == "STOPPING"
    r.script.ccu_node_state = NODE_OPERATIONAL
    r.tick(120)
    ccu_request_anew(r, Mode.CONVENTIONAL)
    assert r.mode is Mode.CONVENTIONAL
    r.close()


def test_a_request_sent_with_the_ccus_recovery_heartbeat_is_judged_on_it() -> None:
    """The command (0x040) is queued ahead of the heartbeat (0x701) it was sent with. Before,
    it was judged on the stale FAULT state and, edge-triggered, never tried again."""
    from fincontroller.runtime.loop import NODE_FAULT, NODE_OPERATIONAL

    r = ccu_rig()
    r.script.ccu_command_deg = 5.0
    r.script.ccu_node_state = NODE_FAULT
    r.tick(150)
    while r.k % 100:  # the next node step sends command and heartbeat together
        r.tick()
    r.script.ccu_node_state = NODE_OPERATIONAL  # recovered, and asks in the same cycle
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.CONVENTIONAL
    r.close()


def test_a_stale_fault_heartbeat_says_nothing() -> None:
    """Before: the last heartbeat's FAULT held for ever after the heartbeat stopped, so the
    CCU's requests stayed refused although it is then judged by its commands alone."""
    from fincontroller.runtime.loop import NODE_FAULT

    r = ccu_rig()
    r.script.ccu_node_state = NODE_FAULT
    r.tick(150)
    assert r.status()["ccu"]["node_state"] == "FAULT"
    r.script.ccu_node_state = None  # the heartbeat stops; the commands go on
    r.tick(300)
    assert r.status()["ccu"]["node_state"] is None
    r.script.ccu_mode = int(Mode.CONVENTIONAL)
    r.tick(20)
    assert r.mode is Mode.CONVENTIONAL
    r.close()


@pytest.mark.parametrize(("cycles", "timeout_ms"), [(2, 300), (200, 300), (500, 500)])
def test_the_ccu_heartbeat_timeout_is_three_cycles_or_the_fin_sensors(
    cycles: int, timeout_ms: int
) -> None:
    """Before: ``sensor_timeout_cycles`` × 100 ms, i.e. 20 s under deploy/hil.yaml's 200
    cycles (meant for the 1 ms sensors): a CCU's FAULT heartbeat counted 20 s after it."""
    r = Rig([f"supervision.sensor_timeout_cycles={cycles}"])
    assert r.loop._ccu_hb_timeout_ns == timeout_ms * 1_000_000
    r.close()


def test_ccu_ignored_under_local_authority_and_ccu_reset() -> None:
    r = ccu_rig()
    assert r.request("authority", Authority.LOCAL).accepted
    r.script.ccu_mode = int(Mode.PARK)
    r.tick(20)
    assert r.mode is Mode.STANDBY
    assert r.status()["ccu"]["ignored"] == 1
    assert r.request("authority", Authority.REMOTE).accepted
    r.script.ccu_mode = 0
    r.tick(20)
    r.script.ccu_mode = int(Mode.PARK)
    r.tick(20)
    assert r.mode is Mode.PARK
    # a trip, then the CCU resets it (rising edge) once the cause is gone
    r.script.fin_override_deg = 44.6
    r.until(lambda: r.mode is Mode.FAULT, 5)
    r.script.fin_override_deg = None
    r.tick(5)
    r.script.ccu_reset = 1
    r.tick(20)
    assert r.mode is Mode.STANDBY
    r.close()


def test_a_ccu_holding_fault_reset_does_not_clear_a_fault_once_its_cause_goes() -> None:
    """FaultReset acts on its rising edge only: a CCU that keeps sending 1 from while the
    cause is present must not clear the latch by itself once the cause is gone (a mutation
    review found no test telling edge from level here)."""
    r = ccu_rig()
    r.script.ccu_mode = int(Mode.PARK)
    r.tick(20)
    assert r.mode is Mode.PARK
    r.script.fin_override_deg = 44.6
    r.until(lambda: r.mode is Mode.FAULT, 5)
    r.script.ccu_reset = 1  # while the cause is present: refused
    r.tick(20)
    r.script.fin_override_deg = None  # the cause goes; the CCU still holds 1
    r.tick(50)
    assert r.mode is Mode.FAULT
    r.script.ccu_reset = 0
    r.tick(20)
    r.script.ccu_reset = 1  # a new rising edge
    r.tick(20)
    assert r.mode is Mode.STANDBY
    r.close()


def test_local_setpoint_tracking_and_refusals(rig: Rig) -> None:
    rig.to_standby()
    refused = rig.status()["refused_requests"]
    r = rig.request("setpoint", 5 * DEG)
    assert not r.accepted and "LOCAL mode" in r.reason
    r = rig.request("mode", Mode.LOCAL)
    assert not r.accepted and "REMOTE" in r.reason
    active_rig(rig, 15.0)
    assert rig.status()["limit_deg"] == pytest.approx(43.0)
    r = rig.request("setpoint", 50 * DEG)
    assert not r.accepted and "limit" in r.reason
    # every refusal counts (before: the two setpoint refusals did not)
    assert rig.status()["refused_requests"] == refused + 3
    rig.tick(2000)
    s = rig.status()
    assert s["fin_angle_deg"] == pytest.approx(15.0, abs=0.5)
    assert s["faults"] == []
    assert rig.request("mode", Mode.PARK).accepted
    rig.tick(2000)
    assert rig.status()["fin_angle_deg"] == pytest.approx(0.0, abs=0.5)
    rig.flush()
    assert rig.valve[-1][0] == 1  # PARK drives the valve
    assert rig.request("mode", Mode.STANDBY).accepted
    rig.tick()
    assert rig.status()["limit_deg"] == 0.0  # no command in STANDBY (before: PARK's 43°)


def move_plant_fin(rig: Rig, deg: float, deg_per_tick: float = 0.1) -> None:
    """Push the stand-in plant's fin to ``deg`` at 100°/s, a tick a step (a jump would be
    an implausible fin sample: fin_out_of_range)."""
    target = deg * DEG
    while rig.plant.fin != target:
        step = deg_per_tick * DEG
        rig.plant.fin = max(rig.plant.fin - step, min(rig.plant.fin + step, target))
        rig.tick()


def test_bumpless_entry_to_local_starts_at_the_fin(rig: Rig) -> None:
    rig.to_standby()
    move_plant_fin(rig, 7.0)
    rig.tick(5)
    rig.request("authority", Authority.LOCAL)
    assert rig.request("mode", Mode.LOCAL).accepted
    assert rig.loop.setpoint_rad == pytest.approx(7.0 * DEG, abs=0.01)


def test_a_servo_start_gets_the_fins_rate_from_its_samples(rig: Rig, monkeypatch) -> None:
    """Entering an active mode while the fin moves (e.g. after a short STANDBY with the
    swashplate still out) starts the servo with the fin's rate (tests/sim/test_restart.py:
    started at rest the MPC overshot by 7 %); from rest, with rate 0."""
    calls: list[tuple[float, float, float]] = []
    reset = FinServo.reset

    def recording(self, fin, swash, rate=0.0):
        calls.append((fin, swash, rate))
        reset(self, fin, swash, rate)

    monkeypatch.setattr(FinServo, "reset", recording)
    rig.to_standby()
    assert rig.request("authority", Authority.LOCAL).accepted
    assert rig.request("mode", Mode.PARK).accepted
    assert calls[-1][2] == 0.0  # at rest
    assert rig.request("mode", Mode.STANDBY).accepted
    for _ in range(50):  # the fin moves at 40°/s
        rig.plant.fin += 0.04 * DEG
        rig.tick()
    from fincontroller.runtime.loop import Request

    rig.loop.submit(Request("mode", Mode.LOCAL))
    rig.plant.fin += 0.04 * DEG
    rig.tick()
    assert rig.mode is Mode.LOCAL
    assert calls[-1][2] == pytest.approx(40.0 * DEG, rel=0.02)


def test_a_servo_start_on_a_still_noisy_fin_gets_rate_0(rig: Rig, monkeypatch) -> None:
    """0.02° of sensor noise on a still fin reads as up to ≈ 3.5°/s over 20 ms (7°/s over
    10 ms): inside the 5°/s deadband, a start from rest stays one (seeds 0–9)."""
    import random

    calls: list[float] = []
    reset = FinServo.reset

    def recording(self, fin, swash, rate=0.0):
        calls.append(rate)
        reset(self, fin, swash, rate)

    monkeypatch.setattr(FinServo, "reset", recording)
    rig.to_standby()
    assert rig.request("authority", Authority.LOCAL).accepted
    for seed in range(10):
        rng = random.Random(seed)
        rig.clock.hooks.insert(
            0, lambda _d, rng=rng: setattr(rig.script, "fin_override_deg", rng.gauss(0.0, 0.02))
        )
        rig.tick(100)
        assert rig.request("mode", Mode.PARK).accepted
        assert rig.request("mode", Mode.STANDBY).accepted
        rig.clock.hooks.pop(0)
    assert len(calls) == 10 and calls == [0.0] * 10


def test_bumpless_entry_to_local_ignores_an_implausible_sample(rig: Rig) -> None:
    """One CRC-valid but implausible fin frame (0° → 30° in 1 ms) in the tick LOCAL is
    entered: the set-point starts from the last plausible sample. Before, that frame's 30°
    became the set-point and the fin was driven there, with no fault left behind."""
    from fincontroller.runtime.loop import Request

    rig.to_standby()
    assert rig.request("authority", Authority.LOCAL).accepted
    rig.tick(200)
    rig.script.fin_override_deg = 30.0
    req = rig.loop.submit(Request("mode", Mode.LOCAL))
    rig.tick()
    rig.script.fin_override_deg = None
    assert req.accepted and rig.mode is Mode.LOCAL
    assert rig.loop.setpoint_rad == pytest.approx(0.0, abs=0.01 * DEG)
    rig.tick(1000)
    assert abs(rig.plant.fin) < 0.1 * DEG


def test_bumpless_entry_to_local_is_within_the_local_limit() -> None:
    rig = Rig(["modes.local_limit_deg=30"])
    rig.to_standby()
    move_plant_fin(rig, 35.0)  # beyond the local limit, inside the travel
    rig.tick(5)
    rig.request("authority", Authority.LOCAL)
    assert rig.request("mode", Mode.LOCAL).accepted
    assert rig.loop.setpoint_rad == pytest.approx(30.0 * DEG)
    rig.close()


def test_unneeded_frames_are_not_decoded(rig: Rig) -> None:
    rig.to_standby()
    import can

    # a corrupt frame under a non-input ID (ControllerStatus) and an unknown ID
    rig.node.send(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
    rig.node.send(can.Message(arbitration_id=0x555, data=bytes(3), is_extended_id=False))
    rig.tick(3)
    assert rig.status()["e2e_errors"] == 0


def test_status_frames_and_status_document(rig: Rig) -> None:
    active_rig(rig, 3.0)
    rig.tick(100)
    rig.flush()
    assert rig.status_frames and rig.status_frames[-1]["Mode"] == int(Mode.LOCAL)
    s = rig.status()
    for key in ("mode", "authority", "fin_angle_deg", "command_deg", "swash_deg", "faults"):
        assert key in s
    assert set(s["loop"]) >= {"lateness_p99_us", "overruns"}
    assert s["authority"] == "LOCAL" and s["command_deg"] == pytest.approx(3.0)


def test_shutdown_sends_neutral(rig: Rig) -> None:
    active_rig(rig, 10.0)
    rig.tick(100)
    rig.flush()
    assert rig.valve[-1][0] == 1
    before = len(rig.valve)
    rig.loop.shutdown()
    rig.flush()
    # three neutral frames, so that one lost frame cannot leave the valve energised
    assert rig.valve[before:] == [(0, 0.0)] * 3
    rig.loop.log.drain(lambda e, f: rig.events.append((e, f)))
    last = rig.events[-1]
    assert last[0] == "loop_stopped" and last[1]["valve_current_a"] == 0.0


def test_lock_step_is_deterministic() -> None:
    traces = []
    for _ in range(2):
        r = Rig()
        active_rig(r, 12.0)
        r.tick(500)
        r.flush()
        traces.append(list(r.valve))
        r.close()
    assert traces[0] == traces[1]


def test_mpc_controller_runs_in_the_loop() -> None:
    r = Rig(["controller.name=mpc"])
    active_rig(r, 0.0)
    assert r.request("setpoint", 20.0 * DEG).accepted
    r.tick(1500)
    s = r.status()
    assert s["controller"] == "mpc" and s["faults"] == []
    assert s["fin_angle_deg"] == pytest.approx(20.0, abs=0.5)
    r.close()


def test_bench_loop_smoke() -> None:
    """The benchmark's plumbing (figures are not judged here: benchmarks print them)."""
    from fincontroller.bench.loop import run_bench

    out = run_bench(1000, 0.3, "pid1", [])
    assert out["ticks"] == 300
    for key in ("lateness_us", "fin_step_us"):
        assert set(out[key]) == {"p50", "p99", "max"}
    assert isinstance(out["overruns"], int)
    assert "STANDBY" in out["modes_seen"]


def test_safe_state_swash_zero_drives_the_swashplate_to_neutral() -> None:
    r = Rig(["supervision.safe_state=swash_zero"])
    active_rig(r, 0.0)
    assert r.request("setpoint", 30.0 * DEG).accepted
    r.tick(100)  # accelerating: the swashplate is well off zero
    assert abs(r.plant.swash) > 5 * DEG
    r.script.fin_override_deg = 44.7  # over-travel trip
    r.until(lambda: r.mode is Mode.FAULT, 5)
    r.flush()
    assert r.valve[-1][0] == 1  # the valve is driven, not left neutral ...
    r.script.fin_override_deg = None
    r.tick(300)
    assert abs(r.plant.swash) < 0.2 * DEG  # ... until the swashplate is at zero
    fin_then = r.plant.fin
    r.tick(500)
    assert abs(r.plant.fin - fin_then) < 0.5 * DEG  # and the fin is held
    # without a trustworthy swashplate sensor: 0 A, driver disabled, at once
    r.script.send_swash = False
    r.tick(3)
    r.flush()
    assert r.valve[-1] == (0, 0.0)
    r.close()


def test_safe_state_valve_neutral_leaves_a_displaced_swashplate() -> None:
    """Why swash_zero exists: with only a neutral valve the pump keeps its displacement."""
    r = Rig()
    active_rig(r, 0.0)
    assert r.request("setpoint", 30.0 * DEG).accepted
    r.tick(100)
    swash = r.plant.swash
    r.script.fin_override_deg = 44.7
    r.until(lambda: r.mode is Mode.FAULT, 5)
    r.script.fin_override_deg = None
    r.tick(300)
    assert r.plant.swash == pytest.approx(swash, abs=0.5 * DEG)


# -- the safe state in the trip tick itself (swash_zero) -----------------------------------


def swash_zero_rig(law_cls: type[StubLaw] = StubLaw, bus_wrapper: object = None) -> tuple:
    overrides = ["supervision.safe_state=swash_zero"]
    base = Rig(overrides)
    ccfg = controller_config(base.cfg)
    base.close()
    law = law_cls(ccfg.fin_loop_period_s)
    servo = FinServo(law, swash_pd_from_config(ccfg))
    r = Rig(overrides, servo=servo, bus_wrapper=bus_wrapper)
    active_rig(r)
    r.plant.swash = 5.0 * DEG  # displaced: the safe state must drive it back
    r.tick(2)
    return r, law


def pd_to_zero_ma(r: Rig) -> float:
    """The swashplate PD to 0° restarted from the measured swashplate (proportional only)."""
    g = r.servo.pd.gains
    i = -g.kp_a_per_rad * r.loop.swash_rad
    return max(-g.current_limit_a, min(g.current_limit_a, i)) * 1000.0


@pytest.mark.parametrize("cause", ["nan_output", "law_raises", "nan_planned", "tick_exception"])
def test_swash_zero_the_trip_tick_already_drives_the_swashplate_to_zero(cause: str) -> None:
    """Before: a non_finite trip (and an exception in the tick) sent the neutral valve in the
    trip tick and the PD output only from the next tick on."""
    r, law = swash_zero_rig(RaisingLaw, RaisingBus)
    if cause == "nan_output":
        law.output = math.nan
    elif cause == "law_raises":
        law.failures = 1
    elif cause == "nan_planned":
        law.telemetry.planned_reference_rad = math.nan
    else:
        r.bus.raise_ticks = 1
    r.until(lambda: r.mode is Mode.FAULT, 10)
    r.flush()
    enable, ma = r.valve[-1]
    assert enable == 1 and ma < 0.0, r.valve[-3:]
    assert ma == pytest.approx(pd_to_zero_ma(r), abs=0.002)
    assert r.loop.valve_a * 1000.0 == pytest.approx(ma, abs=0.002)
    law.output, law.failures, law.telemetry.planned_reference_rad = 0.0, 0, 0.0
    r.tick(300)
    assert abs(r.plant.swash) < 0.2 * DEG and r.mode is Mode.FAULT
    r.close()


def test_swash_zero_is_neutral_while_the_swashplate_sensor_fails_e2e() -> None:
    """The safe state drives the swashplate by its sensor, so not while that sensor's
    frames fail E2E. With a sensor timeout longer than three bad frames (HIL's relaxed
    timeouts) the last good sample is still fresh at the E2E trip: only the E2E check
    keeps the PD from driving on it. Once good frames are back it drives again (the trip
    stays latched)."""
    overrides = ["supervision.safe_state=swash_zero", "supervision.sensor_timeout_cycles=50"]
    base = Rig(overrides)
    ccfg = controller_config(base.cfg)
    base.close()
    r = Rig(overrides, servo=FinServo(StubLaw(ccfg.fin_loop_period_s), swash_pd_from_config(ccfg)))
    active_rig(r)
    r.plant.swash = 5.0 * DEG
    r.tick(2)
    r.script.corrupt_crc["SwashAngleSensor"] = 30
    n = r.until(lambda: r.mode is Mode.FAULT, 10)
    r.tick(20)  # still failing
    r.flush()
    assert "swash_sensor_e2e" in r.status()["faults"] and n <= 4
    assert all(v == (0, 0.0) for v in r.valve[-21:]), r.valve[-21:]
    # good frames again: once fewer than 5 of the last 20 are bad the PD drives the
    # swashplate towards zero
    r.tick(40)
    r.flush()
    assert r.mode is Mode.FAULT and r.valve[-1][0] == 1
    r.close()


def test_swash_zero_a_tick_that_keeps_raising_goes_neutral_once_the_sample_is_stale() -> None:
    """An exception before supervision runs leaves the supervisor's levels as they were: the
    PD must not drive on an old swashplate sample (the freshness is judged from its time)."""
    r, _ = swash_zero_rig(bus_wrapper=RaisingBus)
    r.bus.raise_ticks = 10_000  # every tick raises in drain: no new sample, no supervision
    r.tick()
    r.flush()
    assert r.mode is Mode.FAULT and r.valve[-1][0] == 1  # fresh sample: PD output
    r.tick(10)
    r.flush()
    assert r.valve[-1] == (0, 0.0)  # older than the sensor timeout: neutral
    r.close()


@pytest.mark.parametrize("steps", ["0", "-3", "many"])
def test_bench_step_refuses_a_bad_step_count(
    steps: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from fincontroller.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bench", "step", "--steps", steps])
    assert exc.value.code == 2
    assert "--steps" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["bench", "step", "--horizon", "0"], "mpc.horizon: 0 is outside the range [1, 200]"),
        (["bench", "step", "--set", "mpc.bogus=1"], "mpc.bogus: unknown key"),
        (["bench", "loop", "--seconds", "-1"], "--seconds: must be a positive number"),
        (["bench", "loop", "--seconds", "nan"], "--seconds: must be a positive number"),
        # before: a StatisticsError traceback; --alloc -5 timed one tick silently
        (["bench", "can", "--n", "0"], "--n: must be at least 1, got 0"),
        (["bench", "loop", "--alloc", "-5"], "--alloc: must be at least 1, got -5"),
    ],
)
def test_bench_bad_arguments_are_refused_with_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: --horizon 0 and a bad --set gave a ConfigError traceback (exit 1), and
    --seconds -1 ran one tick."""
    from fincontroller.cli import main

    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


@pytest.mark.parametrize("rate", ["base_tick", "fin_loop"])
def test_bench_step_replays_every_tick_and_checks_every_qp(
    rate: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """The step benchmark's plumbing on the nominal recording (figures are not judged here):
    with the ESO at the base tick the ticks between fin steps go through ``observe`` and are
    timed alone; every QP is checked against the reference, and the two passes agree."""
    from fincontroller.cli import main

    args = ["bench", "step", "--steps", "60", "--source", "nominal", "--backend", "daqp"]
    assert main([*args, "--set", f"mpc.eso.rate={rate}", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 60 and out["qp_fallbacks"] == 0
    assert out["max_abs_diff_vs_reference"] <= 1e-6
    assert out["setpoint_diff_timed_vs_checked"] == 0.0
    if rate == "base_tick":
        assert out["observe_us"]["p50"] > 0.0
    else:
        assert out["observe_us"] is None


def test_bench_step_reports_what_ran_and_no_invented_zeros(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Before: ``--backend proxqp --set mpc.solver.backend=daqp`` ran DAQP and reported
    proxqp (the same for the horizon), and a run that solved no QP printed 0 µs and 0
    iterations for the solves it never made."""
    from fincontroller.cli import main

    args = ["bench", "step", "--steps", "8", "--source", "nominal", "--backend", "proxqp"]
    assert (
        main([*args, "--set", "mpc.solver.backend=daqp", "--set", "mpc.horizon=5", "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["backend"] == "daqp" and out["horizon"] == 5 and out["paced"] is False
    assert out["qp_skipped_fraction"] == 1.0  # at rest before the step: nothing to solve
    assert out["qp_solve_us"] == {"p50": None, "p99": None, "max": None}
    assert out["qp_iterations"] == {"p50": None, "max": None}


def test_bench_step_paced_sleeps_to_the_base_tick_grid(capsys: pytest.CaptureFixture[str]) -> None:
    """``--paced``: every base tick waits for its deadline (1 kHz), outside the timed
    region, as in the service; 30 fin steps of 5 ticks take at least 150 ms."""
    import time as _time

    from fincontroller.cli import main

    args = ["bench", "step", "--steps", "30", "--source", "nominal", "--backend", "daqp"]
    t0 = _time.monotonic()
    assert main([*args, "--paced", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["paced"] is True and out["steps"] == 30
    assert _time.monotonic() - t0 >= 0.15


def test_bench_step_cold_reports_itself_and_is_no_companion_of_paced(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from fincontroller.cli import main

    args = ["bench", "step", "--steps", "10", "--source", "nominal", "--backend", "daqp"]
    assert main([*args, "--cold", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["cold"] is True and out["paced"] is False and out["steps"] == 10
    assert main([*args, "--cold", "--paced", "--json"]) == 2
    assert "--paced and --cold are alternatives" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra", [["--rate-hz", "500"], ["--seconds", "5"], ["--production-limits"], ["--baseline"]]
)
def test_bench_loop_alloc_refuses_the_flags_it_would_ignore(
    extra: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: ``--alloc 200 --rate-hz 500`` ran its 1 kHz count and said nothing."""
    from fincontroller.cli import main

    assert main(["bench", "loop", "--alloc", "10", *extra]) == 2
    assert f"{extra[0]} do not apply" in capsys.readouterr().err


def test_a_stopped_hpu_motor_is_logged_shown_and_refuses_active_modes(rig: Rig) -> None:
    """Before: HpuStatus.MotorRunning and FilterClogged were decoded and ignored (no status
    field, no event; only the follow-up trip 3 s later would have reacted)."""
    active_rig(rig, 5.0)
    hpu = rig.status()["hpu"]
    assert hpu["fresh"] and hpu["motor_running"] and not hpu["filter_clogged"]
    assert hpu["line_pressure_max_mpa"] == 8.0 and hpu["oil_level_pct"] == 80.0
    assert not [e for e, _ in rig.events if e.startswith("hpu_")]  # the healthy first frame
    rig.script.motor_running = False
    rig.script.filter_clogged = True
    rig.tick(40)  # a change counts after three HpuStatus frames
    rig.flush()
    events = [e for e, _ in rig.events]
    assert events.count("hpu_motor_stopped") == 1 and events.count("hpu_filter_clogged") == 1
    hpu = rig.status()["hpu"]
    assert not hpu["motor_running"] and hpu["filter_clogged"]
    assert "motor STOPPED, filter CLOGGED" in finctl.format_status(rig.status())
    assert rig.mode is Mode.LOCAL  # running on: the closed circuit holds the fin
    for target in (Mode.PARK, Mode.STANDBY, Mode.LOCAL):
        d = rig.request("mode", target)
        if target is Mode.STANDBY:
            assert d.accepted
        else:
            assert not d.accepted and "motor stopped" in d.reason
    assert rig.mode is Mode.STANDBY
    rig.script.motor_running = True
    rig.script.filter_clogged = False
    rig.tick(40)
    rig.flush()
    assert [e for e, _ in rig.events].count("hpu_motor_started") == 1
    assert "hpu_filter_clean" in [e for e, _ in rig.events]
    assert rig.request("mode", Mode.LOCAL).accepted


def test_the_hpu_status_is_null_before_its_first_frame() -> None:
    r = Rig()
    r.script.send_hpu = False
    r.tick(5)
    hpu = r.status()["hpu"]
    assert hpu["fresh"] is False and hpu["motor_running"] is None
    assert set(hpu) == {"fresh", *loop_mod.HPU_STATUS_KEYS}
    assert "no HpuStatus received" in finctl.format_status(r.status())
    r.close()


def test_a_chattering_hpu_flag_neither_floods_the_log_nor_flips_the_refusal(rig: Rig) -> None:
    """Before (earlier today): every change of MotorRunning was an event, 99 in a second of
    a flag toggling on every HpuStatus frame, and the refusal of active modes flipped at
    the frame rate. A change counts once it holds for three frames."""
    active_rig(rig)
    flips = iter(range(1_000_000))

    def toggle(_d: object) -> None:
        if next(flips) % 10 == 0:  # the node sends HpuStatus every 10th tick
            rig.script.motor_running = not rig.script.motor_running

    rig.clock.hooks.append(toggle)
    rig.tick(1000)
    rig.flush()
    assert not [e for e, _ in rig.events if e.startswith("hpu_motor")]
    rig.clock.hooks.remove(toggle)
    rig.script.motor_running = False
    rig.tick(25)  # two frames: not yet
    rig.flush()
    assert not [e for e, _ in rig.events if e.startswith("hpu_motor")]
    rig.tick(10)  # the third
    rig.flush()
    assert [e for e, _ in rig.events if e.startswith("hpu_motor")] == ["hpu_motor_stopped"]
    # "in a row" does not span a silence: two frames, 60 ms without HpuStatus, one frame
    flag = rig.loop.hpu_motor
    rig.script.motor_running = True
    rig.until(lambda: flag._streak == 2, 30)
    rig.script.send_hpu = False
    rig.tick(60)
    rig.script.send_hpu = True
    rig.until(lambda: flag._streak == 1, 30)  # before: this frame was the third
    assert flag.value == 0
    rig.until(lambda: flag.value == 1, 40)


def test_a_second_master_commanding_the_valve_is_counted_and_reported(rig: Rig) -> None:
    """ValveCommand frames from another sender (a second controller or a test tool on the
    bus) are never obeyed; before, they were filtered out unseen (the valve driver would
    have got two masters' commands and nobody was told). Counted in status and finctl, one
    warning event a second at most."""
    active_rig(rig, 5.0)
    assert rig.status()["foreign_valve_commands"] == 0  # our own frames do not come back
    enc = rig.node_codec.encoder("ValveCommand")
    for _ in range(1500):
        rig.node.send(enc.pack(1.0, 10.0))
        rig.tick()
    rig.flush()
    s = rig.status()
    assert s["foreign_valve_commands"] == 1500 and s["mode"] == "LOCAL"
    events = [f for e, f in rig.events if e == "foreign_valve_command"]
    assert len(events) == 2 and events[0]["count"] == 1  # at 0 s and 1 s
    assert "foreign valve commands 1500" in finctl.format_status(s)
    # a remote frame asking for a ValveCommand, or a 29-bit ID 0x20, is no command
    rig.node.send(can.Message(arbitration_id=0x20, is_remote_frame=True, is_extended_id=False))
    rig.node.send(can.Message(arbitration_id=0x20, data=b"\x01", is_extended_id=True))
    rig.tick(3)
    assert rig.status()["foreign_valve_commands"] == 1500


def test_status_is_republished_after_slow_ticks_and_tells_its_age() -> None:
    """Every wake-up 100 ms late: the status is published on each of these ticks (it is
    due by time, not only every 20 executed ticks) and ``age_s`` says how old it is. Before,
    a FAULT latched by the loop stayed LOCAL in the status for about 1.7 s."""
    r = Rig(["supervision.overrun_trip_streak=1000"])
    active_rig(r, 5.0)
    assert r.status()["age_s"] is not None and r.status()["age_s"] < 0.02
    r.clock.lag_ns = 100_000_000
    r.tick(2)
    s = r.status()
    assert s["loop"]["ticks"] == r.loop.ticks  # the last tick's copy, not one 20 ticks back
    r.clock.lag_ns = 0
    r.clock.now_ns += 300_000_000  # nobody ticks for 0.3 s: the status says so
    assert r.status()["age_s"] == pytest.approx(0.3, abs=0.01)
    r.close()


def test_status_tells_whether_the_angles_are_fresh_stale_or_never_received() -> None:
    """``fin_sample`` / ``swash_sample``: "none" before the first frame (the 0.00 shown
    means nothing), "fresh" within the sensor's timeout, "stale" beyond it (the value is the
    last one). Before, the text view showed a never-received fin as streamlined."""
    r = Rig()
    r.script.send_fin = False
    r.tick(30)
    s = r.status()
    assert (s["fin_sample"], s["swash_sample"]) == ("none", "fresh")
    assert "fin angle        0.00 deg (no sample)" in finctl.format_status(s)
    r.script.send_fin = True
    r.tick(30)
    assert r.status()["fin_sample"] == "fresh"
    r.script.send_swash = False
    r.tick(30)
    s = r.status()
    assert (s["fin_sample"], s["swash_sample"]) == ("fresh", "stale")
    assert "(stale)" in finctl.format_status(s).splitlines()[2]  # the swashplate line
    r.close()


def test_local_mode_under_way_keeps_the_speed_limit() -> None:
    """At 18 kn CONVENTIONAL limits the fin to the speed table's angle; LOCAL now does too
    (a set-point beyond it is accepted and held to the limit, the answer says so). At rest
    (0 kn) LOCAL keeps its ±43°. Before, LOCAL at 18 kn drove 40°."""
    from fincontroller.service_config import speed_limit_rad

    r = Rig()
    r.script.send_ccu = True
    r.script.ship_speed_kn = 18.0
    active_rig(r)
    lim = speed_limit_rad(r.cfg.modes.conventional_speed_limit, 18.0)
    assert lim < 40.0 * DEG
    req = r.request("setpoint", 40.0 * DEG)
    assert req.accepted and "speed limit at 18 kn" in req.reason, req.reason
    r.tick(20)
    assert r.loop.command_rad == pytest.approx(lim)
    assert r.status()["limit_deg"] == pytest.approx(round(math.degrees(lim), 3))
    r.script.ship_speed_kn = 0.0
    r.tick(20)
    assert r.loop.command_rad == pytest.approx(40.0 * DEG)
    r.close()


@pytest.mark.parametrize(
    "frame", ["ControllerHeartbeat", "ControllerStatus", "ControllerDiagnostics"]
)
def test_a_periodic_frame_due_in_a_stall_goes_out_on_the_first_tick_after_it(frame: str) -> None:
    """The status, diagnostics and heartbeat frames are due by base deadline, not by ticks
    run: after a 150 ms stall the one that fell due in it is sent on the next tick, so the
    gap is the stall's. Before, the count of ticks run went on after the stall: the next
    frame came a whole cycle later (a heartbeat gap of 249 ms instead of 150 ms)."""
    r = Rig(["supervision.overrun_trip_streak=1000", "supervision.sensor_timeout_cycles=500"])
    active_rig(r, 5.0)
    times: list[int] = []

    def drain() -> None:
        while (msg := r.node.recv(timeout=0)) is not None:
            name, sig = r.node_codec.decode(msg)
            if name == frame:
                times.append(r.clock.monotonic_ns())
            elif name == "ValveCommand":
                r.valve.append((int(sig["ValveEnable"]), sig["ValveCurrent"]))

    while not times:  # right after one went out
        r.tick()
        drain()
    stall_in_the_sleep(r, 150)
    for _ in range(120):
        r.tick()
        drain()
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) <= 152_000_000, gaps
    r.close()
