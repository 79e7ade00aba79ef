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
from pathlib import Path

import can
from can.io.logger import MESSAGE_WRITERS

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.cliutil import fifo_priority
from fincontroller.settings import ConfigError, apply_overrides, from_mapping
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


def check_log_file(path: str) -> None:
    """``ConfigError`` unless python-can can write ``path`` (its suffix names the format) in
    an existing folder: found before the bus is opened, not at the first frame."""
    suffixes = Path(path).suffixes
    if suffixes and suffixes[-1].lower() == ".gz":  # python-can compresses e.g. .asc.gz
        suffixes = suffixes[:-1]
    suffix = suffixes[-1].lower() if suffixes else ""
    known = set(MESSAGE_WRITERS)
    if suffix not in known:
        raise ConfigError(
            f"{path}: unknown log format {suffix or '(no suffix)'!r} "
            f"(one of {', '.join(sorted(known))})"
        )
    folder = Path(path).resolve().parent
    if not folder.is_dir():
        raise ConfigError(f"{path}: no such folder {folder}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.canlog", description=__doc__)
    p.add_argument("outfile")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--fifo", type=fifo_priority, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority, taken after set-up")  # fmt: skip
    args = p.parse_args(argv)
    try:
        tree = apply_overrides({"can": {"interface": "virtual", "channel": "fin0"}}, args.set)
        cfg = from_mapping(LogConfig, tree)
        check_log_file(args.outfile)
    except ConfigError as exc:
        print(f"hil.canlog: error: {exc}", file=sys.stderr)
        return 2
    bus = ManagedBus(cfg.can, proven_by="receive")  # it never sends
    flag = {"stop": False}
    signal.signal(signal.SIGTERM, lambda *_: flag.__setitem__("stop", True))
    signal.signal(signal.SIGINT, lambda *_: flag.__setitem__("stop", True))
    raise_to_fifo(args.fifo, "hil.canlog")  # after the imports and the bus (hil/rtprio.py)
    try:
        n = record(bus, args.outfile, lambda: flag["stop"])
    finally:
        bus.close()
    print(f"hil.canlog: {n} frames to {args.outfile}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
