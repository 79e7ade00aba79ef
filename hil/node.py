"""``fin-hil plant``: the simulated fin EHSS as a real-time CAN node.

Every 1 ms (absolute deadlines on the monotonic clock) the node drains the bus, takes the
newest valid ``ValveCommand`` (E2E-checked; the valve goes neutral when commands stop for
``node.valve_timeout_s``), advances the plant of :mod:`hil.plant` by the elapsed whole
milliseconds, and sends ``FinAngleSensor`` and ``SwashAngleSensor``; ``HpuStatus`` and
``PlantHeartbeat`` follow at their DBC cycle times. Ship speed comes from the CCU's
``CcuCommand`` (the loading device's input). Faults are injected as :mod:`hil.faults`
describes. On SIGTERM/SIGINT it stops and, with ``node.trace`` set, writes the ground truth
(monotonic time, fin and swashplate angle, valve current, line pressures) as ``.npz``.

    fin-hil plant [--config FILE] [--set KEY=VALUE]… [--fault SPEC]…
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import LOOP_INPUTS, Codec, CounterMonitor, E2EError
from fincontroller.cliutil import fifo_priority
from fincontroller.settings import ConfigError, apply_overrides, bounded, from_mapping, load_yaml
from hil.faults import ActiveFaults, FaultSpec, check_fault, parse_fault
from hil.params import TICK_S, load_plant_params
from hil.plant import FinEhssPlant
from hil.rtprio import raise_to_fifo
from hil.sensors import AngleSensor
from hil.stalls import report_stall

DEG = math.pi / 180.0
MAX_SAMPLES_PER_TICK = 5  # after a stall, the newest few samples go out, one frame each


@dataclass(frozen=True)
class NodeSection:
    valve_timeout_s: float = bounded(0.02, min=0.002, max=1.0, doc="neutral after this silence")
    initial_deg: float = bounded(0.0, min=-45.0, max=45.0)
    speed_kn: float = bounded(0.0, min=0.0, max=35.0, doc="until the CCU sends one")
    speed_from_ccu: bool = True
    duration_s: float | None = bounded(None, min=0.0, doc="stop by itself after this long")
    trace: str | None = bounded(None, doc="write the ground truth here (.npz) at exit")
    fault_file: str | None = bounded(
        None, doc="on SIGUSR1 the node reads fault specs (JSON list) from here, times from now"
    )
    oil_temperature_c: float = bounded(45.0, min=-40.0, max=150.0)
    oil_level_pct: float = bounded(80.0, min=0.0, max=100.0)
    seed: int = 0
    max_catchup_ticks: int = bounded(
        3, min=1, max=1000, doc="a longer stall of this process freezes the plant's time"
    )
    stall_report_ms: float = bounded(
        50.0, min=1.0, doc="a stall of this process at least this long is reported on stderr"
    )


@dataclass(frozen=True)
class PlantNodeConfig:
    can: BusConfig = field(default_factory=lambda: BusConfig(interface="virtual", channel="fin0"))
    plant: list[str] = field(default_factory=list)  # KEY=VALUE on hil/plant.yaml
    node: NodeSection = field(default_factory=NodeSection)
    faults: list[FaultSpec] = field(default_factory=list)


def load_node_config(
    path: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    faults: list[str] | tuple[str, ...] = (),
) -> PlantNodeConfig:
    """Config file (optional) + ``--set`` overrides + ``--fault`` specs, validated."""
    tree: dict[str, Any] = {"can": {}, "plant": [], "node": {}, "faults": []}
    if path:
        loaded = load_yaml(path)
        unknown = set(loaded) - set(tree)
        if unknown:
            raise ConfigError(f"{sorted(unknown)[0]}: unknown key (known: {', '.join(tree)})")
        tree.update(loaded)
    for name, default in (("interface", "virtual"), ("channel", "fin0")):
        tree["can"].setdefault(name, default)
    for key in [n for n in BusConfig.__dataclass_fields__ if n not in tree["can"]]:
        tree["can"][key] = getattr(BusConfig(), key)
    for key in NodeSection.__dataclass_fields__:
        tree["node"].setdefault(key, getattr(NodeSection(), key))
    tree = apply_overrides(tree, overrides)
    cfg = from_mapping(PlantNodeConfig, tree)
    for i, spec in enumerate(cfg.faults):
        check_fault(spec, f"faults[{i}]")
    extra = [parse_fault(f) for f in faults]
    if extra:
        cfg = PlantNodeConfig(cfg.can, cfg.plant, cfg.node, [*cfg.faults, *extra])
    # refuse a bad plant override (also one that does not fit TICK_S) before touching the bus
    load_plant_params(cfg.plant, tick_s=TICK_S)
    if cfg.node.trace and not Path(cfg.node.trace).resolve().parent.is_dir():
        # found now, not after the whole run (before: a FileNotFoundError at exit)
        raise ConfigError(f"node.trace: no such folder for {cfg.node.trace}")
    return cfg


class PlantNode:
    """The node's state and one tick of work; :meth:`run` is the real-time loop."""

    def __init__(self, cfg: PlantNodeConfig, bus: ManagedBus | None = None) -> None:
        self.cfg = cfg
        self.codec = Codec()
        self.params = load_plant_params(cfg.plant, tick_s=TICK_S)
        self.plant = FinEhssPlant(self.params, speed_kn=cfg.node.speed_kn)
        self.plant.reset(cfg.node.initial_deg * DEG, 0.0)
        self.speed_kn = cfg.node.speed_kn
        self.bus = bus or ManagedBus(cfg.can, receive=("ValveCommand", "CcuCommand"))
        self.decoder = self.codec.decoder(("ValveCommand", "CcuCommand"))
        # a ValveCommand whose alive counter does not advance (a stuck sender repeating one
        # frame) is no fresh command: it must not feed the valve watchdog
        self.valve_counter = CounterMonitor()
        self.ccu_counter = CounterMonitor()
        self._valve_id = self.codec.frame_id("ValveCommand")
        # the frames the controller and this node act on: never sent as ``garbage``
        self._reserved_ids = frozenset(
            self.codec.frame_id(name) for name in (*LOOP_INPUTS, "ValveCommand")
        )
        self.enc_fin = self.codec.encoder("FinAngleSensor")
        self.enc_swash = self.codec.encoder("SwashAngleSensor")
        self.enc_hpu = self.codec.encoder("HpuStatus")
        self.enc_hb = self.codec.encoder("PlantHeartbeat")
        rng = np.random.default_rng(cfg.node.seed)
        self.rng, rng_fin, rng_swash = rng.spawn(3)
        s = self.params.sensors
        self.fin_sensor = AngleSensor(
            s.fin_resolution_deg * DEG,
            s.fin_noise_deg * DEG,
            round(s.fin_delay_s / TICK_S),
            rng_fin,
        )
        self.swash_sensor = AngleSensor(
            s.swash_resolution_deg * DEG, s.swash_noise_deg * DEG,
            round(s.swash_delay_s / TICK_S), rng_swash,
        )  # fmt: skip
        self.fin_sensor.reset(self.plant.fin_angle_rad)
        self.swash_sensor.reset(0.0)
        self.fin_meas = self.plant.fin_angle_rad
        self.swash_meas = 0.0
        # samples of this tick's catch-up, sent one frame each (as the sensor would have)
        self._samples: deque[tuple[float, float]] = deque(maxlen=MAX_SAMPLES_PER_TICK)
        self.faults = ActiveFaults(cfg.faults)
        self.valve_a = 0.0
        self.valve_enabled = False
        self.last_valve_s = -math.inf
        self.ticks = 0
        self.t_s = 0.0
        self.counts = {
            "valve_commands": 0, "valve_e2e_errors": 0, "valve_timeouts": 0,
            "ccu_commands": 0, "ccu_e2e_errors": 0, "unknown_frames": 0, "late_ticks": 0,
            "frames_sent": 0,
            "send_failures": 0, "frozen_ms": 0,
        }  # fmt: skip
        self.longest_freeze_ms = 0
        self._valve_timed_out = False
        self._last_fin_msg: can.Message | None = None
        self._last_swash_msg: can.Message | None = None
        self._extra_delay: dict[str, deque[float]] = {"fin": deque(), "swash": deque()}
        self._flood_credit = 0.0
        self._garbage_credit = 0.0
        self._trace: list[tuple[float, ...]] = []
        self._keep_trace = bool(cfg.node.trace)  # the ground truth is written only then
        self.reload_faults = False

    # -- receive
    def _receive(self) -> None:
        for msg in self.bus.drain(512):
            try:
                decoded = self.decoder.decode(msg)
            except E2EError:
                if msg.arbitration_id == self._valve_id:
                    self.counts["valve_e2e_errors"] += 1
                else:  # the only other frame it reads: CcuCommand
                    self.counts["ccu_e2e_errors"] += 1
                continue
            if decoded is None:
                self.counts["unknown_frames"] += 1
                continue
            name, sig = decoded
            if name == "ValveCommand":
                if not self.valve_counter.check(name, int(sig["AliveCounter"])):
                    self.counts["valve_e2e_errors"] += 1
                    continue
                self.valve_enabled = sig["ValveEnable"] >= 0.5
                self.valve_a = sig["ValveCurrent"] * 1e-3 if self.valve_enabled else 0.0
                self.last_valve_s = self.t_s
                self.counts["valve_commands"] += 1
                self._valve_timed_out = False
            else:
                # the CCU's counter too (before: CRC only, so a CCU repeating one frame had
                # every repeat taken)
                if not self.ccu_counter.check(name, int(sig["AliveCounter"])):
                    self.counts["ccu_e2e_errors"] += 1
                    continue
                self.counts["ccu_commands"] += 1
                if self.cfg.node.speed_from_ccu:
                    self._set_speed(sig["ShipSpeed"])

    def _set_speed(self, kn: float) -> None:
        if abs(kn - self.speed_kn) > 1e-6:
            self.speed_kn = kn
            self.plant.load.speed_m_s = kn * 1852.0 / 3600.0

    # -- physics
    def _apply_physical_faults(self, f: dict[str, float]) -> None:
        c = self.params.circuit
        self.plant.set_relief_pressure(f["relief"] * 1e6 if "relief" in f else c.relief_pressure_pa)
        self.plant.set_charge_pressure(f["charge"] * 1e6 if "charge" in f else c.charge_pressure_pa)

    def step_physics(self, ticks: int) -> None:
        if self.t_s - self.last_valve_s > self.cfg.node.valve_timeout_s:
            if not self._valve_timed_out:
                self.counts["valve_timeouts"] += 1
                self._valve_timed_out = True
                # (the counter is not forgotten: a sender still repeating one frame would
                # get it accepted once per timeout; a restarted controller's first frames
                # re-synchronise it, two frames)
            self.valve_a = 0.0
            self.valve_enabled = False  # the driver's own watchdog de-energises the valve
        for _ in range(ticks):
            self.plant.advance(self.valve_a, TICK_S, self.valve_enabled)
            self.fin_meas = self.fin_sensor.sample(self.plant.fin_angle_rad)
            self.swash_meas = self.swash_sensor.sample(self.plant.swash_angle_rad)
            self._samples.append((self.fin_meas, self.swash_meas))
            st = self.plant.state
            if self._keep_trace:  # else it grew by a row a tick, ~1 GB an hour, unwritten
                self._trace.append(
                    (time.monotonic(), st.fin_rad, self.plant.swash_angle_rad, self.valve_a,
                     st.p_a_pa, st.p_b_pa, self.speed_kn, self.plant.time_s)
                )  # fmt: skip

    # -- send
    def _sensor_frame(self, which: str, enc: Any, value_rad: float, f: dict[str, float]) -> None:
        if f"{which}_dropout" in f:
            return
        last = self._last_fin_msg if which == "fin" else self._last_swash_msg
        if f"{which}_frozen" in f and last is not None:
            self._send(last)
            return
        value = value_rad
        noise = f.get(f"{which}_noise")
        if noise:
            value += noise * DEG * float(self.rng.standard_normal())
        delay_ms = f.get(f"{which}_delay")
        q = self._extra_delay[which]
        if delay_ms:
            q.append(value)
            while len(q) > int(delay_ms) + 1:
                q.popleft()
            value = q[0]
        else:
            q.clear()
        jump = f.get(f"{which}_counter_jump")
        if jump is not None:
            enc.skip(int(jump or 5) - 1)
        msg = enc.pack(math.degrees(value))
        if f"{which}_bad_crc" in f:
            msg.data[0] ^= 0x5A
        if which == "fin":
            self._last_fin_msg = msg
        else:
            self._last_swash_msg = msg
        self._send(msg)

    def _send(self, msg: can.Message) -> None:
        """Send and count: ``frames_sent`` only what the bus took (before, every attempt,
        so a dead bus showed thousands of frames sent), ``send_failures`` the rest."""
        if self.bus.send(msg):
            self.counts["frames_sent"] += 1
        else:
            self.counts["send_failures"] += 1

    def _due(self, every: int, ticks: int) -> bool:
        """One or more ``every``-tick period boundaries were crossed since the last call
        (catch-up ticks advance several at once: testing ``ticks % every == 0`` skipped a
        period). One frame goes out then, also if a long catch-up crossed two boundaries
        (``max_catchup_ticks`` is 3 by default, below the 10-tick HpuStatus period)."""
        return self.ticks // every != (self.ticks - ticks) // every

    def _send_periodic(self, f: dict[str, float], ticks: int) -> None:
        """The samples of this call's ``ticks``, and the periodic frames that fell due."""
        for fin, swash in self._samples:
            self._sensor_frame("fin", self.enc_fin, fin, f)
            self._sensor_frame("swash", self.enc_swash, swash, f)
        self._samples.clear()
        if self._due(10, ticks):  # HpuStatus: 10 ms (DBC GenMsgCycleTime)
            st = self.plant.state
            off = f.get("pressure_offset", 0.0)
            msg = self.enc_hpu.pack(
                0.0,
                1.0,
                st.p_a_pa / 1e6 + off,
                st.p_b_pa / 1e6 + off,
                self.plant.charge_pressure_pa / 1e6,
                f.get("oil_level", self.cfg.node.oil_level_pct),
                f.get("oil_temperature", self.cfg.node.oil_temperature_c),
            )
            self._send(msg)
        if self._due(100, ticks):  # PlantHeartbeat: 100 ms
            self._send(self.enc_hb.pack(1.0, self.t_s))

    def _send_junk(self, f: dict[str, float], elapsed_s: float) -> None:
        if "flood" in f:
            self._flood_credit += f["flood"] * elapsed_s
            while self._flood_credit >= 1.0:
                self._flood_credit -= 1.0
                self._send(
                    can.Message(arbitration_id=0x555, data=b"\x00" * 8, is_extended_id=False)
                )
        if "garbage" in f:
            self._garbage_credit += f["garbage"] * elapsed_s
            rng = self.rng
            while self._garbage_credit >= 1.0:
                self._garbage_credit -= 1.0
                fid = int(rng.integers(0, 0x800))
                if fid in self._reserved_ids:
                    continue
                dlc = int(rng.integers(0, 9))
                data = rng.integers(0, 256, dlc, dtype=np.uint8).tobytes()
                self._send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    # -- loop
    def load_fault_file(self) -> None:
        """Replace the injected faults by the specs in ``node.fault_file``, timed from now."""
        self.reload_faults = False
        path = self.cfg.node.fault_file
        if not path:
            return
        try:
            specs = [parse_fault(s) for s in json.loads(Path(path).read_text())]
        except (OSError, ValueError) as exc:
            print(f"fin-hil plant: fault file {path}: {exc}", file=sys.stderr, flush=True)
            return
        now = self.t_s
        self.faults = ActiveFaults(
            [FaultSpec(f.name, f.value, f.at_s + now, f.duration_s) for f in specs]
        )
        print(
            f"fin-hil plant: faults now {[f.name for f in specs]} at t={now:.3f}", file=sys.stderr
        )

    def tick(self, ticks: int) -> None:
        """Advance ``ticks`` whole milliseconds and talk once (the newest samples)."""
        if self.reload_faults:
            self.load_fault_file()
        f = self.faults.update(self.t_s)
        if "pause" in f:
            self.t_s += ticks * TICK_S
            self.last_valve_s = self.t_s  # a paused node does not time out its own valve
            return
        self._receive()
        self._apply_physical_faults(f)
        self.step_physics(ticks)
        self.ticks += ticks
        self.t_s += ticks * TICK_S
        self._send_periodic(f, ticks)
        self._send_junk(f, ticks * TICK_S)
        if not self.bus.healthy:
            if self.bus.reconnector is not None:  # live (run()): a worker opens, never blocks
                self.bus.reconnect_nowait()
            else:  # stepped by a test: on the simulated clock, in this thread
                self.bus.reconnect(self.t_s)

    def run(
        self,
        stop: Any,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Tick on ``clock`` until ``stop()``; a stall of this process ≥ ``stall_report_ms``
        is reported when the loop runs again, or when it ends (stopped during the stall)."""
        # A lost bus is reopened by a worker thread: opening blocks (a serial pty's open,
        # tens of ms), and the node's ticks must not (before: reopened inside the tick).
        # main() starts the worker before it raises this thread to SCHED_FIFO, which the
        # worker would inherit; here only if nobody did.
        self.bus.reconnect_in_background()
        start = clock()
        done = 0
        duration = self.cfg.node.duration_s
        report_s = 1e-3 * self.cfg.node.stall_report_ms
        last = start  # when the loop last ran
        while not stop():
            now = clock()
            last = now
            due = int((now - start) / TICK_S)
            if due <= done:
                wake = start + (done + 1) * TICK_S
                sleep(max(0.0, wake - clock()))
                continue
            # Scheduling jitter of a tick or two is caught up. A longer stall of this process is
            # a stall of the *simulator*, not of the ship: the plant's time stands still for it
            # (frozen_ms), instead of running on with a valve command the controller would have
            # changed had it been fed — which a real plant's sensors would have done.
            late = due - done
            n = min(late, self.cfg.node.max_catchup_ticks)
            if late > 1:
                self.counts["late_ticks"] += late - 1
            if late > n:
                self.counts["frozen_ms"] += late - n
                self.longest_freeze_ms = max(self.longest_freeze_ms, late - n)
            if late * TICK_S >= report_s:  # caught up or not: it was a stall of this process
                report_stall("fin-hil plant", late * TICK_S, now)
            self.tick(n)
            done = due
            if duration is not None and self.t_s >= duration:
                break
        end = clock()
        if end - last >= report_s:
            report_stall("fin-hil plant", end - last, end)  # stopped while stalled

    def write_trace(self, path: str | Path) -> None:
        arr = np.array(self._trace, dtype=float).reshape(-1, 8)
        np.savez_compressed(
            path, t_mono=arr[:, 0], fin_rad=arr[:, 1], swash_rad=arr[:, 2], valve_a=arr[:, 3],
            p_a_pa=arr[:, 4], p_b_pa=arr[:, 5], speed_kn=arr[:, 6], t_sim=arr[:, 7],
            stop_contact_s=self.plant.stop_contact_s,
        )  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="plant node YAML (sections can, plant, node, faults)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override, e.g. can.interface=serial can.channel=/tmp/fin-can/port0",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault: name[=value][@start_s[+duration_s]] (see hil/faults.py)",
    )
    p.add_argument(
        "--fifo", type=fifo_priority, default=None, metavar="PRIO",
        help="SCHED_FIFO priority, taken after set-up, before the plant's real-time loop",
    )  # fmt: skip


def main(args: argparse.Namespace) -> int:
    cfg = load_node_config(args.config, args.set, args.fault)
    node = PlantNode(cfg)
    stopping = {"flag": False}

    def _stop(*_: object) -> None:
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGUSR1, lambda *_: setattr(node, "reload_faults", True))
    print(
        f"fin-hil plant: {cfg.can.interface}:{cfg.can.channel}, {len(cfg.faults)} fault(s)",
        file=sys.stderr, flush=True,
    )  # fmt: skip
    node.bus.reconnect_in_background()  # its worker at this thread's (normal) policy
    raise_to_fifo(args.fifo, "fin-hil plant")  # after the imports and the bus (hil/rtprio.py)
    try:
        node.run(lambda: stopping["flag"])
    finally:
        node.bus.close()
        print(f"fin-hil plant: stopped after {node.t_s:.3f} s {node.counts}", file=sys.stderr)
        if cfg.node.trace:
            node.write_trace(cfg.node.trace)
    return 0
