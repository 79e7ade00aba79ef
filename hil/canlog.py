"""Record the bus to a file in python-can's standard formats (``.asc``, ``.blf``, ``.log``…).

    python -m hil.canlog OUTFILE [--set can.interface=serial --set can.channel=PORT]

Runs until SIGTERM/SIGINT; the file can be decoded with the project's DBC through cantools
(tests/hil/test_canlog.py does).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass, field

import can

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.cliutil import fifo_priority
from fincontroller.settings import apply_overrides, from_mapping
from hil.rtprio import raise_to_fifo


@dataclass(frozen=True)
class LogConfig:
    can: BusConfig = field(default_factory=lambda: BusConfig(interface="virtual", channel="fin0"))


def record(bus: ManagedBus, path: str, stop: object) -> int:
    """Write every frame from ``bus`` to ``path`` until ``stop()``; returns the count."""
    n = 0
    t0 = time.time()
    with can.Logger(path) as writer:
        while not stop():  # type: ignore[operator]
            frames = bus.drain(1000)
            for msg in frames:
                if not msg.timestamp:
                    msg.timestamp = time.time()
                writer.on_message_received(msg)
                n += 1
            if not frames:
                time.sleep(0.002)
            if not bus.healthy:
                bus.reconnect(time.time() - t0)
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.canlog", description=__doc__)
    p.add_argument("outfile")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--fifo", type=fifo_priority, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority, taken after set-up")  # fmt: skip
    args = p.parse_args(argv)
    tree = apply_overrides({"can": {"interface": "virtual", "channel": "fin0"}}, args.set)
    cfg = from_mapping(LogConfig, tree)
    bus = ManagedBus(cfg.can)
    flag = {"stop": False}
    signal.signal(signal.SIGTERM, lambda *_: flag.__setitem__("stop", True))
    signal.signal(signal.SIGINT, lambda *_: flag.__setitem__("stop", True))
    raise_to_fifo(args.fifo, "hil.canlog")  # after the imports and the bus (hil/rtprio.py)
    n = record(bus, args.outfile, lambda: flag["stop"])
    bus.close()
    print(f"hil.canlog: {n} frames to {args.outfile}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
