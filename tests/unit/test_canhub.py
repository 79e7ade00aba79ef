"""The serial CAN hub writes whole frames to a node that stops reading (no cut frames)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import tty
from pathlib import Path

from hil.canhub import END, START, SerialCanHub, _Port, split_frames


def frame(k: int) -> bytes:
    """One serial-framed CAN frame (python-can ``serial`` layout) carrying ``k``."""
    data = k.to_bytes(8, "little")
    return (
        bytes([START])
        + b"\0\0\0\0"
        + bytes([8])
        + (0x10).to_bytes(4, "little")
        + data
        + bytes([END])
    )


def test_a_node_that_stops_reading_gets_whole_frames_only(tmp_path: Path) -> None:
    """Before: a short write cut the frame it ended in, and the next frame's start byte was
    read as that frame's end (one run: 12 garbage bytes and an 18-byte frame after 9000
    frames to a node that did not read). A pty in raw mode, as the hub's ports are, takes
    part of a write when it is nearly full (a pipe would take all or nothing)."""
    hub = SerialCanHub(2, tmp_path / "bus")
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    os.set_blocking(slave, False)
    port = _Port(master, os.ttyname(slave), tmp_path / "pty", None)
    try:
        sent = 0
        cut = 0  # writes that ended inside a frame: the path under test
        received = bytearray()
        for round_ in range(3):
            for _ in range(800):  # 19-byte frames, 8 per write: far beyond the tty's buffer
                hub._write(port, [frame(sent + i) for i in range(8)])
                sent += 8
                cut += bool(port.pending)
            # the node reads again: first what was queued, then the begun frame's end and
            # one more frame
            received += _drain(slave)
            hub._write(port, [frame(sent)])
            sent += 1
            received += _drain(slave)
            assert not port.pending, round_
        assert cut > 0 and port.frames_lost > 0
        frames, skipped = split_frames(received)
        assert skipped == 0 and not received  # no garbage, no cut frame left over
        ks = [int.from_bytes(f[10:18], "little") for f in frames]
        assert ks == sorted(ks) and ks[-1] == sent - 1  # in order, and the bus goes on
        assert len(ks) + port.frames_lost == sent  # every frame written or counted lost
    finally:
        os.close(master)
        os.close(slave)
        hub.stop()


def _drain(fd: int) -> bytes:
    out = bytearray()
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return bytes(out)
        if not chunk:
            return bytes(out)
        out += chunk


def test_the_frames_a_node_sends_right_after_opening_its_port_are_forwarded(
    tmp_path: Path,
) -> None:
    """Before: the hub's connect probe (every 20 ms) read the new node's first bytes and threw
    them away, uncounted: frames 0–4 sent right after opening never arrived."""
    import time

    import can

    with SerialCanHub(2, tmp_path / "bus") as hub:
        rx = can.Bus(interface="serial", channel=hub.links[1], timeout=0.01)
        try:
            time.sleep(0.1)  # the reader is connected
            tx = can.Bus(interface="serial", channel=hub.links[0])
            try:
                for k in range(5):  # at once: before the hub's probe has seen the port
                    tx.send(can.Message(arbitration_id=0x10, data=bytes([k]), is_extended_id=False))
                got: list[int] = []
                deadline = time.monotonic() + 2.0
                while len(got) < 5 and time.monotonic() < deadline:
                    if (msg := rx.recv(0.01)) is not None:
                        got.append(msg.data[0])
            finally:
                tx.shutdown()
        finally:
            rx.shutdown()
    assert got == [0, 1, 2, 3, 4]


def test_the_hub_process_exits_0_on_sigterm_and_sigint(tmp_path: Path) -> None:
    """The signal handlers only set a flag (an Event.set() there can deadlock the main
    thread's wait); the hub must still notice within its 50 ms poll and exit cleanly."""
    for signum in (signal.SIGTERM, signal.SIGINT):
        folder = tmp_path / f"links-{signum}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "hil.canhub", "--ports", "2", "--dir", str(folder)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            cwd=Path(__file__).resolve().parents[2],
        )
        try:
            links = proc.stdout.readline().decode().split()
            assert len(links) == 2 and all(os.path.exists(link) for link in links), links
            t0 = time.monotonic()
            proc.send_signal(signum)
            code = proc.wait(timeout=5)
            elapsed = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
        assert code == 0 and elapsed < 1.0, (signum, code, elapsed)
