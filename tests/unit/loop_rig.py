"""Test rig: the daemon's ControlLoop in lock-step with a scripted sensor node (virtual bus).

The node runs inside the FakeClock's sleep hook, i.e. between two ticks: it reads the frames
the loop sent (valve command, status), moves a small kinematic stand-in plant by one base
tick with the commanded valve current, and sends the sensor / HPU / CCU frames the script
asks for. Everything is in-process and deterministic.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import can

from fincontroller.can.bus import ManagedBus
from fincontroller.can.codec import LOOP_RECEIVES, Codec, FrameLayout, frame_crc
from fincontroller.control.fin import FinServo
from fincontroller.control.registry import build_fin_servo
from fincontroller.runtime.loop import ControlLoop, FakeClock, Request
from fincontroller.runtime.modes import Authority, Mode
from fincontroller.service_config import bus_config, controller_config, service_config_from

_channels = itertools.count()


@dataclass
class Script:
    """What the node sends; tests change these fields between ticks."""

    send_fin: bool = True
    send_swash: bool = True
    send_hpu: bool = True
    send_ccu: bool = False
    fin_override_deg: float | None = None  # replaces the plant's fin angle
    swash_override_deg: float | None = None  # replaces the plant's swashplate angle
    freeze_plant: bool = False
    corrupt_crc: dict[str, int] = field(default_factory=dict)  # name -> frames to corrupt
    repeat_counter: dict[str, int] = field(default_factory=dict)  # name -> frames to repeat
    # name -> frames of a faulty sender replaying its last two frames' counters alternately
    replay_pair: dict[str, int] = field(default_factory=dict)
    # name -> (signal, raw value, frames): a frame with a good CRC and counter whose signal
    # carries that raw value (e.g. beyond the DBC range, which the encoder cannot produce)
    raw_signal: dict[str, tuple[str, int, int]] = field(default_factory=dict)
    line_pressure_mpa: float = 8.0
    charge_pressure_mpa: float = 1.5
    oil_temperature_c: float = 40.0
    oil_level_pct: float = 80.0
    motor_running: bool = True
    filter_clogged: bool = False
    ccu_mode: int = 0
    ccu_command_deg: float = 0.0
    ship_speed_kn: float = 0.0
    ccu_reset: int = 0
    ccu_node_state: int | None = None  # CcuHeartbeat's NodeState every 100 ms (None: none)


def with_raw_signal(layout: FrameLayout, payload: bytes, signal: str, raw: int) -> bytearray:
    """``payload`` with ``signal``'s field set to ``raw`` (two's complement if signed) and
    the CRC re-sealed: a well-formed frame carrying any raw value the field holds."""
    sl = next(x for x in layout.signals if x.name == signal)
    word = int.from_bytes(payload, "little") & ~(sl.mask << sl.start)
    word |= (raw & sl.mask) << sl.start
    data = bytearray(word.to_bytes(layout.length, "little"))
    data[0] = frame_crc(layout.frame_id, data)
    return data


class KinematicPlant:
    """Stand-in plant: swashplate rate ∝ valve current, fin rate ∝ swashplate angle."""

    def __init__(self) -> None:
        self.swash = 0.0
        self.fin = 0.0
        self.k_swash = math.radians(375.0) / 0.010  # rad/s per A: 30° in 80 ms at 10 mA
        self.k_fin = math.radians(63.0) / math.radians(30.0)  # 63°/s at full swash

    def advance(self, current_a: float, dt: float) -> None:
        lim = math.radians(30.0)
        self.swash = max(-lim, min(lim, self.swash + self.k_swash * current_a * dt))
        stop = math.radians(45.0)
        self.fin = max(-stop, min(stop, self.fin + self.k_fin * self.swash * dt))


class Rig:
    def __init__(
        self,
        overrides: list[str] | tuple[str, ...] = (),
        *,
        servo: FinServo | None = None,
        bus_wrapper: Any = None,
        opener: Any = None,
    ) -> None:
        self.channel = f"rig-{next(_channels)}"
        tree = {
            "can": {"interface": "virtual", "channel": self.channel},
            "service": {"socket": "/tmp/unused.sock", "status_period_s": 0.001},
            "loop": {"history_ticks": 100_000},
        }
        self.cfg = service_config_from(tree, overrides)
        self.codec = Codec()
        self.servo = servo or build_fin_servo(self.cfg.controller.name, controller_config(self.cfg))
        bus = ManagedBus(
            bus_config(self.cfg), receive=LOOP_RECEIVES, codec=self.codec, opener=opener
        )
        self.bus = bus_wrapper(bus) if bus_wrapper else bus
        self.clock = FakeClock()
        self.loop = ControlLoop(self.cfg, self.servo, self.bus, self.codec, self.clock)
        self.node = can.Bus(interface="virtual", channel=self.channel)
        self.node_codec = Codec()
        self._replayed: dict[str, int] = {}  # Script.replay_pair: frames replayed so far
        self._replay_base: dict[str, int] = {}
        self.script = Script()
        self.plant = KinematicPlant()
        self.valve: list[tuple[int, float]] = []  # (enable, current mA) per tick, in order
        self.status_frames: list[dict[str, float]] = []
        self.events: list[tuple[str, dict[str, Any]]] = []
        self.k = 0
        self.clock.hooks.append(self._node)
        self.loop.start()
        self.deadline = self.clock.monotonic_ns() + self.loop.period_ns

    # -- the scripted node ----------------------------------------------------------------
    def _node(self, deadline_ns: int) -> None:
        current = 0.0
        self.flush()
        if self.valve:
            en, ma = self.valve[-1]
            current = ma * 1e-3 if en else 0.0
        s = self.script
        if not s.freeze_plant:
            self.plant.advance(current, self.loop.period_ns * 1e-9)
        fin_deg = (
            s.fin_override_deg if s.fin_override_deg is not None else math.degrees(self.plant.fin)
        )
        if s.send_fin:
            self._send("FinAngleSensor", {"FinAngle": fin_deg})
        if s.send_swash:
            swash_deg = (
                s.swash_override_deg
                if s.swash_override_deg is not None
                else math.degrees(self.plant.swash)
            )
            self._send("SwashAngleSensor", {"SwashAngle": swash_deg})
        if self.k % 10 == 0:
            if s.send_hpu:
                self._send(
                    "HpuStatus",
                    {
                        "FilterClogged": int(s.filter_clogged),
                        "MotorRunning": int(s.motor_running),
                        "LinePressureA": s.line_pressure_mpa,
                        "LinePressureB": s.charge_pressure_mpa,
                        "ChargePressure": s.charge_pressure_mpa,
                        "OilLevel": s.oil_level_pct,
                        "OilTemperature": s.oil_temperature_c,
                    },
                )
            if s.send_ccu:
                self._send(
                    "CcuCommand",
                    {
                        "ModeRequest": s.ccu_mode,
                        "FinAngleCommand": s.ccu_command_deg,
                        "ShipSpeed": s.ship_speed_kn,
                        "FaultReset": s.ccu_reset,
                    },
                )
        if self.k % 100 == 0 and s.ccu_node_state is not None:
            self._send("CcuHeartbeat", {"NodeState": s.ccu_node_state, "Uptime": self.k * 1e-3})
        self.k += 1

    def _send(self, name: str, sig: dict[str, float]) -> None:
        c = self.node_codec
        if self.script.repeat_counter.get(name):
            self.script.repeat_counter[name] -= 1
            c._counters[name] = (c._counters[name] - 1) % 16  # resend the previous counter
        if self.script.replay_pair.get(name):
            self.script.replay_pair[name] -= 1
            i = self._replayed.get(name, 0)
            if i == 0:
                self._replay_base[name] = (c._counters[name] - 2) % 16  # the last two sent
            self._replayed[name] = i + 1
            c._counters[name] = (self._replay_base[name] + i % 2) % 16
        elif name in self._replayed:
            del self._replayed[name]
        msg = c.encode(name, sig)
        raw = self.script.raw_signal.get(name)
        if raw is not None and raw[2] > 0:
            self.script.raw_signal[name] = (raw[0], raw[1], raw[2] - 1)
            msg.data = with_raw_signal(c.layout(name), msg.data, raw[0], raw[1])
        if self.script.corrupt_crc.get(name):
            self.script.corrupt_crc[name] -= 1
            data = bytearray(msg.data)
            data[0] ^= 0x5A
            msg.data = data
        self.node.send(msg)

    def flush(self) -> None:
        """Read the frames the loop sent in its last tick (without stepping anything)."""
        while (msg := self.node.recv(timeout=0)) is not None:
            name, sig = self.node_codec.decode(msg)
            if name == "ValveCommand":
                self.valve.append((int(sig["ValveEnable"]), sig["ValveCurrent"]))
            elif name == "ControllerStatus":
                self.status_frames.append(sig)

    # -- driving --------------------------------------------------------------------------
    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.deadline = self.loop.cycle(self.deadline)
        self.loop.log.drain(lambda e, f: self.events.append((e, f)))

    def until(self, pred: Any, limit: int = 10_000) -> int:
        """Tick until ``pred()``; returns the number of ticks it took."""
        for i in range(1, limit + 1):
            self.tick()
            if pred():
                return i
        raise AssertionError(f"condition not met within {limit} ticks")

    def request(self, kind: str, value: Any = None) -> Request:
        req = self.loop.submit(Request(kind, value))
        self.tick()
        assert req.done.is_set()
        return req

    @property
    def mode(self) -> Mode:
        return self.loop.modes.mode

    def status(self) -> dict[str, Any]:
        return self.loop.status()

    def to_standby(self) -> None:
        self.until(lambda: self.mode is Mode.STANDBY, 100)

    def to_local(self) -> None:
        self.to_standby()
        assert self.request("authority", Authority.LOCAL).accepted
        r = self.request("mode", Mode.LOCAL)
        assert r.accepted, r.reason

    def close(self) -> None:
        self.node.shutdown()
        close = getattr(self.loop.bus, "close", None)
        if close is not None:
            close()


class LiveRig:
    """A Rig ticking in a background thread (≈ real time) behind a ControlServer."""

    def __init__(self, socket_path: str, overrides: list[str] | tuple[str, ...] = ()) -> None:
        import threading

        from fincontroller.runtime.control_socket import ControlServer

        self.rig = Rig(overrides)
        self.rig.script.send_ccu = True
        self.path = socket_path
        self.server = ControlServer(socket_path, self.rig.loop)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        import time

        while not self._stop.is_set():
            with self._lock:
                self.rig.tick()
            time.sleep(0.0002)

    def __enter__(self) -> LiveRig:
        self.rig.loop.running = True
        self.server.start()
        self._thread.start()
        return self

    def paused(self) -> Any:
        return self._lock

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
        self.rig.close()
