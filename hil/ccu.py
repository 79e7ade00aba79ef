"""``fin-hil ccu``: the central control unit (bridge) for the scenarios of :mod:`hil.scenarios`.

Sends ``CcuCommand`` (mode request, fin angle command, ship speed) at its DBC cycle time
and ``CcuHeartbeat``; reads ``ControllerStatus``. A run: wait until the controller reports
STANDBY, request the scenario's mode (CONVENTIONAL at speed, ZERO_SPEED at rest; PARK for
``park`` at its step), hold the scenario's initial angle for ``--lead-in`` seconds so that
the fin starts from rest there, then play the command profile in real time. The command and
the controller's status are written to ``--trace`` (``.npz``, monotonic time) for the demo.

    fin-hil ccu --scenario NAME [--set KEY=VALUE]… [--lead-in S] [--trace FILE]
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import Codec, CounterMonitor, E2EError
from fincontroller.cliutil import fifo_priority, positive_seconds
from fincontroller.settings import apply_overrides, from_mapping
from hil.rtprio import raise_to_fifo
from hil.scenarios import Scenario, get_scenario

MODE_CODES = {"NO_REQUEST": 0, "STANDBY": 1, "PARK": 2, "CONVENTIONAL": 3, "ZERO_SPEED": 4}
STATUS_MODES = {0: "INIT", 1: "STANDBY", 2: "PARK", 3: "CONVENTIONAL", 4: "ZERO_SPEED",
                5: "LOCAL", 6: "FAULT"}  # fmt: skip


@dataclass(frozen=True)
class CcuConfig:
    can: BusConfig = field(default_factory=lambda: BusConfig(interface="virtual", channel="fin0"))


def scenario_mode(sc: Scenario) -> str:
    return "ZERO_SPEED" if sc.speed_kn <= 0.0 else "CONVENTIONAL"


class Ccu:
    """The CCU's bus side: one :meth:`cycle` every CcuCommand period."""

    def __init__(self, bus: ManagedBus, codec: Codec | None = None) -> None:
        self.bus = bus
        self.codec = codec or Codec()
        self.enc_cmd = self.codec.encoder("CcuCommand")
        self.enc_hb = self.codec.encoder("CcuHeartbeat")
        self.decoder = self.codec.decoder(("ControllerStatus",))
        self.period_s = self.codec.cycle_time_s("CcuCommand")
        self.mode_request = "NO_REQUEST"
        self.command_deg = 0.0
        self.speed_kn = 0.0
        self.fault_reset = False
        self.status: dict[str, float] = {}
        self.status_mode = "UNKNOWN"
        self.status_log: list[tuple[float, float, float, float, float, float]] = []
        # ControllerStatus frames refused by CRC, length or alive counter (before: CRC and
        # length only, and not counted: a controller repeating one status was believed)
        self.status_counter = CounterMonitor()
        self.status_e2e_errors = 0
        self._cycles = 0
        self._t0 = time.monotonic()

    def cycle(self) -> None:
        for msg in self.bus.drain(256):
            try:
                decoded = self.decoder.decode(msg)
            except E2EError:
                self.status_e2e_errors += 1
                continue
            if decoded is None:
                continue
            name, sig = decoded
            if not self.status_counter.check(name, int(sig["AliveCounter"])):
                self.status_e2e_errors += 1
                continue
            self.status = sig
            self.status_mode = STATUS_MODES.get(int(sig["Mode"]), "UNKNOWN")
            self.status_log.append(
                (time.monotonic(), sig["Mode"], sig["Authority"], sig["FinAngle"],
                 sig["PlannedReference"], sig["ActiveFaults"])
            )  # fmt: skip
        self.bus.send(
            self.enc_cmd.pack(
                MODE_CODES[self.mode_request],
                self.command_deg,
                self.speed_kn,
                1.0 if self.fault_reset else 0.0,
            )
        )
        self._cycles += 1
        if self._cycles % 10 == 0:
            self.bus.send(self.enc_hb.pack(1.0, time.monotonic() - self._t0))
        if not self.bus.healthy:
            self.bus.reconnect(time.monotonic())


def request_mode(
    ccu: Ccu,
    mode: str,
    sleep: callable,
    timeout_s: float = 3.0,
    stop: callable = lambda: False,
) -> bool:
    """Request ``mode`` (edge-triggered on the bus) until the controller reports it (or
    ``stop()`` turns true: False then)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop():
        ccu.mode_request = "NO_REQUEST"
        for _ in range(3):
            ccu.cycle()
            sleep(ccu.period_s)
        ccu.mode_request = mode
        for _ in range(20):
            ccu.cycle()
            sleep(ccu.period_s)
            if ccu.status_mode == mode:
                return True
            if stop():
                return False
    return False


class Cadence:
    """``wait()`` returns at the next multiple of ``period_s`` from the start: frames keep
    their DBC cycle on average (a plain sleep after each cycle added the cycle's own time:
    10.4 ms instead of 10). Far behind (a host stall), it starts afresh from now."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next = time.monotonic()

    def wait(self, _dt: float = 0.0) -> None:
        self.next += self.period_s
        delay = self.next - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        elif delay < -self.period_s:
            self.next = time.monotonic()


class ControllerNotReadyError(RuntimeError):
    """The controller did not get ready for the scenario (never STANDBY, mode refused)."""


def run_scenario(
    ccu: Ccu,
    sc: Scenario,
    *,
    lead_in_s: float = 2.0,
    seed: int = 0,
    stop: callable = lambda: False,
    progress: callable | None = None,
    ready_timeout_s: float = 10.0,
) -> dict[str, np.ndarray]:
    """Play ``sc`` in real time; returns the command trace (monotonic time, rad)."""
    period = ccu.period_s
    ccu.speed_kn = sc.speed_kn
    ccu.command_deg = sc.initial_deg

    sleep = Cadence(period).wait
    empty = {"t_mono": np.empty(0), "t_s": np.empty(0), "command_rad": np.empty(0)}
    t_wait = time.monotonic() + ready_timeout_s
    while ccu.status_mode not in ("STANDBY", "CONVENTIONAL", "ZERO_SPEED", "PARK"):
        if stop():
            return empty
        ccu.cycle()
        sleep(period)
        if time.monotonic() > t_wait:
            bus = ccu.bus
            down = (
                f"; the CCU's own bus is down ({bus.last_error})"
                if not getattr(bus, "healthy", True)
                else ""
            )  # before: a dead bus read as a controller that never came up
            raise ControllerNotReadyError(
                f"controller never reached STANDBY within {ready_timeout_s:g} s "
                f"(status {ccu.status_mode}){down}"
            )
    start_mode = "CONVENTIONAL" if sc.name == "park" else scenario_mode(sc)
    if not request_mode(ccu, start_mode, sleep, stop=stop):
        if stop():
            return empty
        raise ControllerNotReadyError(f"controller refused {start_mode} (status {ccu.status_mode})")
    # Lead-in: hold the initial angle so that the fin is at rest there at t = 0.
    t_lead = time.monotonic() + lead_in_s
    while time.monotonic() < t_lead and not stop():
        ccu.cycle()
        sleep(period)
    n = round(sc.duration_s / period)
    grid = np.arange(n) * period
    profile = sc.command_rad(grid, seed)
    t_mono = np.empty(n)
    t0 = time.monotonic()
    parked = False
    k = 0
    while k < n:
        if stop():
            n = k
            break
        delay = t0 + k * period - time.monotonic()
        first = k  # the samples this frame stands for
        if delay > 0:
            time.sleep(delay)
        else:  # behind (this process stalled): only the newest due sample is sent; before,
            # every missed one went out in a burst, up to a stall old, 0.02 ms apart
            k = max(k, min(int((time.monotonic() - t0) / period), n - 1))
        if sc.name == "park" and not parked and grid[k] >= sc.steps[0].t_s:
            ccu.mode_request = "PARK"
            parked = True
        ccu.command_deg = math.degrees(profile[k])
        t_mono[first : k + 1] = time.monotonic()  # the skipped ones were in force for 0 s
        ccu.cycle()
        if progress is not None and k // 50 != (first - 1) // 50:
            progress(grid[k], ccu)
        k += 1
    return {"t_mono": t_mono[:n], "t_s": grid[:n], "command_rad": profile[:n]}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="can.interface=…, can.channel=…",
    )
    p.add_argument("--lead-in", type=float, default=2.0, help="seconds at the initial angle")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trace", help="write command and controller status here (.npz)")
    p.add_argument(
        "--ready-timeout", type=positive_seconds, default=10.0, metavar="S",
        help="give up (exit 1) if the controller is not in STANDBY or a mode within S seconds",
    )  # fmt: skip
    p.add_argument(
        "--fifo", type=fifo_priority, default=None, metavar="PRIO",
        help="SCHED_FIFO priority, taken after set-up, before the command stream starts",
    )  # fmt: skip


def main(args: argparse.Namespace) -> int:
    sc = get_scenario(args.scenario)
    tree = apply_overrides({"can": {"interface": "virtual", "channel": "fin0"}}, args.set)
    cfg = from_mapping(CcuConfig, tree)
    ccu = Ccu(ManagedBus(cfg.can, receive=("ControllerStatus",)))
    stopping = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stopping.__setitem__("flag", True))
    signal.signal(signal.SIGINT, lambda *_: stopping.__setitem__("flag", True))

    raise_to_fifo(args.fifo, "fin-hil ccu")  # after the imports and the bus (hil/rtprio.py)

    def progress(t: float, c: Ccu) -> None:
        print(
            f"\r{sc.name}: t={t:5.2f} s command={c.command_deg:6.2f}° "
            f"fin={c.status.get('FinAngle', float('nan')):6.2f}° mode={c.status_mode}   ",
            end="", file=sys.stderr, flush=True,
        )  # fmt: skip

    try:
        trace = run_scenario(
            ccu, sc, lead_in_s=args.lead_in, seed=args.seed,
            stop=lambda: stopping["flag"], progress=progress,
            ready_timeout_s=args.ready_timeout,
        )  # fmt: skip
    except ControllerNotReadyError as exc:
        print(f"\nfin-hil ccu: {exc}", file=sys.stderr)
        return 1
    finally:
        print(file=sys.stderr)
        if ccu.status_e2e_errors:
            print(f"fin-hil ccu: {ccu.status_e2e_errors} ControllerStatus frames failed E2E",
                  file=sys.stderr)  # fmt: skip
        ccu.bus.close()
    if args.trace:
        status = np.array(ccu.status_log, dtype=float).reshape(-1, 6)
        np.savez_compressed(Path(args.trace), **trace, status=status)
    if stopping["flag"]:
        print("fin-hil ccu: interrupted", file=sys.stderr)
        return 130
    return 0
