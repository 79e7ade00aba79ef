"""``fincontroller bench loop``: the real loop, real clock, virtual bus, plant in lock-step.

The daemon's :class:`~fincontroller.runtime.loop.ControlLoop` runs on the real monotonic
clock (absolute deadlines, sleep + spin) at ``--rate-hz`` for ``--seconds``. Behind it, in
the same thread, the nonlinear plant of :mod:`hil.plant` steps one base tick per tick with
the valve current the loop last sent, and sends the sensor, HPU and CCU frames over a
python-can ``virtual`` bus: that work happens in the clock's sleep before each deadline, so
it only eats slack; if it ever made a tick late, that lateness is measured like any other.
The CCU puts the loop in ZERO_SPEED and commands a ±20° sine (0.25 Hz), so the fin loop
(``--controller``) really controls the plant throughout. Printed figures are measured.

``--alloc [TICKS]`` instead traces what steady-state ticks allocate (:func:`measure_allocations`:
tracemalloc, FakeClock, the plant node in lock-step).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import Any

import can

from fincontroller.bench.host import read_cpu_ticks, steal_fraction
from fincontroller.cliutil import positive_int, positive_seconds

DEG = math.pi / 180.0
#: supervision relaxed so that scheduler stalls of a shared machine do not latch FAULT or park
#: the fin (either would stop the fin loop whose timing is measured); printed with the results
BENCH_LIMITS = (
    "supervision.sensor_timeout_cycles=50",
    "supervision.overrun_trip_streak=10000",
    "supervision.bus_trip_s=10",
    "modes.ccu_timeout_s=10",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rate-hz", type=int, default=None, help="base tick rate (default 1000)")
    p.add_argument("--seconds", type=positive_seconds, default=None, help="duration (default 30)")
    p.add_argument("--controller", default=None, help="pid1 | pid2 | mpc (default: mpc if built)")
    p.add_argument(
        "--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
        help="service configuration override (e.g. realtime.sched_fifo_priority=80)",
    )  # fmt: skip
    p.add_argument(
        "--baseline", action="store_true",
        help="first run an empty loop (same clock, no work): the machine's own lateness",
    )  # fmt: skip
    p.add_argument(
        "--production-limits", action="store_true",
        help="keep production supervision (a stall of the machine then latches FAULT and "
        "the fin loop stops running, so its timing is no longer measured)",
    )  # fmt: skip
    p.add_argument(
        "--alloc", type=positive_int, nargs="?", const=2000, default=None, metavar="TICKS",
        help="instead: what TICKS (2000) steady-state ticks allocate (tracemalloc, FakeClock)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object")


class PlantNode:
    """The plant and its sensors/HPU/CCU on the other end of the virtual bus."""

    def __init__(
        self, channel: str, tick_s: float, amplitude_deg: float = 20.0, *, lockstep: bool = False
    ) -> None:
        from fincontroller.can.codec import Codec
        from hil.params import load_plant_params
        from hil.plant import FinEhssPlant

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.codec = Codec()
        self.fin = self.codec.encoder("FinAngleSensor")
        self.swash = self.codec.encoder("SwashAngleSensor")
        self.hpu = self.codec.encoder("HpuStatus")
        self.ccu = self.codec.encoder("CcuCommand")
        self.valve_id = self.codec.frame_id("ValveCommand")
        self.plant = FinEhssPlant(load_plant_params(), speed_kn=0.0)
        self.plant.reset(0.0, 0.0)
        self.tick_s = tick_s
        self.k = 0
        self.current_a = 0.0
        self.amplitude_deg = amplitude_deg
        self.step_ns: list[int] = []
        self._next_slow_ns = 0
        self.lockstep = lockstep  # HPU/CCU every 10th step, not on real time (FakeClock runs)
        self.record = not lockstep  # step durations into step_ns (a list that grows)

    def step(self) -> None:
        t0 = time.perf_counter_ns()
        bus = self.bus
        while (msg := bus.recv(timeout=0)) is not None:
            if msg.arbitration_id == self.valve_id:
                _, sig = self.codec.decode(msg)
                self.current_a = sig["ValveCurrent"] * 1e-3 if sig["ValveEnable"] else 0.0
        p = self.plant
        p.advance(self.current_a, self.tick_s)
        bus.send(self.fin.pack(p.fin_angle_rad / DEG))
        bus.send(self.swash.pack(p.swash_angle_rad / DEG))
        k = self.k
        now = time.monotonic_ns()
        if k % 10 == 0 if self.lockstep else now >= self._next_slow_ns:
            # HPU/CCU free-run on real time, as real nodes do (lock-step: every 10 ms of plant)
            self._next_slow_ns = now + 10_000_000
            st = p.state
            bus.send(self.hpu.pack(0, 1, st.p_a_pa * 1e-6, st.p_b_pa * 1e-6, 1.5, 80, 40))
            t = k * self.tick_s  # the plant's (lock-step) time
            cmd = self.amplitude_deg * math.sin(2 * math.pi * 0.25 * t) if t > 0.5 else 0.0
            mode = 4 if t >= 0.2 else 0  # ZERO_SPEED once the loop is out of INIT
            bus.send(self.ccu.pack(mode, cmd, 0.0, 0))
        self.k = k + 1
        if self.record:
            self.step_ns.append(time.perf_counter_ns() - t0)

    def close(self) -> None:
        self.bus.shutdown()


class LockstepClock:
    """Real clock whose sleep first runs the plant node (lock-step, same thread)."""

    def __init__(self, inner: Any, node: PlantNode) -> None:
        self.inner = inner
        self.node = node
        self.monotonic_ns = inner.monotonic_ns

    def sleep_until(self, deadline_ns: int) -> None:
        self.node.step()
        self.inner.sleep_until(deadline_ns)


def empty_loop_lateness(rate_hz: int, ticks: int, spin_us: int) -> dict[str, Any]:
    """Lateness of the same sleep-then-spin clock with no work at all (the environment)."""
    from fincontroller.runtime.loop import RealClock, percentiles_us

    clock = RealClock(spin_ns=spin_us * 1000)
    period = round(1e9 / rate_hz)
    late: list[int] = []
    missed = 0
    deadline = clock.monotonic_ns() + period
    for _ in range(ticks):
        clock.sleep_until(deadline)
        late.append(clock.monotonic_ns() - deadline)
        deadline += period
        now = clock.monotonic_ns()
        if now > deadline:
            skip = (now - deadline) // period + 1
            missed += skip
            deadline += skip * period
    return {"lateness_us": percentiles_us(late), "missed_ticks": missed}


def run_bench(
    rate_hz: int,
    seconds: float,
    controller: str | None,
    overrides: list[str],
    baseline: bool = False,
    production_limits: bool = False,
) -> dict[str, Any]:
    from fincontroller.can.bus import ManagedBus
    from fincontroller.can.codec import LOOP_RECEIVES, Codec
    from fincontroller.control.registry import available_controllers, build_fin_servo
    from fincontroller.runtime.loop import ControlLoop, RealClock, percentiles_us
    from fincontroller.runtime.rt import apply_thread_settings, freeze_gc
    from fincontroller.service_config import bus_config, controller_config, service_config_from

    ticks = max(1, round(rate_hz * seconds))
    overrides = [*(() if production_limits else BENCH_LIMITS), *overrides]
    channel = f"bench-loop-{os.getpid()}"
    tree = {
        "can": {"interface": "virtual", "channel": channel},
        "service": {"socket": "/nonexistent/bench.sock"},
        # the fin loop every 5th tick, as in production (--set loop.fin_rate_hz=… to change)
        "loop": {
            "rate_hz": rate_hz,
            "fin_rate_hz": max(1, rate_hz // 5),
            "history_ticks": max(100, ticks),
        },
    }
    cfg = service_config_from(tree, overrides)
    ccfg = controller_config(cfg)
    name = controller or ("mpc" if "mpc" in available_controllers(ccfg) else "pid1")
    servo = build_fin_servo(name, ccfg)
    codec = Codec(cfg.can.dbc)
    bus = ManagedBus(bus_config(cfg), receive=LOOP_RECEIVES, codec=codec)
    bus.reconnect_in_background()  # as the service does (idle while the bus is up)
    node = PlantNode(channel, 1.0 / rate_hz)
    clock = LockstepClock(RealClock(spin_ns=cfg.loop.spin_us * 1000), node)
    loop = ControlLoop(cfg, servo, bus, codec, clock)
    loop.warm_up()
    rt = [r.as_dict() for r in apply_thread_settings(cfg.realtime)]
    frozen = freeze_gc(cfg.realtime)
    if frozen is not None:
        rt.append(frozen.as_dict())
    modes_seen: set[str] = set()
    trips: list[dict[str, Any]] = []

    def watch(event: str, f: dict[str, Any]) -> None:
        if "mode" in f:
            modes_seen.add(str(f["mode"]))
        if event == "fault_trip":
            trips.append({"tripped": f["tripped"], "from": f["from"]})

    base = empty_loop_lateness(rate_hz, ticks, cfg.loop.spin_us) if baseline else None
    load0, steal0 = os.getloadavg(), read_cpu_ticks()
    wall0 = time.perf_counter()
    loop.start()
    loop.run(max_ticks=ticks)
    wall = time.perf_counter() - wall0
    load1, steal1 = os.getloadavg(), read_cpu_ticks()
    loop.log.drain(watch)
    status = loop.status()
    node.close()
    bus.close()
    plant_step = percentiles_us(node.step_ns)
    return {
        "rate_hz": rate_hz,
        "ticks": loop.ticks,
        "seconds": round(wall, 3),
        "controller": name,
        "lateness_us": percentiles_us(loop.lateness.values()),
        "overruns": loop.overruns,
        "missed_ticks": loop.missed_ticks,
        "fin_step_us": percentiles_us(loop.fin_step.values()),
        "fin_steps": loop.fin_step.count,
        "tick_work_us": percentiles_us(loop.tick_work.values()),
        "fin_deadline_misses": loop.fin_deadline_misses,
        "plant_node_step_us": plant_step,
        "final_mode": status["mode"],
        "modes_seen": sorted(modes_seen),
        "faults": status["faults"],
        "fault_counts": status["fault_counts"],
        "trips": trips,
        "supervision_overrides": [] if production_limits else list(BENCH_LIMITS),
        "baseline_empty_loop": base,
        "loadavg_1min": [round(load0[0], 2), round(load1[0], 2)],
        "steal_s": None
        if steal0 is None or steal1 is None
        else (steal1.steal - steal0.steal) / os.sysconf("SC_CLK_TCK"),
        "steal_fraction": steal_fraction(steal0, steal1),
        "realtime": rt,
        "python": sys.version.split()[0],
    }


class DeferredBus:
    """A ManagedBus whose I/O happens outside the measured tick (for :func:`measure_allocations`).

    ``prefetch()`` drains the real bus before the tick; in the tick ``drain`` hands those
    frames over (list handling as ``ManagedBus.drain``: cleared, appended) and ``send`` copies
    the frame into a preallocated slot (the loop re-fills one frame object per message, and may
    send the same object twice in a tick); ``flush()`` sends the slots on the real bus after
    the tick. What is traced in the tick is then the loop's own code.
    """

    def __init__(self, bus: Any) -> None:
        self.bus = bus
        self.healthy = True
        self._pre: list[can.Message] = []
        self._into: list[can.Message] | None = None
        self._tx = [can.Message(data=bytearray(8), is_extended_id=False) for _ in range(16)]
        self._n = 0

    def prefetch(self) -> None:
        """Drain the real bus; release the loop's previous frames (not freed in the tick)."""
        if self._into is not None:
            self._into.clear()
        self.bus.drain(64, self._pre)

    def drain(self, max_frames: int, into: list[can.Message] | None = None) -> list[can.Message]:
        out = into if into is not None else []
        self._into = into
        out.clear()
        for msg in self._pre:
            out.append(msg)
        return out

    def send(self, msg: can.Message) -> bool:
        slot = self._tx[self._n]  # the frame's content now, in place (no allocation)
        slot.arbitration_id = msg.arbitration_id
        slot.is_extended_id = msg.is_extended_id
        slot.dlc = msg.dlc
        slot.data[:] = msg.data  # resized in place to the frame's length
        self._n += 1
        return True

    def flush(self) -> None:
        for i in range(self._n):
            self.bus.send(self._tx[i])
        self._n = 0


def measure_allocations(
    ticks: int = 2000,
    controller: str = "pid1",
    overrides: list[str] | tuple[str, ...] = (),
    *,
    deferred: bool = False,
) -> dict[str, Any]:
    """What the loop's steady-state ticks allocate (tracemalloc), in lock-step on FakeClock.

    The daemon's loop runs against the virtual bus with the hil plant node in lock-step, in
    ZERO_SPEED tracking the node's sine, with production supervision. After 1.5 s of warm-up,
    for each of ``ticks`` ticks: the node steps (not measured), then ``ControlLoop.cycle``
    runs traced. Per tick: ``peak_bytes`` = traced peak above the tick's start (what the
    tick's temporaries need at once). ``blocks_grown`` = traced blocks alive at the end minus
    at the start of the measured ticks (a tick that keeps anything grows it with ``ticks``).
    With ``deferred`` the bus I/O is done outside the traced tick (:class:`DeferredBus`): the
    loop's own code, without python-can's. The GC is disabled while measuring.
    """
    import gc
    import tracemalloc
    from array import array

    from fincontroller.can.bus import ManagedBus
    from fincontroller.can.codec import LOOP_RECEIVES, Codec
    from fincontroller.control.registry import build_fin_servo
    from fincontroller.runtime.loop import ControlLoop, FakeClock, percentiles_us
    from fincontroller.service_config import bus_config, controller_config, service_config_from

    rate_hz = 1000
    channel = f"bench-alloc-{os.getpid()}"
    tree = {
        "can": {"interface": "virtual", "channel": channel},
        "service": {"socket": "/nonexistent/bench.sock"},
        "loop": {"rate_hz": rate_hz, "fin_rate_hz": rate_hz // 5, "history_ticks": 1000},
    }
    cfg = service_config_from(tree, list(overrides))
    servo = build_fin_servo(controller, controller_config(cfg))
    codec = Codec(cfg.can.dbc)
    real_bus = ManagedBus(bus_config(cfg), receive=LOOP_RECEIVES, codec=codec)
    bus = DeferredBus(real_bus) if deferred else real_bus
    node = PlantNode(channel, 1.0 / rate_hz, lockstep=True)
    clock = FakeClock()
    loop = ControlLoop(cfg, servo, bus, codec, clock)
    prefetch = bus.prefetch if deferred else _nothing
    flush = bus.flush if deferred else _nothing
    loop.warm_up()
    loop.start()
    deadline = clock.monotonic_ns() + loop.period_ns
    for _ in range(1500):  # INIT -> STANDBY -> ZERO_SPEED, the sine running
        node.step()
        prefetch()
        deadline = loop.cycle(deadline)
        flush()
    mode0 = loop.modes.mode.name
    peak = array("q", bytes(8 * ticks))
    trace = tracemalloc.get_traced_memory
    gc.disable()
    tracemalloc.start(1)
    try:
        blocks0 = _traced_blocks(tracemalloc.take_snapshot())
        for k in range(ticks):
            node.step()
            prefetch()
            cur0 = trace()[0]
            tracemalloc.reset_peak()
            deadline = loop.cycle(deadline)
            top = trace()[1]
            flush()
            peak[k] = top - cur0
        while node.bus.recv(timeout=0) is not None:  # what the last tick sent is not kept
            pass
        blocks1 = _traced_blocks(tracemalloc.take_snapshot())
    finally:
        tracemalloc.stop()
        gc.enable()
    mode1 = loop.modes.mode.name
    loop.log.drain(lambda e, f: None)
    node.close()
    real_bus.close()

    def pct(a: array) -> dict[str, float | None]:  # percentiles_us works in ns -> µs
        p = percentiles_us([v * 1000 for v in a])
        return {k: None if v is None else round(v) for k, v in p.items()}

    return {
        "controller": controller,
        "ticks": ticks,
        "mode": mode1 if mode1 == mode0 else f"{mode0} -> {mode1}",
        "faults": loop.status()["faults"],
        "peak_bytes": pct(peak),
        "blocks_grown": blocks1 - blocks0,
    }


def _nothing() -> None:
    pass


def _traced_blocks(snapshot: Any) -> int:
    """Blocks traced in ``snapshot``, tracemalloc's own bookkeeping left out."""
    import tracemalloc

    own = snapshot.filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    return sum(stat.count for stat in own.statistics("filename"))


def main(args: argparse.Namespace) -> int:
    from fincontroller.settings import ConfigError

    if args.alloc is not None:
        ignored = [
            flag
            for flag, given in (
                ("--rate-hz", args.rate_hz is not None),
                ("--seconds", args.seconds is not None),
                ("--baseline", args.baseline),
                ("--production-limits", args.production_limits),
            )
            if given
        ]
        if ignored:  # before: accepted and ignored (the count runs 1 kHz lock-step ticks)
            print(
                f"fincontroller bench loop: --alloc counts TICKS lock-step ticks at 1 kHz; "
                f"{', '.join(ignored)} do not apply to it",
                file=sys.stderr,
            )
            return 2
        try:
            res = {
                kind: measure_allocations(
                    max(1, args.alloc),
                    args.controller or "pid1",
                    args.overrides,
                    deferred=kind == "loop_own_code",
                )
                for kind in ("loop_own_code", "with_virtual_bus")
            }
        except (ConfigError, ValueError) as exc:
            print(f"fincontroller bench loop: {exc}", file=sys.stderr)
            return 2
        print(
            json.dumps(res) if args.json else "\n".join(_alloc_text(k, r) for k, r in res.items())
        )
        return 0
    try:
        out = run_bench(
            1000 if args.rate_hz is None else args.rate_hz,
            30.0 if args.seconds is None else args.seconds,
            args.controller,
            args.overrides,
            args.baseline,
            args.production_limits,
        )
    except (ConfigError, ValueError) as exc:
        print(f"fincontroller bench loop: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
        return 0
    lat, fin = out["lateness_us"], out["fin_step_us"]
    print(
        f"loop {out['rate_hz']} Hz, {out['ticks']} ticks in {out['seconds']} s, "
        f"controller {out['controller']}, final mode {out['final_mode']}"
    )
    print(f"lateness us  p50 {lat['p50']}  p99 {lat['p99']}  max {lat['max']}")
    print(f"overruns {out['overruns']}  missed ticks {out['missed_ticks']}")
    w = out["tick_work_us"]
    print(f"tick work us (start to end)  p50 {w['p50']}  p99 {w['p99']}  max {w['max']}")
    print(
        f"fin step us  p50 {fin['p50']}  p99 {fin['p99']}  max {fin['max']}  "
        f"({out['fin_steps']} steps, {out['fin_deadline_misses']} past their deadline)"
    )
    print(f"faults {out['faults'] or 'none'}  counts {out['fault_counts']}")
    if out["baseline_empty_loop"]:
        b = out["baseline_empty_loop"]["lateness_us"]
        print(f"empty loop (machine) lateness us  p50 {b['p50']}  p99 {b['p99']}  max {b['max']}")
    share = out["steal_fraction"]
    print(
        f"load average {out['loadavg_1min']}  steal {out['steal_s']} s"
        + ("" if share is None else f" ({100 * share:.1f} % of the CPU time)")
    )
    if out["supervision_overrides"]:
        print(f"bench supervision overrides: {' '.join(out['supervision_overrides'])}")
    return 0


def _alloc_text(kind: str, r: dict[str, Any]) -> str:
    p = r["peak_bytes"]
    what = "the loop's own code (bus I/O outside)" if kind == "loop_own_code" else "virtual bus"
    return (
        f"{r['ticks']} steady-state ticks, {what} ({r['controller']}, {r['mode']}, faults "
        f"{r['faults'] or 'none'}): traced peak above the tick's start bytes  p50 {p['p50']}  "
        f"p99 {p['p99']}  max {p['max']};  blocks grown over the ticks {r['blocks_grown']}"
    )
