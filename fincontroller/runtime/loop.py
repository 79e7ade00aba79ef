"""The real-time loop: absolute deadlines, one base tick = read → supervise → control → write.

Each base tick (``loop.rate_hz``, 1 kHz by default) at an absolute deadline on the
monotonic clock:

0. while the bus is down, swap in a bus the reconnect worker has opened (off this thread:
   :meth:`ManagedBus.reconnect_in_background`; the tick never opens one);
1. drain the receive queue without blocking; decode only the loop's input frames (other
   IDs cost one dict miss), check E2E (CRC/length in the codec, alive counter here) and keep
   the newest valid sample of each signal;
2. apply the operator's requests (queued by the control-socket thread) and the CCU's
   edge-triggered mode/reset requests, at this tick boundary;
3. in an active mode, run the fin servo (:meth:`FinServo.tick`: the fin law every
   ``rate_hz / fin_rate_hz`` ticks, the swashplate PD every tick); else the valve is neutral;
4. supervise (:class:`~fincontroller.runtime.supervision.Supervisor`); a new trip latches
   FAULT and this same tick's valve command is neutral;
5. send the valve command; status/diagnostics/heartbeat at their DBC cycle times;
6. every ``service.status_period_s`` publish a status snapshot (seqlock, read by other
   threads without stopping the loop).

Lateness (tick start − deadline) and overruns (a tick finishing after the next deadline)
are measured on the loop's clock. The clock is an object (``monotonic_ns``,
``sleep_until``) so tests run the loop in lock-step with :class:`FakeClock`.
Nothing here logs or formats text: events go through :class:`LogQueue`.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from array import array
from typing import Any, Protocol

import can

from fincontroller.can.codec import LOOP_INPUTS, Codec, CounterMonitor, E2EError
from fincontroller.control.fin import FinServo
from fincontroller.faults import FAULT_BITS
from fincontroller.runtime.logqueue import LogQueue
from fincontroller.runtime.modes import (
    ACTIVE_MODES,
    Authority,
    Conditions,
    Decision,
    Mode,
    ModeMachine,
    Source,
)
from fincontroller.runtime.supervision import DebouncedFlag, Inputs, Level, Supervisor
from fincontroller.service_config import ServiceConfig, speed_limit_rad, supervision_limits

DEG = math.pi / 180.0
MAX_FRAMES_PER_TICK = 64
#: after missed ticks up to this many ticks' worth of frames are read at once (64 × 64 =
#: 4096: a 1.8 s backlog of the loop's inputs, ≈ 2.2 frames a ms)
MAX_CATCHUP_FACTOR = 64
STATUS_WINDOW = 1000  # ticks over which status reports lateness percentiles
#: fin samples this far apart (up to twice) give the rate a servo (re)start begins with;
#: older than RATE_MAX_AGE_NS they give none, and a rate below RATE_DEADBAND_RAD_S is taken
#: as rest: on a still fin 0.02° of sensor noise and the 0.01° quantum read as up to
#: ≈ 3.5°/s over 20 ms (7°/s over 10 ms, which perturbed starts from rest: a park overshoot
#: of 0.47 % in a noisy seed); a restart mid-motion matters at tens of °/s
RATE_WINDOW_NS = 20_000_000
RATE_MAX_AGE_NS = 80_000_000
RATE_DEADBAND_RAD_S = math.radians(5.0)
NODE_BOOT, NODE_OPERATIONAL, NODE_DEGRADED, NODE_FAULT, NODE_STOPPING = range(5)
NODE_STATE_NAMES = ("BOOT", "OPERATIONAL", "DEGRADED", "FAULT", "STOPPING")
#: an HpuStatus flag's change counts once it has held this many frames in a row (30 ms)
HPU_FLAG_FRAMES = 3
#: status["hpu"]: the last HpuStatus frame (besides ``fresh``)
HPU_STATUS_KEYS = (
    "line_pressure_max_mpa",
    "charge_pressure_mpa",
    "oil_level_pct",
    "oil_temperature_c",
    "motor_running",
    "filter_clogged",
)


def ccu_heartbeat_timeout_ns(cycle_s: float, fin_timeout_s: float) -> int:
    """How long a CCU heartbeat counts: 3 of its cycles (300 ms), or the fin-sensor timeout
    if that is longer. (``sensor_timeout_cycles`` × its cycle instead made it 20 s under the
    HIL configuration's relaxed 200 cycles, meant for the 1 ms sensors.)"""
    return round(max(3.0 * cycle_s, fin_timeout_s) * 1e9)


class Bus(Protocol):
    """What the loop needs of a bus (:class:`fincontroller.can.bus.ManagedBus`).

    Optional: ``reconnect_nowait()``, called each tick while ``healthy`` is False; it must
    not block (ManagedBus swaps in a bus its reconnect worker opened off this thread).
    """

    healthy: bool

    def drain(
        self, max_frames: int, into: list[can.Message] | None = None
    ) -> list[can.Message]: ...

    def send(self, msg: can.Message) -> bool: ...


class Clock(Protocol):
    def monotonic_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...


class RealClock:
    """``time.monotonic_ns``; sleeps to ``spin_ns`` before a deadline, then busy-waits."""

    def __init__(self, spin_ns: int = 150_000) -> None:
        self.spin_ns = spin_ns
        self.monotonic_ns = time.monotonic_ns

    def sleep_until(self, deadline_ns: int) -> None:
        now = time.monotonic_ns
        remaining = deadline_ns - now()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        while now() < deadline_ns:
            pass


class FakeClock:
    """Deterministic clock: ``sleep_until`` runs the hooks, then jumps to the deadline.

    ``lag_ns`` is added to every wake-up (lateness); a hook ``f(deadline_ns)`` runs before
    the jump, which is where a test's scripted sensor stream sends its frames.
    """

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        self.now_ns = start_ns
        self.lag_ns = 0
        self.hooks: list[Any] = []

    def monotonic_ns(self) -> int:
        return self.now_ns

    def sleep_until(self, deadline_ns: int) -> None:
        for hook in self.hooks:
            hook(deadline_ns)
        self.now_ns = max(self.now_ns, deadline_ns) + self.lag_ns


class Request:
    """An operator request handed to the loop; the loop answers at a tick boundary."""

    __slots__ = ("accepted", "authority", "done", "kind", "mode", "reason", "value")

    def __init__(self, kind: str, value: Any = None) -> None:
        self.kind = kind  # "mode" | "authority" | "setpoint" | "reset"
        self.value = value
        self.accepted = False
        self.reason = ""
        self.mode: Mode | None = None  # the mode and authority right after this request
        self.authority: Authority | None = None
        self.done = threading.Event()

    def answer(self, d: Decision, mode: Mode, authority: Authority) -> None:
        """The loop's verdict, with the mode and authority it left (read later by the
        socket thread, they could already show another request's or a trip's result)."""
        self.accepted = d.accepted
        self.reason = d.reason
        self.mode = mode
        self.authority = authority
        self.done.set()


STATUS_FIELDS = (
    "ticks",
    "now_ns",
    "mode",
    "authority",
    "fin_rad",
    "swash_rad",
    "command_rad",
    "planned_rad",
    "swash_setpoint_rad",
    "valve_a",
    "fault_bits",
    "ship_speed_kn",
    "ccu_command_rad",
    "ccu_fresh",
    "ccu_node_state",
    "setpoint_rad",
    "limit_rad",
    "overruns",
    "missed_ticks",
    "fin_deadline_misses",
    "ccu_ignored",
    "refused",
    "ccu_lost",
    "e2e_errors",
    "implausible_samples",
    "solver_fallbacks",
    "estimator_resets",
    "rejected_inputs",
    "bus_healthy",
    "stopping",
    "foreign_valve_commands",
    "hpu_fresh",
    "hpu_pressure_pa",
    "hpu_charge_pa",
    "hpu_oil_level",
    "hpu_oil_temp_c",
    "hpu_motor_running",
    "hpu_filter_clogged",
    "fin_sample",  # SAMPLE_NONE / SAMPLE_FRESH / SAMPLE_STALE
    "swash_sample",
)

#: whether a sensor's last sample is within its timeout (status ``fin_sample``, ``swash_sample``)
SAMPLE_NONE, SAMPLE_FRESH, SAMPLE_STALE = 0, 1, 2
SAMPLE_NAMES = ("none", "fresh", "stale")


def _sample_state(last_ns: int, now: int, timeout_ns: int) -> int:
    if last_ns < 0:
        return SAMPLE_NONE
    return SAMPLE_FRESH if now - last_ns <= timeout_ns else SAMPLE_STALE


class StatusBoard:
    """Latest loop state, written by the loop and read by other threads (seqlock)."""

    __slots__ = ("seq", *STATUS_FIELDS)

    def __init__(self) -> None:
        self.seq = 0
        for f in STATUS_FIELDS:
            setattr(self, f, 0)
        self.hpu_motor_running = self.hpu_filter_clogged = -1  # no HpuStatus yet

    def read(self) -> dict[str, Any]:
        """A consistent copy (retries while the loop is mid-write)."""
        for _ in range(1000):
            s1 = self.seq
            if s1 & 1:
                time.sleep(0)
                continue
            out = {f: getattr(self, f) for f in STATUS_FIELDS}
            if self.seq == s1:
                return out
        raise RuntimeError("status board: no consistent read")


class CountReport:
    """When to log a rising counter: at most once per ``period_ns``, with what rose since
    the last report (``logged``). Allocation-free: two ints."""

    __slots__ = ("logged", "next_ns", "period_ns")

    def __init__(self, period_ns: int = 1_000_000_000) -> None:
        self.period_ns = period_ns
        self.logged = 0  # the count at the last report
        self.next_ns = 0  # ... and when the next may be made

    def due(self, now: int, count: int) -> bool:
        return count != self.logged and now >= self.next_ns

    def reported(self, now: int, count: int) -> None:
        self.logged = count
        self.next_ns = now + self.period_ns


class Ring:
    """Fixed-size ring of int64 samples (ns); the loop writes, readers copy."""

    __slots__ = ("buf", "count", "idx", "size")

    def __init__(self, size: int) -> None:
        self.size = size
        self.buf = array("q", bytes(8 * size))
        self.idx = 0
        self.count = 0

    def add(self, v: int) -> None:
        i = self.idx
        self.buf[i] = v
        i += 1
        self.idx = 0 if i == self.size else i
        if self.count < self.size:
            self.count += 1

    def values(self) -> list[int]:
        n = self.count
        data = self.buf.tolist()
        return data[:n] if n < self.size else data

    def last(self, n: int) -> list[int]:
        """The newest ``n`` samples (fewer if not yet recorded), in no particular order."""
        n = min(n, self.count)
        i = self.idx
        if n <= i:
            return self.buf[i - n : i].tolist()
        return self.buf[:i].tolist() + self.buf[self.size - (n - i) :].tolist()


def percentiles_us(values: list[int]) -> dict[str, float | None]:
    """p50/p99/max in µs of ns samples (nearest-rank)."""
    if not values:
        return {"p50": None, "p99": None, "max": None}
    s = sorted(values)
    n = len(s)

    def q(p: float) -> float:
        return round(s[min(n - 1, max(0, math.ceil(p * n) - 1))] / 1000.0, 1)

    return {"p50": q(0.50), "p99": q(0.99), "max": round(s[-1] / 1000.0, 1)}


class ControlLoop:
    """The daemon's loop; :meth:`run` until :meth:`request_stop`, or :meth:`step` in tests."""

    def __init__(
        self,
        cfg: ServiceConfig,
        servo: FinServo,
        bus: Bus,
        codec: Codec,
        clock: Clock,
        *,
        log: LogQueue | None = None,
    ) -> None:
        self.cfg = cfg
        self.servo = servo
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.log = log or LogQueue()
        self.period_ns = round(1e9 / cfg.loop.rate_hz)
        if abs(servo.base_ts_s - 1.0 / cfg.loop.rate_hz) > 1e-12:
            raise ValueError("servo base tick differs from loop.rate_hz")
        self.fin_period_ns = self.period_ns * servo.decimation
        self.modes = ModeMachine(
            Authority.LOCAL if cfg.modes.initial_authority == "local" else Authority.REMOTE
        )
        self.sup = Supervisor(supervision_limits(cfg, codec.cycle_time_s))
        self.x = Inputs()
        self.board = StatusBoard()
        # what is known before the first tick publishes (status asked for at once: INIT, the
        # configured authority, not "?")
        self.board.mode = self.modes.mode
        self.board.ccu_node_state = -1  # no heartbeat yet
        self.board.authority = self.modes.authority
        self.requests: collections.deque[Request] = collections.deque()
        self.lateness = Ring(cfg.loop.history_ticks)
        self.fin_step = Ring(cfg.loop.history_ticks)
        self.tick_work = Ring(cfg.loop.history_ticks)  # start to end of each tick
        self._decoder = dec = codec.decoder(LOOP_INPUTS)
        self._ids = {name: codec.frame_id(name) for name in LOOP_INPUTS}
        self._names = {fid: name for name, fid in self._ids.items()}
        # positions of the signals the tick reads in the decoder's value lists
        self._i_fin = dec.index("FinAngleSensor", "FinAngle")
        self._i_swash = dec.index("SwashAngleSensor", "SwashAngle")
        self._i_hpu = tuple(
            dec.index("HpuStatus", sig)
            for sig in (
                "LinePressureA",
                "LinePressureB",
                "ChargePressure",
                "OilLevel",
                "OilTemperature",
                "MotorRunning",
                "FilterClogged",
            )
        )
        self._i_ccu = tuple(
            dec.index("CcuCommand", sig)
            for sig in ("FinAngleCommand", "ShipSpeed", "ModeRequest", "FaultReset")
        )
        self._i_ccu_state = dec.index("CcuHeartbeat", "NodeState")
        self._counters = CounterMonitor()
        self._last_any: dict[int, int] = {}
        self._judged_ns = -1  # time of the last tick whose supervision ran (timeouts judged)
        self._ccu_hb_timeout_ns = ccu_heartbeat_timeout_ns(
            codec.cycle_time_s("CcuHeartbeat"), self.sup.limits.fin_timeout_s
        )
        self._skipped_ticks = 0  # deadlines missed since the last tick ran
        self._elapsed = 1  # base periods since the previous tick (this tick's)
        # plausible fin samples ≥ RATE_WINDOW_NS apart (time, angle): the rate at a start
        self._rate_anchor_ns = self._rate_prev_ns = -(1 << 62)
        self._rate_anchor = self._rate_prev = 0.0
        self._bus_errors_report = CountReport()  # bus_errors events, ≤ 1/s
        # ValveCommand frames received: another sender commands the valve (a second master;
        # the service's bus never hands back its own frames: bus_config leaves
        # receive_own_messages off)
        self._foreign_valve_id = codec.frame_id("ValveCommand")
        self.foreign_valve_commands = 0
        self._foreign_report = CountReport()  # foreign_valve_command events, ≤ 1/s
        self._silence_ns = {
            self._ids["FinAngleSensor"]: round(self.sup.limits.fin_timeout_s * 1e9),
            self._ids["SwashAngleSensor"]: round(self.sup.limits.swash_timeout_s * 1e9),
            self._ids["HpuStatus"]: round(self.sup.limits.hpu_timeout_s * 1e9),
            self._ids["CcuCommand"]: round(cfg.modes.ccu_timeout_s * 1e9),
            self._ids["CcuHeartbeat"]: self._ccu_hb_timeout_ns,
        }
        self._rx: list[can.Message] = []
        # a down bus is reopened off this thread (ManagedBus.reconnect_in_background); the
        # tick only swaps the new one in
        self._reconnect_nowait = getattr(bus, "reconnect_nowait", None)
        self._valve = codec.encoder("ValveCommand")
        self._status = codec.encoder("ControllerStatus")
        self._diag = codec.encoder("ControllerDiagnostics")
        self._heartbeat = codec.encoder("ControllerHeartbeat")
        # one frame per message, re-filled in place (FrameEncoder.refill: the transports copy
        # or serialise a frame on send), so no can.Message is built per tick
        self._valve_msg = self._valve.message()
        self._status_msg = self._status.message()
        self._diag_msg = self._diag.message()
        self._heartbeat_msg = self._heartbeat.message()
        tick_s = 1.0 / cfg.loop.rate_hz
        self._status_every = max(1, round(codec.cycle_time_s("ControllerStatus") / tick_s))
        self._diag_every = max(1, round(codec.cycle_time_s("ControllerDiagnostics") / tick_s))
        self._hb_every = max(1, round(codec.cycle_time_s("ControllerHeartbeat") / tick_s))
        # the base deadline each is due at next (the first at its first full cycle)
        self._status_due = self._status_every
        self._hb_due = self._hb_every
        self._diag_due = self._diag_every
        self._publish_every = max(1, round(cfg.service.status_period_s / tick_s))
        # ... and at least every status period of time: after missed ticks a count of
        # executed ticks alone left the status old (a FAULT could show as the earlier mode for
        # 20 slow ticks)
        self._publish_period_ns = round(cfg.service.status_period_s * 1e9)
        self._published_ns = 0
        self._ccu_timeout_ns = round(cfg.modes.ccu_timeout_s * 1e9)
        self._speed_points = cfg.modes.conventional_speed_limit
        self._zs_limit = cfg.modes.zero_speed_limit_deg * DEG
        self._zs_max_kn = cfg.modes.zero_speed_max_kn
        self._local_limit = cfg.modes.local_limit_deg * DEG
        # newest samples (SI)
        self.fin_rad = 0.0
        self._fin_for_law = math.nan  # the last plausible fin sample (what the law is given)
        self.swash_rad = 0.0
        self.ccu_command_rad = 0.0
        self.ship_speed_kn = 0.0
        self.ccu_last_ns = -1
        # the CCU's own state from its last heartbeat (NodeState), used only while that
        # heartbeat is within its timeout (_ccu_faulted): a CCU that sends none, or stopped
        # sending, is judged by its command frames alone
        self.ccu_node_state = NODE_OPERATIONAL
        self.ccu_hb_last_ns = -1
        self._ccu_mode_req = -1  # -1: no CCU frame since start (the first one only primes)
        self._ccu_reset = 0
        self.setpoint_rad = 0.0
        self.command_rad = 0.0
        self.limit_rad = 0.0
        self.valve_a = 0.0
        # HpuStatus.MotorRunning and FilterClogged (value −1 before the first frame)
        self.hpu_motor = DebouncedFlag(HPU_FLAG_FRAMES)
        self.hpu_filter = DebouncedFlag(HPU_FLAG_FRAMES)
        self._hpu_gap_ns = round(1.5 * codec.cycle_time_s("HpuStatus") * 1e9)  # a frame lost
        # counters
        self.ticks = 0
        self.overruns = 0
        self.overruns_in_row = 0
        self.lateness_max_ns = 0
        self.missed_ticks = 0
        self.fin_deadline_misses = 0
        self.ccu_lost = 0
        self.e2e_errors: dict[str, int] = dict.fromkeys(LOOP_INPUTS, 0)
        self.e2e_total = 0
        self.implausible_samples = 0  # swashplate samples beyond supervision.swash_range_deg
        self._swash_range_rad = self.sup.limits.swash_range_rad
        self._e2e_window_mask = (1 << self.sup.limits.e2e_window_frames) - 1
        self._qp_iter_max = 0
        self.servo_errors = 0  # exceptions raised by the fin servo (each one a trip)
        self._estimator_resets_seen = 0
        self.tick_errors = 0  # exceptions anywhere else in a tick (each one latches FAULT)
        self._last_error_log_tick = -1
        self._hz = cfg.loop.rate_hz
        self._servo_running = False
        self._safe_swash = cfg.supervision.safe_state == "swash_zero"
        self._swash_timeout_ns = round(self.sup.limits.swash_timeout_s * 1e9)
        self._fin_timeout_ns = round(self.sup.limits.fin_timeout_s * 1e9)
        self._safe_running = False
        self._stop = False
        self.stopping = False
        self.start_ns = 0
        self.last_tick_ns = 0
        self.running = False

    # -- life cycle -------------------------------------------------------------------------
    def request_stop(self) -> None:
        self._stop = True

    def submit(self, req: Request) -> Request:
        """Queue an operator request (thread-safe); wait on ``req.done`` for the answer."""
        self.requests.append(req)
        return req

    def withdraw(self, req: Request) -> bool:
        """Take a queued request back (thread-safe); False once the loop has taken it.

        The loop takes a request off the queue (``popleft``) before it looks at it, and this
        removes it; each is atomic on the deque, so exactly one side gets it, and a request
        withdrawn is never applied. ``Request`` compares by identity.
        """
        try:
            self.requests.remove(req)
        except ValueError:
            return False
        return True

    def warm_up(self, ticks: int | None = None) -> None:
        """Run the servo through a few fin steps off-line, then reset it.

        The first call of a law (numpy/solver first-use costs) can take milliseconds; doing it
        before the loop starts keeps that out of the first real tick of an active mode.
        """
        servo = self.servo
        servo.reset(0.0, 0.0)
        for _ in range(ticks or 3 * servo.decimation):
            servo.tick(0.0, 0.0, 0.0)
        servo.reset(0.0, 0.0)

    def start(self, now_ns: int | None = None) -> None:
        """Mark the start-up time (the INIT grace period counts from here)."""
        self.start_ns = self.clock.monotonic_ns() if now_ns is None else now_ns
        self.x.start_ns = self.start_ns
        self.log.put("loop_start", {"rate_hz": self.cfg.loop.rate_hz})

    def run(self, max_ticks: int | None = None) -> None:
        """Tick at absolute deadlines until stopped (or ``max_ticks``), then shut down."""
        clock = self.clock
        period = self.period_ns
        if not self.start_ns:
            self.start()
        self.running = True
        deadline = clock.monotonic_ns() + period
        n = 0
        try:
            while not self._stop and (max_ticks is None or n < max_ticks):
                deadline = self.cycle(deadline)
                n += 1
        finally:
            self.shutdown()
            self.running = False

    def cycle(self, deadline: int) -> int:
        """Sleep to ``deadline``, run one tick, account lateness/overrun; next deadline."""
        clock = self.clock
        period = self.period_ns
        clock.sleep_until(deadline)
        start = clock.monotonic_ns()
        late = start - deadline
        self.lateness.add(late)
        if late > self.lateness_max_ns:
            self.lateness_max_ns = late
        overslept = late >= period
        if overslept:
            # Woke up after later deadlines had passed as well (the thread was not run):
            # only the newest of them runs, now; the others are missed, and the oversleep
            # counts as an overrun like a tick that ran long. Before, the stale tick ran
            # late and the next one at once after it: two steps in no time, each taken
            # for one period by the PD and the law.
            skip = late // period
            self.missed_ticks += skip
            self._skipped_ticks += skip
            deadline += skip * period
            self.overruns += 1
            self.overruns_in_row += 1
        try:
            self.step(start, deadline)
        except Exception as exc:  # the real-time thread must not die: neutral, FAULT, go on
            self._tick_failed(exc)
        end = clock.monotonic_ns()
        self.tick_work.add(end - start)
        deadline += period
        if end > deadline:
            if not overslept:  # at most one overrun a tick (the oversleep was counted)
                self.overruns += 1
                self.overruns_in_row += 1
            if end > deadline + period:  # drop deadlines already missed entirely
                skip = (end - deadline) // period
                self.missed_ticks += skip
                self._skipped_ticks += skip
                deadline += skip * period
        elif not overslept:  # (an oversleep is this tick's overrun: the streak goes on)
            self.overruns_in_row = 0
        return deadline

    def _tick_failed(self, exc: Exception) -> None:
        """Last resort for an exception anywhere in a tick: safe state, FAULT and ``internal``.

        The tick is abandoned where it raised; its valve command is the safe state of FAULT
        (neutral; with ``swash_zero`` the PD to 0°, restarted from the measured swashplate,
        or neutral if that raises too or the sample is not trustworthy). A second valve frame
        in the same tick is harmless. Every one is counted; at most one per second is logged
        (with the count), so an error that recurs every few ticks cannot flood the journal.
        """
        self.tick_errors += 1
        self._servo_running = False
        self._safe_running = False
        was = self.modes.mode
        self.modes.trip()
        self.sup.internal_error(self.x.now_ns)  # the `internal` fault bit, latched
        valve, enable = 0.0, 0
        if self._safe_swash:
            try:
                valve, enable = self._safe_valve(Mode.FAULT)
            except Exception:  # the PD itself is suspect: neutral
                valve, enable = 0.0, 0
                self._safe_running = False
        self.valve_a = valve
        self.bus.send(self._valve.refill(self._valve_msg, enable, valve * 1000.0))
        if self._last_error_log_tick < 0 or self.ticks - self._last_error_log_tick >= self._hz:
            self._last_error_log_tick = self.ticks
            self.log.put(
                "tick_error",
                {
                    "error": f"{type(exc).__name__}: {exc}",
                    "from": was.name,
                    "mode": "FAULT",
                    "tick_errors": self.tick_errors,
                },
            )

    def shutdown(self) -> None:
        """Valve to neutral, final status frames and snapshot (on stop and on any exit)."""
        self.stopping = True
        self.valve_a = 0.0
        self._servo_running = False
        for _ in range(3):  # repeat: a lost frame must not leave the valve energised
            self.bus.send(self._valve.refill(self._valve_msg, 0, 0.0))
        self._send_status()
        self._send_heartbeat(NODE_STOPPING)
        self._publish(self.clock.monotonic_ns())
        self.log.put(
            "loop_stopped",
            {
                "mode": self.modes.mode.name,
                "valve_current_a": 0.0,
                "valve_enable": 0,
                "ticks": self.ticks,
                "overruns": self.overruns,
            },
        )

    # -- one tick ---------------------------------------------------------------------------
    def step(self, now: int, deadline: int | None = None) -> None:
        """One base tick at time ``now`` (ns); ``deadline`` (default ``now``) for timing."""
        if deadline is None:
            deadline = now
        x = self.x
        x.now_ns = now
        self.ticks += 1
        self.last_tick_ns = now
        # base periods since the last tick: 1, or more after missed ticks (the servo's PD and
        # its fin-step grid take the gap into account)
        self._elapsed = elapsed = self._skipped_ticks + 1
        self._skipped_ticks = 0
        if not self.bus.healthy and self._reconnect_nowait is not None:
            self._reconnect_nowait()  # adopts a bus the worker has reopened; never blocks
        self._receive(now, elapsed)
        # An implausible fin sample (beyond the sensor's range, or faster than the fin can
        # move: supervision's fin_out_of_range, 3 in a row trip) is not fed to the law: it
        # gets the last plausible one, held, as on a tick without a frame. Judged before the
        # requests: a bumpless entry to LOCAL starts from the last plausible sample too.
        fin, swash = self.fin_rad, self.swash_rad
        fin_fresh = x.fin_new
        if self.sup.judge_fin_sample(x):
            self._fin_for_law = fin
            if fin_fresh and now - self._rate_anchor_ns >= RATE_WINDOW_NS:
                # two plausible samples ≥ 20 ms apart: the fin's rate at a servo start
                self._rate_prev_ns, self._rate_prev = self._rate_anchor_ns, self._rate_anchor
                self._rate_anchor_ns, self._rate_anchor = now, fin
        elif math.isfinite(self._fin_for_law):
            fin, fin_fresh = self._fin_for_law, False
        if self.requests:
            self._apply_requests(now)
        modes = self.modes
        mode = modes.mode

        # CCU lost while following it: degrade to PARK (streamline and hold)
        # ... or reporting a fault of its own in its heartbeat (FAULT, STOPPING)
        ccu_fresh = self.ccu_last_ns >= 0 and now - self.ccu_last_ns <= self._ccu_timeout_ns
        ccu_faulted = self._ccu_faulted(now)
        following = mode in (Mode.CONVENTIONAL, Mode.ZERO_SPEED)
        if (ccu_faulted or not ccu_fresh) and following and modes.fallback(Mode.PARK):
            self.ccu_lost += 1
            why = "the CCU's heartbeat reports a fault" if ccu_faulted else "CCU command stale"
            self.log.put("ccu_lost", {"from": mode.name, "to": "PARK", "reason": why})
            mode = modes.mode

        # command for the mode
        servo = self.servo
        active = mode in ACTIVE_MODES
        valve = 0.0
        if active:
            cmd = self._command(mode)
            if not self._servo_running:
                servo.reset(fin, swash, self._fin_rate(now, fin))
                self._servo_running = True
                self._safe_running = False
                elapsed = 1  # a fresh start: no gap for it to bridge
            try:
                if servo.fin_step_due:
                    t0 = self.clock.monotonic_ns()
                    valve = servo.tick(cmd, fin, swash, fin_fresh, elapsed)
                    t1 = self.clock.monotonic_ns()
                    self.fin_step.add(t1 - t0)
                    if t1 > deadline + self.fin_period_ns:
                        self.fin_deadline_misses += 1
                    it = servo.telemetry.qp_iterations
                    if it > self._qp_iter_max:
                        self._qp_iter_max = it
                else:
                    # a law's observer (ObservingLaw) takes only news: a tick without a new
                    # fin sample is predicted, not corrected on the held value
                    valve = servo.tick(cmd, fin, swash, fin_fresh, elapsed)
                # fin-step deadlines that fell into a gap of missed ticks (the law ran on
                # this tick instead, late)
                self.fin_deadline_misses += servo.fin_steps_missed
            except Exception as exc:  # a raising law is a non-finite output: trip, neutral
                valve = math.nan
                self.servo_errors += 1
                self.log.put("servo_error", {"error": f"{type(exc).__name__}: {exc}"})
        else:
            cmd = 0.0
            self.limit_rad = 0.0  # no command in this mode (status showed the last mode's)
            self._servo_running = False
        self.command_rad = cmd

        # supervise
        tel = servo.telemetry
        x.command_rad = cmd
        x.servo_active = active
        x.solver_failures_in_row = tel.qp_failures_in_row
        x.solver_fallbacks = tel.qp_fallbacks
        x.overran = self.overruns_in_row > 0
        x.overruns_in_row = self.overruns_in_row
        # the servo's outputs are judged only when it ran this tick (a NaN it produced
        # before a trip must not block the reset forever)
        x.non_finite = not (
            math.isfinite(cmd)
            and math.isfinite(fin)
            and math.isfinite(swash)
            and (
                not active
                or (
                    math.isfinite(valve)
                    and math.isfinite(servo.swash_setpoint_rad)
                    and math.isfinite(tel.planned_reference_rad)
                    and math.isfinite(tel.disturbance_estimate)
                    and tel.estimator_resets <= self._estimator_resets_seen
                )
            )
        )
        self._estimator_resets_seen = tel.estimator_resets  # the law recovered; still a NaN
        # a reopened ManagedBus counts once it has sent a frame (``proven``), so a device that
        # opens but cannot send stays a bus fault instead of flickering healthy
        bus = self.bus
        x.bus_healthy = bus.healthy and getattr(bus, "proven", True)
        # failed sends, failed reads and error frames (bus-off, error passive … as the CAN
        # controller reports them): each rise a ``bus`` warning, and logged (≤ 1/s)
        bus_errors = getattr(bus, "send_failures", 0) + getattr(bus, "recv_errors", 0)
        x.bus_errors = bus_errors
        x.in_init = mode is Mode.INIT
        tripped = self.sup.update(x)
        self._judged_ns = now
        report = self._bus_errors_report
        if not x.bus_healthy:  # down: the bus fault tells; errors then are no news later
            report.logged = bus_errors
        elif report.due(now, bus_errors):
            self._log_bus_errors(now, bus_errors)
        x.fin_new = False
        x.fin_samples = 0
        x.fin_e2e_bad = False
        x.swash_e2e_bad = False
        if tripped is not None:
            was = modes.mode
            modes.trip()
            valve = 0.0  # neutral within this very tick
            self._servo_running = False
            self.log.put(
                "fault_trip",
                {
                    "fault": tripped.name,
                    "tripped": list(self.sup.tripped_now),
                    "from": was.name,
                    "active": self.sup.active(),
                },
            )
        elif mode is Mode.INIT and self._sensors_valid(now):
            modes.startup_complete()
            self.log.put("startup_complete", {"mode": "STANDBY"})
        enable = 1
        if modes.mode not in ACTIVE_MODES:
            valve, enable = self._safe_valve(modes.mode)
        elif not math.isfinite(valve):
            valve = 0.0
        self.valve_a = valve

        # outputs
        self.bus.send(self._valve.refill(self._valve_msg, enable, valve * 1000.0))
        # The periodic frames are due by base deadline (ticks run + ticks missed), so that a
        # frame that fell due in a gap goes out on the first tick after it. Counted in ticks
        # run, a 150 ms stall stretched the heartbeat's gap to 249 ms (tests/unit/test_loop.py:
        # a whole cycle after the stall; a CCU timing it out at three cycles, 300 ms, would
        # have taken the controller for lost after a stall of about 200 ms).
        t = self.ticks + self.missed_ticks
        if t >= self._status_due:
            self._send_status()
            self._status_due = (t // self._status_every + 1) * self._status_every
        if t >= self._hb_due:  # its own cycle, not only on ticks that send status
            self._send_heartbeat(self._node_state())
            self._hb_due = (t // self._hb_every + 1) * self._hb_every
        if t >= self._diag_due:
            self._send_diag()
            self._diag_due = (t // self._diag_every + 1) * self._diag_every
        if t % self._publish_every == 0 or now - self._published_ns >= self._publish_period_ns:
            self._publish(now)

    # -- pieces -----------------------------------------------------------------------------
    def _safe_valve(self, mode: Mode) -> tuple[float, int]:
        """Valve output in STANDBY / FAULT / INIT: ``(current A, enable)``.

        ``valve_neutral`` (default): 0 A, driver disabled. ``swash_zero``: in STANDBY and
        FAULT, drive the swashplate to 0° with the swashplate PD while the swashplate sensor
        is trustworthy (a pump without a centring spring keeps its displacement when the valve
        is merely neutral, and the fin keeps moving); otherwise 0 A, disabled.

        Trustworthy: a finite sample newer than the sensor timeout (judged here from the
        sample's own time, so it holds even in a tick that raised before supervision ran),
        no timeout and no E2E trip in force (the sensor's frames failing now; once they are
        good again the PD drives on them, while the trip stays latched for the reset).
        Nothing else: the PD to 0° needs only that sample and its own state (reset when it
        starts), so a trip of the fin law (``non_finite``) still gets the PD output in its
        very tick.
        """
        if self._safe_swash and mode is not Mode.INIT:
            sup = self.sup
            swash = self.swash_rad
            x = self.x
            trusted = (
                x.swash_last_ns >= 0
                and x.now_ns - x.swash_last_ns <= self._swash_timeout_ns
                and sup.by_name["swash_sensor_timeout"].level is Level.NONE
                and sup.by_name["swash_sensor_e2e"].level is not Level.TRIP
                and math.isfinite(swash)
            )
            if trusted:
                pd = self.servo.pd
                ticks = self._elapsed
                if not self._safe_running:
                    pd.reset(-swash)
                    self._safe_running = True
                    ticks = 1  # a fresh start: no gap for it to bridge
                i = pd.step(0.0, swash, ticks)
                if math.isfinite(i):
                    return i, 1
        self._safe_running = False
        return 0.0, 0

    def _receive(self, now: int, elapsed: int = 1) -> None:
        """Decode this tick's frames. After missed ticks (``elapsed`` > 1) the frames that
        queued up meanwhile are all read now (up to ``elapsed`` ticks' worth), so that the
        newest sample is this tick's; before, 64 a tick were read oldest first, and after a
        300 ms stall the law ran for nine ticks on samples up to 15° old, each taken as new
        (and a sensor that died in the stall timed out only once the backlog was read)."""
        x = self.x
        ids = self._ids
        fin_id, swash_id = ids["FinAngleSensor"], ids["SwashAngleSensor"]
        hpu_id, ccu_id = ids["HpuStatus"], ids["CcuCommand"]
        counters = self._counters
        decode = self._decoder.decode_into  # values into a list per message: no dict a frame
        i_fin, i_swash = self._i_fin, self._i_swash
        limit = MAX_FRAMES_PER_TICK
        if elapsed > 1:
            limit *= elapsed if elapsed < MAX_CATCHUP_FACTOR else MAX_CATCHUP_FACTOR
        # A CcuCommand's requests are judged after the frames of this tick: a heartbeat read
        # in the same tick (on the bus the command wins arbitration and comes first) then
        # counts. Judged at once, a request sent with the first OPERATIONAL heartbeat after
        # a FAULT one was refused and, edge-triggered, never tried again.
        pending_mode = -1
        pending_reset = 0
        foreign_id = self._foreign_valve_id
        for msg in self.bus.drain(limit, self._rx):
            fid = msg.arbitration_id
            if fid == foreign_id and not (msg.is_remote_frame or msg.is_extended_id):
                # not ours (our own frames do not come back): counted, never obeyed (a remote
                # frame asking for one, or a 29-bit ID, is no command: decode ignores them)
                self.foreign_valve_commands += 1
                continue
            try:
                v = decode(msg)
            except E2EError as exc:
                self._last_any[fid] = now
                self._bad_frame(exc.message_name)
                continue
            if v is None:
                continue
            name = self._names[fid]
            # after a silence (no frame at all, good or bad) longer than the timeout, and
            # judged so by an earlier tick's supervision (the timeout has acted), the next
            # frame re-synchronises the alive counter; a sender that keeps repeating or
            # jumping its counter never does. Judged against this tick's time instead, a
            # stuck sender repeating one frame just slower than the timeout would be taken
            # afresh every time, before this tick's supervision could see the silence.
            last_any = self._last_any.get(fid, -1)
            self._last_any[fid] = now
            if last_any >= 0 and self._judged_ns - last_any > self._silence_ns[fid]:
                counters.reset(name)
            if not counters.check(name, v[0]):  # v[0]: AliveCounter
                self._bad_frame(name)
                continue
            if fid == fin_id:
                self.fin_rad = v[i_fin] * DEG
                x.fin_rad = self.fin_rad
                x.fin_new = True
                x.fin_samples += 1
                x.fin_last_ns = now
                x.fin_e2e_bad_in_row = 0
                x.fin_e2e_window = (x.fin_e2e_window << 1) & self._e2e_window_mask
            elif fid == swash_id:
                swash = v[i_swash] * DEG
                if not abs(swash) <= self._swash_range_rad:
                    # beyond the swashplate's travel: no sample (counted); if it persists the
                    # swashplate sensor times out (swash_sensor_timeout, safe state)
                    self.implausible_samples += 1
                    continue
                self.swash_rad = swash
                x.swash_last_ns = now
                x.swash_e2e_bad_in_row = 0
                x.swash_e2e_window = (x.swash_e2e_window << 1) & self._e2e_window_mask
            elif fid == hpu_id:
                i_pa, i_pb, i_charge, i_level, i_temp, i_motor, i_filter = self._i_hpu
                pa, pb = v[i_pa], v[i_pb]
                x.system_pressure_pa = (pa if pa > pb else pb) * 1e6
                x.charge_pressure_pa = v[i_charge] * 1e6
                x.oil_level = v[i_level] * 0.01
                x.oil_temp_c = v[i_temp]
                if x.hpu_last_ns >= 0 and now - x.hpu_last_ns > self._hpu_gap_ns:
                    self.hpu_motor.restart()  # "in a row" does not span a silence
                    self.hpu_filter.restart()
                self._hpu_flags_seen(int(v[i_motor]), int(v[i_filter]))
                x.hpu_last_ns = now
            elif fid == ccu_id:
                i_cmd, i_speed, i_mode, i_reset = self._i_ccu
                self.ccu_command_rad = v[i_cmd] * DEG
                self.ship_speed_kn = v[i_speed]
                self.ccu_last_ns = now
                if pending_mode >= 0:  # two commands in one tick (a backlog): in order
                    self._ccu_request(pending_mode, pending_reset)
                pending_mode, pending_reset = int(v[i_mode]), int(v[i_reset])
            else:  # CcuHeartbeat
                self.ccu_node_state = int(v[self._i_ccu_state])
                self.ccu_hb_last_ns = now
        if pending_mode >= 0:
            self._ccu_request(pending_mode, pending_reset)
        count = self.foreign_valve_commands
        if self._foreign_report.due(now, count):
            self.log.put("foreign_valve_command", {"count": count, "mode": self.modes.mode.name})
            self._foreign_report.reported(now, count)

    def _ccu_heartbeat_fresh(self, now: int) -> bool:
        """A CCU heartbeat arrived within its timeout."""
        return self.ccu_hb_last_ns >= 0 and now - self.ccu_hb_last_ns <= self._ccu_hb_timeout_ns

    def _ccu_faulted(self, now: int) -> bool:
        """The CCU's heartbeat, within its timeout, reports FAULT or STOPPING (a stale one
        says nothing: the CCU is then judged by its command frames alone)."""
        return self.ccu_node_state >= NODE_FAULT and self._ccu_heartbeat_fresh(now)

    def _fin_rate(self, now: int, fin: float) -> float:
        """The fin's rate [rad/s] from the last plausible samples (20–40 ms back), for a
        servo start mid-motion; 0 without a recent enough sample or below the deadband."""
        t0 = self._rate_prev_ns
        dt = now - t0
        if t0 < 0 or not 0 < dt <= RATE_MAX_AGE_NS or not math.isfinite(fin):
            return 0.0
        rate = (fin - self._rate_prev) / (dt * 1e-9)
        return rate if abs(rate) >= RATE_DEADBAND_RAD_S else 0.0

    def _log_bus_errors(self, now: int, errors: int) -> None:
        """A ``bus_errors`` event with the bus's counters (at most one a second)."""
        bus = self.bus
        self.log.put(
            "bus_errors",
            {
                "new": errors - self._bus_errors_report.logged,
                "send_failures": getattr(bus, "send_failures", 0),
                "recv_errors": getattr(bus, "recv_errors", 0),
                "error_frames": getattr(bus, "error_frames", 0),
                "last_error": getattr(bus, "last_error", None),
            },
        )
        self._bus_errors_report.reported(now, errors)

    def _bad_frame(self, name: str) -> None:
        self.e2e_total += 1
        if name in self.e2e_errors:
            self.e2e_errors[name] += 1
        x = self.x
        if name == "FinAngleSensor":
            x.fin_e2e_bad = True
            x.fin_e2e_bad_in_row += 1
            x.fin_e2e_window = ((x.fin_e2e_window << 1) | 1) & self._e2e_window_mask
        elif name == "SwashAngleSensor":
            x.swash_e2e_bad = True
            x.swash_e2e_bad_in_row += 1
            x.swash_e2e_window = ((x.swash_e2e_window << 1) | 1) & self._e2e_window_mask

    def _sensors_valid(self, now: int) -> bool:
        x = self.x
        return (
            x.fin_last_ns >= 0
            and x.swash_last_ns >= 0
            and x.hpu_last_ns >= 0
            and self.sup.trip_cause() is None
        )

    def _conditions(self) -> Conditions:
        now = self.x.now_ns
        fresh = self.ccu_last_ns >= 0 and now - self.ccu_last_ns <= self._ccu_timeout_ns
        faulted = self._ccu_faulted(now)
        motor_stopped = self.hpu_motor.value == 0 and not self.sup.hpu_stale
        return Conditions(fresh, self.ship_speed_kn, self._zs_max_kn, faulted, motor_stopped)

    def _ccu_request(self, mode_req: int, reset: int) -> None:
        """Edge-triggered: a ModeRequest acts when its value changes, FaultReset on 0 → 1.

        The first frame since start is no change: its values only prime the detector, so a
        request the CCU still holds from before a restart never acts by itself (whether
        that frame arrives during INIT or after it).
        """
        if self._ccu_mode_req < 0:
            self._ccu_mode_req = mode_req
            self._ccu_reset = reset
            return
        if mode_req != self._ccu_mode_req:
            self._ccu_mode_req = mode_req
            if 1 <= mode_req <= 4:
                target = Mode(mode_req)
                was = self.modes.mode
                d = self.modes.request_mode(target, Source.CCU, self._conditions())
                self._log_decision("ccu_mode_request", d, target.name, was)
        if reset and not self._ccu_reset:
            self._reset(Source.CCU)
        self._ccu_reset = reset

    def _reset(self, source: Source) -> Decision:
        was = self.modes.mode
        cause = self.sup.trip_cause()
        x = self.x
        if cause is None and (x.fin_last_ns < 0 or x.swash_last_ns < 0 or x.hpu_last_ns < 0):
            # a trip during INIT: STANDBY (and active modes) only after INIT's own check
            cause = "no valid fin, swashplate and HPU data since start"
        d = self.modes.reset(source, cause)
        if d.accepted and was is Mode.FAULT:
            self.sup.reset()
        self._log_decision(f"{source.value}_reset", d, "STANDBY", was)
        return d

    def _hpu_flags_seen(self, motor: int, clogged: int) -> None:
        """The HPU's motor and filter flags of one HpuStatus frame. A change counts once the
        new value has held for ``HPU_FLAG_FRAMES`` frames in a row (the first frame's values
        at once), so a chattering switch neither floods the log nor flips the refusal of
        active modes (:meth:`_conditions`) at the frame rate. A stopped motor (no flow) and a
        clogged filter are logged as warnings; their clearing is news, the first frame's
        healthy state is not."""
        motor_flag, filter_flag = self.hpu_motor, self.hpu_filter
        if motor_flag.update(motor):
            if motor == 0:
                self.log.put("hpu_motor_stopped", {"mode": self.modes.mode.name})
            elif motor_flag.previous == 0:
                self.log.put("hpu_motor_started", {"mode": self.modes.mode.name})
        if filter_flag.update(clogged):
            if clogged:
                self.log.put("hpu_filter_clogged", {})
            elif filter_flag.previous == 1:
                self.log.put("hpu_filter_clean", {})

    def _log_decision(self, event: str, d: Decision, target: str, was: Mode) -> None:
        self.log.put(
            event,
            {
                "target": target,
                "accepted": d.accepted,
                "reason": d.reason,
                "from": was.name,
                "mode": self.modes.mode.name,
            },
        )

    def _apply_requests(self, now: int) -> None:
        modes = self.modes
        while True:
            try:
                req = self.requests.popleft()
            except IndexError:
                return
            was = modes.mode
            if req.kind == "mode":
                d = modes.request_mode(req.value, Source.OPERATOR, self._conditions())
                self._log_decision("operator_mode_request", d, req.value.name, was)
            elif req.kind == "authority":
                d = modes.request_authority(req.value, Source.OPERATOR)
                self.log.put(
                    "operator_authority_request",
                    {"target": req.value.name, "accepted": d.accepted, "reason": d.reason},
                )
            elif req.kind == "setpoint":
                d = modes.check_setpoint(Source.OPERATOR)
                value = float(req.value)
                if d.accepted and not math.isfinite(value):
                    d = Decision(False, "setpoint must be a finite number")
                elif d.accepted and abs(value) > self._local_limit:
                    d = Decision(
                        False,
                        f"setpoint {math.degrees(value):.12g} deg beyond the local limit "
                        f"±{math.degrees(self._local_limit):g} deg",
                    )
                if d.accepted:
                    self.setpoint_rad = value
                    lim = self._local_limit_now()
                    if abs(value) > lim:
                        d = Decision(
                            True,
                            f"held to ±{math.degrees(lim):.4g} deg, the speed limit at "
                            f"{self.ship_speed_kn:.4g} kn",
                        )
                else:
                    modes.refused += 1  # refused_requests: every refused request
            elif req.kind == "reset":
                d = self._reset(Source.OPERATOR)
            else:
                d = Decision(False, f"unknown request {req.kind!r}")
            if modes.mode is Mode.LOCAL and was is not Mode.LOCAL:
                # bumpless: start from where the fin is, by its last plausible sample (not
                # this tick's raw one, which may be implausible), within the local limit
                fin = self._fin_for_law if math.isfinite(self._fin_for_law) else 0.0
                lim = self._local_limit
                self.setpoint_rad = lim if fin > lim else (-lim if fin < -lim else fin)
            req.answer(d, modes.mode, modes.authority)

    def _local_limit_now(self) -> float:
        """LOCAL's limit: ±``modes.local_limit_deg``, and under way (the last ship speed
        above ``modes.zero_speed_max_kn``) the CONVENTIONAL speed limit as well, as ZERO_SPEED
        has it. Before, an operator at 18 kn could drive 40° where CONVENTIONAL allows 22°."""
        lim = self._local_limit
        if self.ship_speed_kn > self._zs_max_kn:
            conv = speed_limit_rad(self._speed_points, self.ship_speed_kn)
            lim = conv if conv < lim else lim
        return lim

    def _command(self, mode: Mode) -> float:
        if mode is Mode.PARK:
            lim = self._local_limit
            c = 0.0
        elif mode is Mode.CONVENTIONAL:
            lim = speed_limit_rad(self._speed_points, self.ship_speed_kn)
            c = self.ccu_command_rad
        elif mode is Mode.ZERO_SPEED:
            lim = self._zs_limit
            if self.ship_speed_kn > self._zs_max_kn:
                conv = speed_limit_rad(self._speed_points, self.ship_speed_kn)
                lim = conv if conv < lim else lim
            c = self.ccu_command_rad
        else:  # LOCAL
            lim = self._local_limit_now()
            c = self.setpoint_rad
        self.limit_rad = lim
        return lim if c > lim else (-lim if c < -lim else c)

    def _node_state(self) -> int:
        mode = self.modes.mode
        if mode is Mode.INIT:
            return NODE_BOOT
        if mode is Mode.FAULT:
            return NODE_FAULT
        for f in self.sup.faults:
            if f.level is not Level.NONE:
                return NODE_DEGRADED
        return NODE_OPERATIONAL

    def _send_status(self) -> None:
        if not self.cfg.service.can_status:
            return
        tel = self.servo.telemetry
        self.bus.send(
            self._status.refill(
                self._status_msg,
                int(self.modes.mode),
                int(self.modes.authority),
                self.fin_rad / DEG,
                tel.planned_reference_rad / DEG if self._servo_running else self.fin_rad / DEG,
                self.servo.swash_setpoint_rad / DEG if self._servo_running else 0.0,
                self.sup.bits(),
            )
        )

    def _send_heartbeat(self, node_state: int) -> None:
        if not self.cfg.service.can_status:
            return
        uptime = (self.x.now_ns - self.start_ns) * 1e-9
        self.bus.send(
            self._heartbeat.refill(self._heartbeat_msg, node_state, uptime if uptime > 0 else 0.0)
        )

    def _send_diag(self) -> None:
        if not self.cfg.service.can_status:
            return
        tel = self.servo.telemetry
        p99 = self.lateness_p99_ns()  # over the last diagnostics window only
        d = tel.disturbance_estimate
        self.bus.send(
            self._diag.refill(
                self._diag_msg,
                self.overruns % 128,
                tel.qp_fallbacks % 128,
                min(self._qp_iter_max, 255),
                min(p99 / 1000.0, 16383.0),
                d / DEG if math.isfinite(d) else 0.0,
            )
        )
        self._qp_iter_max = 0

    def lateness_p99_ns(self, window: int | None = None) -> int:
        """p99 lateness over the last ``window`` ticks (default: one diagnostics period)."""
        ring = self.lateness
        n = min(ring.count, window or self._diag_every)
        if n == 0:
            return 0
        vals = ring.last(n)
        vals.sort()
        return vals[min(n - 1, math.ceil(0.99 * n) - 1)]

    def _publish(self, now: int) -> None:
        b = self.board
        self._published_ns = now
        b.seq += 1  # odd: a write in progress (StatusBoard.read retries)
        try:
            b.ticks = self.ticks
            b.now_ns = now
            b.mode = self.modes.mode
            b.authority = self.modes.authority
            b.fin_rad = self.fin_rad
            b.swash_rad = self.swash_rad
            b.command_rad = self.command_rad
            tel = self.servo.telemetry
            # as in ControllerStatus: without a running servo (STANDBY, FAULT …) there is no
            # plan and no set-point (before, the last active mode's values were shown)
            running = self._servo_running
            b.planned_rad = tel.planned_reference_rad if running else self.fin_rad
            b.swash_setpoint_rad = self.servo.swash_setpoint_rad if running else 0.0
            b.valve_a = self.valve_a
            b.fault_bits = self.sup.bits()
            b.ship_speed_kn = self.ship_speed_kn
            b.ccu_command_rad = self.ccu_command_rad
            b.ccu_fresh = self.ccu_last_ns >= 0 and now - self.ccu_last_ns <= self._ccu_timeout_ns
            b.ccu_node_state = self.ccu_node_state if self._ccu_heartbeat_fresh(now) else -1
            b.setpoint_rad = self.setpoint_rad
            b.limit_rad = self.limit_rad
            b.overruns = self.overruns
            b.missed_ticks = self.missed_ticks
            b.fin_deadline_misses = self.fin_deadline_misses
            b.ccu_ignored = self.modes.ccu_ignored
            b.refused = self.modes.refused
            b.ccu_lost = self.ccu_lost
            b.e2e_errors = self.e2e_total
            b.implausible_samples = self.implausible_samples
            b.solver_fallbacks = tel.qp_fallbacks
            b.estimator_resets = tel.estimator_resets
            b.rejected_inputs = tel.rejected_inputs
            b.bus_healthy = self.x.bus_healthy  # as supervision saw it: open and proven
            b.stopping = self.stopping
            b.foreign_valve_commands = self.foreign_valve_commands
            x = self.x
            b.hpu_fresh = x.hpu_last_ns >= 0 and not self.sup.hpu_stale
            b.hpu_pressure_pa = x.system_pressure_pa
            b.hpu_charge_pa = x.charge_pressure_pa
            b.hpu_oil_level = x.oil_level
            b.hpu_oil_temp_c = x.oil_temp_c
            b.hpu_motor_running = self.hpu_motor.value
            b.hpu_filter_clogged = self.hpu_filter.value
            b.fin_sample = _sample_state(x.fin_last_ns, now, self._fin_timeout_ns)
            b.swash_sample = _sample_state(x.swash_last_ns, now, self._swash_timeout_ns)
        finally:  # even again even if a telemetry read raised: readers must not starve
            b.seq += 1

    # -- status for the socket (called from other threads) ----------------------------------
    def status(self) -> dict[str, Any]:
        """The status document of ``finctl status --json`` (built off the real-time thread)."""
        s = self.board.read()
        hold_ns = round(self.cfg.supervision.warning_hold_s * 1e9)
        now = s["now_ns"]
        bits = s["fault_bits"]
        names = [n for i, n in enumerate(FAULT_BITS) if bits >> i & 1]
        recent = [
            f.name
            for f in self.sup.faults
            if f.name not in names and f.last_warning_ns >= 0 and now - f.last_warning_ns <= hold_ns
        ]
        # a window of recent ticks only: sorting holds the GIL, and the loop needs it
        lat = self.lateness.last(STATUS_WINDOW)
        lat_p = percentiles_us(lat)
        fin_p = percentiles_us(self.fin_step.last(STATUS_WINDOW // self.servo.decimation))
        mode = s["mode"]
        # how old this copy is: the loop publishes every status period, so more means the
        # loop is stalled (or stopped)
        age_s = max(0.0, (self.clock.monotonic_ns() - now) * 1e-9) if s["ticks"] else None
        return {
            "age_s": None if age_s is None else round(age_s, 3),
            "status_period_s": self.cfg.service.status_period_s,  # how often it is published
            "mode": mode.name if isinstance(mode, Mode) else "INIT",
            "authority": s["authority"].name if isinstance(s["authority"], Authority) else "?",
            "fin_angle_deg": round(s["fin_rad"] / DEG, 3),
            # the angles' last samples: "fresh" (within the sensor's timeout), "stale" (the
            # value shown is the last one) or "none" (no sample yet: the value means nothing)
            "fin_sample": SAMPLE_NAMES[s["fin_sample"]],
            "command_deg": round(s["command_rad"] / DEG, 3),
            "swash_deg": round(s["swash_rad"] / DEG, 3),
            "swash_sample": SAMPLE_NAMES[s["swash_sample"]],
            "planned_deg": round(s["planned_rad"] / DEG, 3),
            "swash_setpoint_deg": round(s["swash_setpoint_rad"] / DEG, 3),
            "valve_ma": round(s["valve_a"] * 1000.0, 4),
            "limit_deg": round(s["limit_rad"] / DEG, 3),
            "setpoint_deg": round(s["setpoint_rad"] / DEG, 3),
            "ship_speed_kn": round(s["ship_speed_kn"], 2),
            "ccu": {
                "fresh": bool(s["ccu_fresh"]),
                # its heartbeat's NodeState; None without a heartbeat within its timeout
                "node_state": (
                    NODE_STATE_NAMES[s["ccu_node_state"]] if s["ccu_node_state"] >= 0 else None
                ),
                "command_deg": round(s["ccu_command_rad"] / DEG, 3),
                "ignored": s["ccu_ignored"],
                "lost": s["ccu_lost"],
            },
            "faults": names,
            "recent_warnings": recent,
            "fault_counts": {f.name: f.count for f in self.sup.faults if f.count},
            "refused_requests": s["refused"],
            "e2e_errors": s["e2e_errors"],
            # per input frame (ints the loop increments: a copy, read off the RT thread)
            "e2e_errors_by_frame": dict(self.e2e_errors),
            "implausible_samples": s["implausible_samples"],
            # ValveCommand frames from another sender (a second master on the bus)
            "foreign_valve_commands": s["foreign_valve_commands"],
            "fin_law": {  # the law's cumulative counts (FinLoopTelemetry)
                "solver_fallbacks": s["solver_fallbacks"],
                "estimator_resets": s["estimator_resets"],
                "rejected_inputs": s["rejected_inputs"],
            },
            "hpu": self._hpu_status(s),
            "bus_healthy": bool(s["bus_healthy"]),
            # the bus's own counters (live ints; ManagedBus.stats), e.g. error frames
            "can": self._bus_counters(),
            "controller": self.cfg.controller.name,
            "loop": {
                "ticks": s["ticks"],
                "rate_hz": self.cfg.loop.rate_hz,
                "fin_rate_hz": self.cfg.loop.fin_rate_hz,
                "lateness_p50_us": lat_p["p50"],
                "lateness_p99_us": lat_p["p99"],
                "lateness_max_us": lat_p["max"],
                "lateness_max_since_start_us": round(self.lateness_max_ns / 1000.0, 1),
                "overruns": s["overruns"],
                "missed_ticks": s["missed_ticks"],
                "fin_step_p99_us": fin_p["p99"],
                "tick_work_p99_us": percentiles_us(self.tick_work.last(STATUS_WINDOW))["p99"],
                "fin_deadline_misses": s["fin_deadline_misses"],
                "servo_errors": self.servo_errors,
                "tick_errors": self.tick_errors,
                "window_ticks": len(lat),
            },
            "stopping": bool(s["stopping"]),
            # events the log queue lost while full (the oldest go first: never silent)
            "log_dropped": self.log.dropped,
        }

    @staticmethod
    def _hpu_status(s: dict[str, Any]) -> dict[str, Any]:
        """The last HpuStatus frame's values; null before the first one."""
        if s["hpu_motor_running"] < 0:
            return dict.fromkeys(HPU_STATUS_KEYS) | {"fresh": False}
        return {
            "fresh": bool(s["hpu_fresh"]),
            "line_pressure_max_mpa": round(s["hpu_pressure_pa"] * 1e-6, 2),
            "charge_pressure_mpa": round(s["hpu_charge_pa"] * 1e-6, 2),
            "oil_level_pct": round(s["hpu_oil_level"] * 100.0, 1),
            "oil_temperature_c": round(s["hpu_oil_temp_c"], 1),
            "motor_running": s["hpu_motor_running"] == 1,
            "filter_clogged": s["hpu_filter_clogged"] == 1,
        }

    def _bus_counters(self) -> dict[str, Any]:
        stats = getattr(self.bus, "stats", None)
        if stats is None:  # a bare bus (tests): no counters
            return {}
        keys = (
            "frames_sent",
            "frames_received",
            "send_failures",
            "recv_errors",
            "error_frames",
            "frames_filtered",
            "reconnects",
            "last_error",
        )
        st = stats()
        return {k: st[k] for k in keys if k in st}

    def faults_detail(self) -> dict[str, Any]:
        """Every fault's record (``finctl faults``)."""
        s = self.board.read()
        out = {}
        for f in self.sup.faults:
            d = f.as_dict()
            for k in ("first_seen_ns", "last_seen_ns"):
                v = d.pop(k)
                d[k.replace("_ns", "_s")] = (
                    None if v is None else round((v - self.start_ns) * 1e-9, 4)
                )
            out[f.name] = d
        # the fault times are read live: so is "now" (the board's snapshot could be older
        # than the newest last_seen)
        now_ns = max(s["now_ns"], self.x.now_ns)
        return {"faults": out, "now_s": round((now_ns - self.start_ns) * 1e-9, 4)}
