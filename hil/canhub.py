"""A CAN bus for N processes on a kernel without CAN: python-can ``serial`` over ptys.

A socat pty pair is a cable between exactly two endpoints; a HIL rig has three nodes (plant,
controller, central control unit) and tests add a fourth (garbage, flood). The hub owns the
master side of one pseudo-terminal per port and forwards every frame it reads on one port to
all the others, as a CAN bus would (a sender does not receive its own frame). Each node opens
its port's slave — published under a stable symlink, ``DIR/port0``, ``DIR/port1``… — with
``can.interface: serial``. Because the hub keeps the masters, a node may close its port and
open it again (a killed and restarted plant) without the others noticing anything but the
silence.

Frames are python-can's serial framing: ``0xAA | timestamp u32 | dlc u8 | id u32 | data |
0xBB``. Bytes that do not form a frame are dropped and counted.

A port may have an acceptance filter (a set of IDs), as a CAN controller has in hardware and
socketcan has in the kernel (``can_filters``): frames with other IDs are not delivered to it.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import select
import signal
import sys
import threading
import time
import tty
from pathlib import Path

from fincontroller.cliutil import fifo_priority
from hil.rtprio import raise_to_fifo
from hil.stalls import report_stall

START, END = 0xAA, 0xBB
HEADER = 10  # start, timestamp (4), dlc, id (4)
RTR_FLAG = 0x40000000  # in the id word of python-can's serial framing (as CAN_RTR_FLAG)
STALL_REPORT_S = 0.05  # a gap between two turns of the loop this long is reported on stderr


class _Port:
    __slots__ = (
        "accept", "buf", "connected", "dropped_bytes", "fd", "filtered", "frames_in", "frames_lost",
        "link", "path", "pending",
    )  # fmt: skip

    def __init__(self, fd: int, path: str, link: Path, accept: frozenset[int] | None) -> None:
        self.fd = fd
        self.path = path
        self.link = link
        self.buf = bytearray()
        self.connected = False
        self.frames_in = 0
        self.dropped_bytes = 0
        self.filtered = 0
        self.accept = accept
        self.pending = b""  # the unwritten end of a frame the tty took only part of
        self.frames_lost = 0  # frames not written: the node did not read (a full queue)


def split_frames(buf: bytearray) -> tuple[list[bytes], int]:
    """Cut complete serial-framed CAN frames off the front of ``buf`` (in place).

    Returns the frames and the number of garbage bytes skipped.
    """
    frames: list[bytes] = []
    skipped = 0
    i = 0
    n = len(buf)
    while i < n:
        if buf[i] != START:
            i += 1
            skipped += 1
            continue
        if n - i < HEADER + 1:
            break
        dlc = buf[i + 5]
        if dlc > 8:
            i += 1
            skipped += 1
            continue
        size = HEADER + dlc + 1
        if n - i < size:
            break
        if buf[i + size - 1] != END:
            i += 1
            skipped += 1
            continue
        frames.append(bytes(buf[i : i + size]))
        i += size
    del buf[:i]
    return frames, skipped


#: ports of one hub (each a pty and a link); beyond this the kernel's ptys run out
#: (100 000 failed with ENOSPC after 4 089 links)
MAX_PORTS = 64


class SerialCanHub:
    """The hub; :meth:`start` runs it in a daemon thread, :meth:`stop` ends it."""

    def __init__(
        self,
        ports: int,
        link_dir: str | os.PathLike[str],
        filters: dict[int, frozenset[int]] | None = None,
    ) -> None:
        if not 2 <= ports <= MAX_PORTS:
            raise ValueError(f"a bus needs 2..{MAX_PORTS} ports, got {ports}")
        beyond = sorted(p for p in (filters or {}) if not 0 <= p < ports)
        if beyond:
            raise ValueError(f"--filter for port {beyond[0]}: the hub has ports 0..{ports - 1}")
        self.link_dir = Path(link_dir)
        self.link_dir.mkdir(parents=True, exist_ok=True)
        self.ports: list[_Port] = []
        try:
            for i in range(ports):
                master, slave = os.openpty()
                tty.setraw(slave)
                path = os.ttyname(slave)
                os.close(slave)  # nodes open it; until then the master reads EIO
                os.set_blocking(master, False)
                link = self.link_dir / f"port{i}"
                with contextlib.suppress(FileNotFoundError):
                    link.unlink()
                port = _Port(master, path, link, (filters or {}).get(i))
                self.ports.append(port)  # before the link: a failure below removes both
                link.symlink_to(path)
        except BaseException:
            self._release()  # no dangling links to pty numbers the kernel hands out again
            raise
        self.frames_forwarded = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def links(self) -> list[str]:
        return [str(p.link) for p in self.ports]

    def start(self) -> SerialCanHub:
        self._thread = threading.Thread(target=self.run, name="can-hub", daemon=True)
        self._thread.start()
        return self

    def counters_line(self) -> str:
        """One line of the hub's counters, per port (printed at exit; before, nothing told
        that frames were lost to a node that did not read or bytes dropped as garbage)."""
        ports = "; ".join(
            f"port{i}: in {p.frames_in}, lost {p.frames_lost}, filtered {p.filtered}, "
            f"dropped bytes {p.dropped_bytes}"
            for i, p in enumerate(self.ports)
        )
        return f"can-hub: forwarded {self.frames_forwarded} frames; {ports}"

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._release()

    def _release(self) -> None:
        """Close every port and remove its link (only links to our own ptys)."""
        for p in self.ports:
            with contextlib.suppress(OSError):
                os.close(p.fd)
            with contextlib.suppress(OSError):
                if os.readlink(p.link) == p.path:
                    p.link.unlink()

    def __enter__(self) -> SerialCanHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _read(self, port: _Port) -> bytes | None:
        """Bytes from a port; None when no node has it open."""
        try:
            return os.read(port.fd, 65536)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:
                return None
            raise

    def _write(self, port: _Port, frames: list[bytes]) -> None:
        """Write whole frames: when the tty takes only part (the node is not reading), the
        frame it began is finished on a later write and the rest are lost, as from a full
        receive queue; the node never sees a cut frame."""
        data = port.pending + b"".join(frames)
        try:
            n = os.write(port.fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            port.connected = False
            port.pending = b""
            return
        if n == len(data):
            port.pending = b""
            return
        end = len(port.pending)
        if n < end:  # not even the begun frame's end went out: it waits, these are lost
            port.pending = port.pending[n:]
            port.frames_lost += len(frames)
            return
        port.pending = b""
        for i, f in enumerate(frames):
            if n < end + len(f):
                if n > end:  # this frame was begun: its end goes out first next time
                    port.pending = f[n - end :]
                    i += 1
                port.frames_lost += len(frames) - i
                return
            end += len(f)

    def run(self) -> None:
        poll = select.poll()
        registered: set[int] = set()
        next_probe = 0.0
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last >= STALL_REPORT_S:  # poll() waits 5 ms at most: this is a stall
                report_stall("can-hub", now - last, now)
            last = now
            if now >= next_probe:  # find ports whose node (re)appeared
                next_probe = now + 0.02
                for p in self.ports:
                    if not p.connected and (data := self._read(p)) is not None:
                        p.connected = True
                        p.buf.clear()
                        p.pending = b""
                        if data:  # what the node sent since it opened: forwarded, not lost
                            self._ingest(p, data)
                    if p.connected and p.fd not in registered:
                        poll.register(p.fd, select.POLLIN)
                        registered.add(p.fd)
            events = poll.poll(5)
            for fd, _ in events:
                port = next(p for p in self.ports if p.fd == fd)
                data = self._read(port)
                if data is None:
                    port.connected = False
                    poll.unregister(fd)
                    registered.discard(fd)
                    continue
                if data:
                    self._ingest(port, data)

    def _ingest(self, port: _Port, data: bytes) -> None:
        """Bytes read from ``port``: its whole frames go to every other connected port."""
        port.buf += data
        frames, skipped = split_frames(port.buf)
        port.dropped_bytes += skipped
        if not frames:
            return
        port.frames_in += len(frames)
        for other in self.ports:
            if other is port or not other.connected:
                continue
            if other.accept is None:
                self._write(other, frames)
                continue
            # the ID word without the RTR flag: a remote frame for an accepted ID passes, as
            # with socketcan's filters (before it was dropped); extended IDs and error frames
            # keep their flag bits and match no 11-bit filter entry
            keep = [
                f for f in frames if int.from_bytes(f[6:10], "little") & ~RTR_FLAG in other.accept
            ]
            other.filtered += len(frames) - len(keep)
            if keep:
                self._write(other, keep)
        self.frames_forwarded += len(frames)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ports", type=int, default=3, help="number of nodes on the bus")
    p.add_argument("--dir", default="/tmp/fin-can", help="folder for the port symlinks")
    p.add_argument(
        "--filter", action="append", default=[], metavar="PORT=ID,ID…",
        help="acceptance filter of a port, IDs in hex or decimal (e.g. 1=0x10,0x11)",
    )  # fmt: skip
    p.add_argument(
        "--fifo", type=fifo_priority, default=None, metavar="PRIO",
        help="SCHED_FIFO priority, taken after set-up (the hub thread inherits it)",
    )  # fmt: skip


def parse_filters(items: list[str]) -> dict[int, frozenset[int]]:
    """``PORT=ID,ID…`` items → {port: IDs}; ``ValueError`` naming a bad item."""
    out: dict[int, frozenset[int]] = {}
    for item in items:
        port, sep, ids = item.partition("=")
        try:
            if not sep:
                raise ValueError("expected PORT=ID,ID…")
            key = int(port)
            frame_ids = frozenset(int(x, 0) for x in ids.split(",") if x)
        except ValueError as exc:
            raise ValueError(f"--filter {item!r}: {exc}") from None
        if any(not 0 <= i <= 0x7FF for i in frame_ids):
            raise ValueError(f"--filter {item!r}: CAN IDs are 11-bit (0..0x7FF)")
        out[key] = frame_ids
    return out


def main(args: argparse.Namespace) -> int:
    try:
        hub = SerialCanHub(args.ports, args.dir, parse_filters(args.filter))
    except (ValueError, OSError) as exc:
        print(f"can-hub: error: {exc}", file=sys.stderr)
        return 2
    stop: list[int] = []  # a plain flag: Event.set() in a handler can deadlock its wait()
    signal.signal(signal.SIGTERM, lambda signum, _frame: stop.append(signum))
    signal.signal(signal.SIGINT, lambda signum, _frame: stop.append(signum))
    # the links line tells the rig the hub is up: only once a signal would be acted on
    # (before, a SIGTERM right after it could find Python's default handler: exit -15)
    print(" ".join(hub.links), flush=True)
    raise_to_fifo(args.fifo, "can-hub")  # before start(): the hub's thread inherits it
    with hub:
        while not stop:
            time.sleep(0.05)
    print(hub.counters_line(), file=sys.stderr, flush=True)  # the rig keeps it in hub.log
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m hil.canhub", description=__doc__)
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
