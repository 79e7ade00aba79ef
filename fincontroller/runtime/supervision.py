"""Fault supervision (design.md §5) as a pure function of the inputs the loop passes in.

Every fault has a stable snake_case name, a counter of occurrences, a first-seen and a
last-seen time and a current level (none, warning, trip). A trip *latches* (the loop puts
the mode machine into FAULT); :meth:`Supervisor.reset` clears the latches and is only
allowed by the loop when :meth:`Supervisor.trip_cause` reports no trip condition present.

Nothing here reads a clock: times are integers in nanoseconds of the loop's monotonic
clock, passed in through :class:`Inputs`. :meth:`Supervisor.update` allocates nothing per
tick beyond Python's float arithmetic (it updates preallocated :class:`FaultState` records).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from fincontroller.faults import FAULT_BITS

#: the faults, in the order of the fault bits of ControllerStatus.ActiveFaults: the 15 of
#: the issue, then ``internal`` (raised by the loop through :meth:`Supervisor.internal_error`)
FAULT_NAMES: tuple[str, ...] = FAULT_BITS


class Level(enum.IntEnum):
    NONE = 0
    WARNING = 1
    TRIP = 2


@dataclass(frozen=True, slots=True)
class Limits:
    """Supervision thresholds in SI (s, rad, rad/s, Pa, °C, fraction); built from config."""

    fin_timeout_s: float
    swash_timeout_s: float
    hpu_timeout_s: float
    startup_grace_s: float = 1.0
    e2e_trip_consecutive: int = 3
    e2e_window_frames: int = 20  # of each sensor's last frames, at most
    e2e_trip_in_window: int = 5  # bad ones trip (intermittent corruption)
    fin_range_rad: float = math.radians(47.0)
    swash_range_rad: float = math.radians(33.0)  # beyond: no sample (the loop drops it)
    fin_rate_limit_rad_s: float = math.radians(150.0)
    fin_sample_period_s: float = 0.001  # floor of the dt used for the rate check
    out_of_range_consecutive: int = 3
    over_travel_rad: float = math.radians(44.0)
    over_travel_band_rad: float = math.radians(0.1)  # noise band of a recovery from beyond
    follow_up_band_rad: float = math.radians(3.0)
    follow_up_warning_s: float = 1.0
    follow_up_trip_s: float = 3.0
    pressure_warning_pa: float = 14.5e6
    pressure_trip_pa: float = 15.5e6
    charge_warning_pa: float = 1.2e6
    charge_trip_pa: float = 0.8e6
    oil_temp_warning_c: float = 60.0
    oil_temp_trip_c: float = 70.0
    oil_level_warning: float = 0.30
    oil_level_trip: float = 0.15
    solver_trip_streak: int = 5
    overrun_trip_streak: int = 5
    bus_trip_s: float = 0.1


class Inputs:
    """What the loop knows this tick; a single instance is mutated in place every tick.

    ``*_last_ns`` are the times of the newest *valid* frame of each source (-1: never).
    ``fin_new`` says whether ``fin_rad`` is a new sample this tick, ``fin_samples`` how many
    valid fin frames arrived this tick (the newest is that many sensor cycles after the
    previous tick's newest: frames that arrive in a burst after transport jitter must not
    look like a jump of the fin).
    """

    __slots__ = (
        "bus_errors",
        "bus_healthy",
        "charge_pressure_pa",
        "command_rad",
        "fin_e2e_bad",
        "fin_e2e_bad_in_row",
        "fin_e2e_window",
        "fin_last_ns",
        "fin_new",
        "fin_rad",
        "fin_samples",
        "hpu_last_ns",
        "in_init",
        "non_finite",
        "now_ns",
        "oil_level",
        "oil_temp_c",
        "overran",
        "overruns_in_row",
        "servo_active",
        "solver_failures_in_row",
        "solver_fallbacks",
        "start_ns",
        "swash_e2e_bad",
        "swash_e2e_bad_in_row",
        "swash_e2e_window",
        "swash_last_ns",
        "system_pressure_pa",
    )

    def __init__(self) -> None:
        self.now_ns = 0
        self.start_ns = 0
        self.in_init = True
        self.fin_last_ns = -1
        self.swash_last_ns = -1
        self.hpu_last_ns = -1
        self.fin_e2e_bad = False  # a bad fin frame this tick
        self.fin_e2e_bad_in_row = 0
        self.fin_e2e_window = 0  # the last frames' verdicts, newest in bit 0 (1: bad)
        self.swash_e2e_bad = False
        self.swash_e2e_bad_in_row = 0
        self.swash_e2e_window = 0
        self.fin_new = False
        self.fin_samples = 0
        self.fin_rad = 0.0
        self.command_rad = 0.0
        self.servo_active = False
        self.system_pressure_pa = 0.0
        self.charge_pressure_pa = 0.0
        self.oil_temp_c = 0.0
        self.oil_level = 1.0
        self.solver_failures_in_row = 0
        self.solver_fallbacks = 0  # cumulative count from the fin law's telemetry
        self.overran = False  # the previous tick finished after its successor's deadline
        self.overruns_in_row = 0
        self.non_finite = False
        self.bus_healthy = True
        # cumulative count of the bus's failed operations and error frames (ManagedBus:
        # send failures + receive errors); a rise is a ``bus`` warning
        self.bus_errors = 0


class DebouncedFlag:
    """A 0/1 status signal (e.g. HpuStatus.MotorRunning) whose change counts once the new
    value has held ``frames`` samples in a row; the first sample counts at once. ``value``
    is −1 before it, ``previous`` the value before the last change."""

    __slots__ = ("_streak", "frames", "previous", "value")

    def __init__(self, frames: int) -> None:
        self.frames = frames
        self.value = self.previous = -1
        self._streak = 0  # samples in a row that disagree with ``value``

    def restart(self) -> None:
        """Forget the samples that disagreed so far (e.g. after a gap in the samples)."""
        self._streak = 0

    def update(self, sample: int) -> bool:
        """Feed one sample; True when it changed ``value``."""
        if sample == self.value:
            self._streak = 0
            return False
        self._streak += 1
        if self.value >= 0 and self._streak < self.frames:
            return False
        self.previous, self.value, self._streak = self.value, sample, 0
        return True


class FaultState:
    """One fault's record; mutated in place."""

    __slots__ = (
        "count",
        "first_seen_ns",
        "last_seen_ns",
        "last_warning_ns",
        "latched",
        "level",
        "name",
        "trips",
    )

    def __init__(self, name: str) -> None:
        self.name = name
        self.level = Level.NONE  # the condition now
        self.count = 0  # occurrences: rising edges from NONE
        self.trips = 0  # rising edges to TRIP
        self.first_seen_ns = -1
        self.last_seen_ns = -1
        self.last_warning_ns = -1  # last tick at warning level (a trip is not a warning)
        self.latched = False  # tripped since the last reset

    def as_dict(self) -> dict[str, object]:
        return {
            "level": self.level.name.lower(),
            "count": self.count,
            "trips": self.trips,
            "first_seen_ns": self.first_seen_ns if self.first_seen_ns >= 0 else None,
            "last_seen_ns": self.last_seen_ns if self.last_seen_ns >= 0 else None,
            "latched": self.latched,
        }


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


def _band(value: float, warning: float, trip: float, high: bool) -> Level:
    if high:
        return Level.TRIP if value > trip else (Level.WARNING if value > warning else Level.NONE)
    return Level.TRIP if value < trip else (Level.WARNING if value < warning else Level.NONE)


class Supervisor:
    """Evaluates every fault once per tick from :class:`Inputs`."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self.faults: tuple[FaultState, ...] = tuple(FaultState(n) for n in FAULT_NAMES)
        self.by_name = {f.name: f for f in self.faults}
        (
            self._fin_to,
            self._swash_to,
            self._fin_e2e,
            self._swash_e2e,
            self._range,
            self._follow,
            self._travel,
            self._press,
            self._charge,
            self._temp,
            self._level,
            self._solver,
            self._overrun,
            self._nan,
            self._bus,
            self._internal,
        ) = self.faults
        self._fin_timeout_ns = _ns(limits.fin_timeout_s)
        self._swash_timeout_ns = _ns(limits.swash_timeout_s)
        self._hpu_timeout_ns = _ns(limits.hpu_timeout_s)
        self._grace_ns = _ns(limits.startup_grace_s)
        self._follow_warn_ns = _ns(limits.follow_up_warning_s)
        self._follow_trip_ns = _ns(limits.follow_up_trip_s)
        self._bus_trip_ns = _ns(limits.bus_trip_s)
        self._prev_fin = math.nan
        self._travel_min = math.inf  # innermost |fin| of a recovery from beyond the limit
        self._prev_fin_ns = -1
        self._range_in_row = 0
        self._fin_bad = False  # verdict of judge_fin_sample for the tick it was made
        self._fin_judged_ns = -1
        self._follow_since = -1
        self._bus_bad_since = -1
        self._fallbacks_seen = 0
        self._bus_errors_seen = 0
        self.hpu_stale = False
        self.new_trip: FaultState | None = None  # the first fault that tripped this update
        self.tripped_now: list[str] = []  # every fault that tripped this update

    # -- queries ----------------------------------------------------------------------------
    def trip_cause(self) -> str | None:
        """Name of a fault whose trip condition is present now, or None."""
        for f in self.faults:
            if f.level is Level.TRIP:
                return f.name
        return None

    def latched(self) -> list[str]:
        return [f.name for f in self.faults if f.latched]

    def active(self) -> list[str]:
        """Faults whose condition is present now or whose trip is latched."""
        return [f.name for f in self.faults if f.latched or f.level is not Level.NONE]

    def bits(self) -> int:
        """Bit i set when fault i (FAULT_NAMES order) is present or latched."""
        b = 0
        for i, f in enumerate(self.faults):
            if f.latched or f.level is not Level.NONE:
                b |= 1 << i
        return b

    def reset(self) -> None:
        """Clear the latches (call only when :meth:`trip_cause` is None)."""
        for f in self.faults:
            f.latched = False

    def internal_error(self, now_ns: int) -> None:
        """An exception in the controller's own code this tick: ``internal`` trips (latched).

        The condition lasts until the next :meth:`update` (a tick that got as far as
        supervision), so a reset in the tick right after the error is refused.
        """
        self._set(self._internal, Level.TRIP, now_ns)

    # -- the per-tick evaluation ------------------------------------------------------------
    def _set(self, f: FaultState, level: Level, now: int) -> None:
        prev = f.level
        if level is not Level.NONE:
            if prev is Level.NONE:
                f.count += 1
                if f.first_seen_ns < 0:
                    f.first_seen_ns = now
            f.last_seen_ns = now
            if level is Level.WARNING:
                f.last_warning_ns = now
            if level is Level.TRIP and prev is not Level.TRIP:
                f.trips += 1
                if not f.latched:
                    f.latched = True
                    self.tripped_now.append(f.name)
                    if self.new_trip is None:
                        self.new_trip = f
        f.level = level

    def _timeout(self, last: int, timeout_ns: int, x: Inputs) -> Level:
        if last < 0:  # never seen: a fault only once the start-up grace is over
            return Level.TRIP if x.now_ns - x.start_ns > self._grace_ns else Level.NONE
        return Level.TRIP if x.now_ns - last > timeout_ns else Level.NONE

    def _judge_travel(self, mag: float, servo_active: bool, now: int) -> None:
        """Over-travel of a plausible sample |fin| = ``mag`` [rad].

        It trips while the servo drives the fin further out beyond the limit. Resting beyond
        it with the servo off (after the trip, or pushed there) is a warning, so that a reset
        is possible and the servo can bring the fin back in — as a steering gear's limit
        cuts the outward drive only. "Further out" during such a recovery is judged against
        the innermost angle seen since it began, with a band for sensor noise and vibration
        at the stop (sample to sample, one noisy sample re-tripped at once).
        """
        lim, set_ = self.limits, self._set
        if mag <= lim.over_travel_rad:
            self._travel_min = math.inf  # inside: the next crossing is no recovery
            set_(self._travel, Level.NONE, now)
        elif not servo_active:
            self._travel_min = mag  # at rest beyond the limit: a servo start recovers
            set_(self._travel, Level.WARNING, now)
        elif self._travel_min == math.inf:  # driven out across the limit
            set_(self._travel, Level.TRIP, now)
        else:  # recovering: a trip only if driven further out than the band
            if mag < self._travel_min:
                self._travel_min = mag
            outward = mag > self._travel_min + lim.over_travel_band_rad
            set_(self._travel, Level.TRIP if outward else Level.WARNING, now)

    def _e2e(self, f: FaultState, bad: bool, in_row: int, window: int, now: int) -> None:
        """Trip on ``e2e_trip_consecutive`` bad frames in a row, or on
        ``e2e_trip_in_window`` bad ones among the last ``e2e_window_frames`` (``window``: one
        bit a frame). Before, only a run counted: a sensor with every other frame corrupt
        stayed a warning for good, its valve enabled."""
        lim = self.limits
        if in_row >= lim.e2e_trip_consecutive or window.bit_count() >= lim.e2e_trip_in_window:
            self._set(f, Level.TRIP, now)
        elif bad or in_row > 0:
            self._set(f, Level.WARNING, now)
        else:
            self._set(f, Level.NONE, now)

    def judge_fin_sample(self, x: Inputs) -> bool:
        """Whether this tick's new fin sample is plausible: within ±``fin_range`` and no
        faster than ``fin_rate_limit`` from the last *plausible* sample (judged over the time
        since it, at least the sensor cycles this tick's samples span). Once per tick, before
        :meth:`update` uses the verdict; the loop calls it before the servo, so that an
        implausible sample is not fed to the control law.

        A rejected sample is no reference for the next one: judged against the previous
        sample, good or bad, a sensor that jumped and stayed (a stuck or offset sensor) was
        implausible for one sample and fed to the law from the next on. Against the last
        plausible one it stays implausible (three in a row trip) until the time since that
        sample allows the jump at ``fin_rate_limit``."""
        lim = self.limits
        now = x.now_ns
        fin = x.fin_rad
        self._fin_judged_ns = now
        if not (x.fin_new and math.isfinite(fin)):
            self._fin_bad = False  # no sample, or a non-finite one (the non_finite fault's)
            return True
        bad = abs(fin) > lim.fin_range_rad
        if self._prev_fin_ns >= 0 and math.isfinite(self._prev_fin):
            dt = (now - self._prev_fin_ns) * 1e-9
            dt_sensor = max(x.fin_samples, 1) * lim.fin_sample_period_s
            if dt < dt_sensor:
                dt = dt_sensor
            if abs(fin - self._prev_fin) > lim.fin_rate_limit_rad_s * dt:
                bad = True
        if not bad:
            self._prev_fin = fin
            self._prev_fin_ns = now
        self._fin_bad = bad
        return not bad

    def update(self, x: Inputs) -> FaultState | None:
        """Evaluate all faults; returns the first fault that newly tripped, else None."""
        self.new_trip = None
        if self.tripped_now:
            self.tripped_now.clear()
        lim = self.limits
        now = x.now_ns
        set_ = self._set

        set_(self._fin_to, self._timeout(x.fin_last_ns, self._fin_timeout_ns, x), now)
        set_(self._swash_to, self._timeout(x.swash_last_ns, self._swash_timeout_ns, x), now)

        self._e2e(self._fin_e2e, x.fin_e2e_bad, x.fin_e2e_bad_in_row, x.fin_e2e_window, now)
        self._e2e(self._swash_e2e, x.swash_e2e_bad, x.swash_e2e_bad_in_row, x.swash_e2e_window, now)

        fin = x.fin_rad
        if x.fin_new and math.isfinite(fin):
            if self._fin_judged_ns != now:  # the loop judges it before the servo runs
                self.judge_fin_sample(x)
            bad = self._fin_bad
            self._range_in_row = self._range_in_row + 1 if bad else 0
            if self._range_in_row >= lim.out_of_range_consecutive:
                set_(self._range, Level.TRIP, now)
            elif bad:
                set_(self._range, Level.WARNING, now)
            else:
                set_(self._range, Level.NONE, now)
            # Over-travel is judged on plausible samples only: one corrupt but CRC-valid
            # reading beyond the limit is the range check's (3 in a row trip), not a trip of
            # its own; a fin truly beyond the limit gets there at a plausible rate.
            if not bad:
                self._judge_travel(abs(fin), x.servo_active, now)

        if x.servo_active and math.isfinite(fin):
            if abs(x.command_rad - fin) > lim.follow_up_band_rad:
                if self._follow_since < 0:
                    self._follow_since = now
                held = now - self._follow_since
                if held >= self._follow_trip_ns:
                    set_(self._follow, Level.TRIP, now)
                elif held >= self._follow_warn_ns:
                    set_(self._follow, Level.WARNING, now)
                else:
                    set_(self._follow, Level.NONE, now)
            else:
                self._follow_since = -1
                set_(self._follow, Level.NONE, now)
        else:
            self._follow_since = -1
            set_(self._follow, Level.NONE, now)

        hpu_level = self._timeout(x.hpu_last_ns, self._hpu_timeout_ns, x)
        self.hpu_stale = hpu_level is Level.TRIP
        if x.hpu_last_ns >= 0:
            set_(
                self._press,
                _band(x.system_pressure_pa, lim.pressure_warning_pa, lim.pressure_trip_pa, True),
                now,
            )
            set_(
                self._charge,
                _band(x.charge_pressure_pa, lim.charge_warning_pa, lim.charge_trip_pa, False),
                now,
            )
            set_(
                self._temp,
                _band(x.oil_temp_c, lim.oil_temp_warning_c, lim.oil_temp_trip_c, True),
                now,
            )
            set_(
                self._level,
                _band(x.oil_level, lim.oil_level_warning, lim.oil_level_trip, False),
                now,
            )

        if x.servo_active and x.solver_failures_in_row >= lim.solver_trip_streak:
            set_(self._solver, Level.TRIP, now)
        elif x.servo_active and x.solver_fallbacks > self._fallbacks_seen:
            set_(self._solver, Level.WARNING, now)
        else:
            set_(self._solver, Level.NONE, now)
        self._fallbacks_seen = x.solver_fallbacks

        if x.overruns_in_row >= lim.overrun_trip_streak:
            set_(self._overrun, Level.TRIP, now)
        elif x.overran:
            set_(self._overrun, Level.WARNING, now)
        else:
            set_(self._overrun, Level.NONE, now)

        set_(self._nan, Level.TRIP if x.non_finite else Level.NONE, now)

        if x.bus_healthy:
            self._bus_bad_since = -1
            # up, but a send failed or an error frame (or a failed read) came in this tick:
            # a warning (counted, shown), as a bad frame is for the E2E faults
            bus_level = Level.WARNING if x.bus_errors > self._bus_errors_seen else Level.NONE
        else:
            if self._bus_bad_since < 0:
                self._bus_bad_since = now
            long_bad = now - self._bus_bad_since >= self._bus_trip_ns
            bus_level = Level.TRIP if long_bad else Level.WARNING
        self._bus_errors_seen = x.bus_errors
        if self.hpu_stale:  # HPU status missing: the pressure and oil checks are blind
            bus_level = Level.TRIP
        set_(self._bus, bus_level, now)
        set_(self._internal, Level.NONE, now)  # set by internal_error(); latched until reset
        return self.new_trip
