"""Time the CAN codec and bus calls the 1 kHz tick makes; prints µs per call.

``python -m fincontroller.can.bench`` (or ``fincontroller bench can``). Each operation is
called ``--n`` times, each call timed on its own with ``perf_counter_ns``; the table gives
median, p99 and max in µs (timer overhead, ~0.05–0.1 µs, included). cantools' own
encode/decode are timed on the same frames for comparison.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
import uuid
from collections.abc import Callable

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import LOOP_INPUTS, Codec, CounterMonitor
from fincontroller.can.ptypair import SocatPtyPair, socat_available
from fincontroller.cliutil import exit_on_sigterm, positive_int


def _time(
    fn: Callable[[], object],
    n: int,
    before: Callable[[], object] | None = None,
    after: Callable[[], object] | None = None,
) -> tuple[float, float, float]:
    """(median, p99, max) µs of ``fn``; ``before``/``after`` run untimed around each call."""
    for _ in range(min(n, 1000)):
        if before:
            before()
        fn()
        if after:
            after()
    samples = [0] * n
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(n):
            if before:
                before()
            t0 = clock()
            fn()
            samples[i] = clock() - t0
            if after:
                after()
    finally:
        gc.enable()
    samples.sort()
    return (
        statistics.median(samples) / 1e3,
        samples[min(n - 1, int(0.99 * n))] / 1e3,
        samples[-1] / 1e3,
    )


def _cases(codec: Codec) -> list[tuple[str, Callable[[], object]]]:
    valve = codec.encoder("ValveCommand")
    valve_values = {"ValveEnable": 1, "ValveCurrent": -3.217}
    fin = codec.encode("FinAngleSensor", {"FinAngle": 12.345})
    hpu = codec.encode(
        "HpuStatus",
        {
            "FilterClogged": 0,
            "MotorRunning": 1,
            "LinePressureA": 7.5,
            "LinePressureB": 2.25,
            "ChargePressure": 1.5,
            "OilLevel": 80,
            "OilTemperature": 45,
        },
    )
    status = codec.encode(
        "ControllerStatus",
        {
            "Mode": 3,
            "Authority": 1,
            "FinAngle": 1.0,
            "PlannedReference": 2.0,
            "SwashCommand": 3.0,
            "ActiveFaults": 0,
        },
    )
    dec = codec.decoder(LOOP_INPUTS)
    mon = CounterMonitor()
    counter = iter(range(10**9))
    db = codec.db
    cantools_valve = {"Crc": 0, "AliveCounter": 0, **valve_values}
    fin_id, fin_data = fin.arbitration_id, bytes(fin.data)
    return [
        ("FrameEncoder.pack(ValveCommand)", lambda: valve.pack(1, -3.217)),
        ("FrameEncoder.encode(ValveCommand, dict)", lambda: valve.encode(valve_values)),
        ("Codec.encode(ValveCommand, dict)", lambda: codec.encode("ValveCommand", valve_values)),
        ("FrameDecoder.decode(FinAngleSensor)", lambda: dec.decode(fin)),
        ("FrameDecoder.decode(HpuStatus)", lambda: dec.decode(hpu)),
        ("FrameDecoder.decode(ControllerStatus) -> None", lambda: dec.decode(status)),
        # what the loop calls (values into a list per message, range-checked)
        ("FrameDecoder.decode_into(FinAngleSensor)", lambda: dec.decode_into(fin)),
        ("FrameDecoder.decode_into(HpuStatus)", lambda: dec.decode_into(hpu)),
        ("Codec.decode(FinAngleSensor)", lambda: codec.decode(fin)),
        ("CounterMonitor.check", lambda: mon.check("FinAngleSensor", next(counter) & 0xF)),
        ("cantools encode_message(ValveCommand)", lambda: db.encode_message(32, cantools_valve)),
        ("cantools decode_message(FinAngleSensor)", lambda: db.decode_message(fin_id, fin_data)),
    ]


Case = tuple[str, Callable[[], object], Callable[[], object] | None, Callable[[], object] | None]


def _bus_cases(
    codec: Codec, cfg_tx: BusConfig, cfg_rx: BusConfig, label: str
) -> tuple[list[Case], Callable[[], None]]:
    tx, rx = ManagedBus(cfg_tx), ManagedBus(cfg_rx, receive=LOOP_INPUTS, codec=codec)
    fin = codec.encode("FinAngleSensor", {"FinAngle": 1.0})
    buf: list = []

    def send() -> None:
        tx.send(fin)

    def wait_one() -> None:  # untimed: make sure the frame sent is there to drain
        while not _ready(rx):
            pass

    def drain() -> None:
        rx.drain(16, buf)

    def round_trip() -> None:  # send, then poll until it has arrived (cross-process latency)
        tx.send(fin)
        while not rx.drain(16, buf):
            pass

    def close() -> None:
        tx.close()
        rx.close()

    cases: list[Case] = [
        (f"ManagedBus.send ({label})", send, None, drain),
        (f"ManagedBus.drain, 1 frame pending ({label})", drain, send, None),
        (f"ManagedBus.drain, nothing pending ({label})", drain, None, None),
    ]
    if cfg_tx.interface == "serial":
        cases[1] = (cases[1][0], drain, lambda: (send(), wait_one()), None)
        cases.append((f"send -> received, round trip ({label})", round_trip, None, None))
    spare = ManagedBus(cfg_tx, open_now=False)

    def reopen() -> None:
        if not spare.reconnect(0.0):  # the row times successful opens, nothing else
            raise RuntimeError(f"reconnect did not open a bus: {spare.last_error}")

    def prove_and_close() -> None:  # untimed: a bus that sent a frame is reopened at once
        spare.send(fin)  # (one closed before sending counts as a failed open: backoff)
        spare.close()

    cases.append(
        (f"ManagedBus.reconnect, successful open ({label})", reopen, None, prove_and_close)
    )
    return cases, close


def _ready(bus: ManagedBus) -> bool:
    poll = bus._poll  # serial: bytes waiting on the tty
    return bool(poll.poll(0)) if poll is not None else True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=positive_int, default=20000, help="calls per operation")
    parser.add_argument(
        "--serial", action="store_true", help="also time the serial transport over socat"
    )


def main(args: argparse.Namespace) -> int:
    codec = Codec()
    n = args.n
    print(f"CAN codec benchmark, {n} calls each, Python {sys.version.split()[0]}")
    print(f"{'operation':52s} {'median µs':>10s} {'p99 µs':>9s} {'max µs':>9s}")
    for name, fn in _cases(codec):
        med, p99, mx = _time(fn, n)
        print(f"{name:52s} {med:10.2f} {p99:9.2f} {mx:9.1f}")
    channel = f"bench-{uuid.uuid4().hex}"
    virtual = BusConfig(interface="virtual", channel=channel)
    cases, close = _bus_cases(codec, virtual, virtual, "virtual")
    try:
        for name, fn, before, after in cases:
            med, p99, mx = _time(fn, 300 if "reconnect" in name else n, before, after)
            print(f"{name:52s} {med:10.2f} {p99:9.2f} {mx:9.1f}")
    finally:
        close()
    if args.serial:
        if not socat_available():
            print("serial: skipped (socat not installed)")
            return 0
        # a SIGTERM runs the clean-up (socat stopped, its log removed) instead of leaving
        # socat running: Python's default SIGTERM skips the with-block's exit
        exit_on_sigterm()
        with SocatPtyPair() as pair:
            cases, close = _bus_cases(
                codec,
                BusConfig(interface="serial", channel=pair.a),
                BusConfig(interface="serial", channel=pair.b),
                "serial/socat",
            )
            try:
                for name, fn, before, after in cases:
                    m = 300 if "reconnect" in name else min(n, 5000)
                    med, p99, mx = _time(fn, m, before, after)
                    print(f"{name:52s} {med:10.2f} {p99:9.2f} {mx:9.1f}")
            finally:
                close()
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
