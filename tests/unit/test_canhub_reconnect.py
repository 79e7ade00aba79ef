"""The serial CAN hub forgets what it held for a node's previous connection when the node
reconnects: a restarted node's first bytes are a whole frame, not the end of one.

A node that stops reading fills its tty; the hub then holds the unwritten end of the frame
the tty took only the start of (``_Port.pending``), to finish it on the next write. If the
node closes its port (killed) and opens it again (restarted, with its tty input flushed as
pyserial's ``open`` does), that frame's start is gone: the end, written then, would be
garbage at the front of the new connection's stream, where a frame's start is expected.
"""

from __future__ import annotations

import os
import termios
import time
import tty
from pathlib import Path

from hil.canhub import END, START, SerialCanHub, split_frames

try:  # tests/ as a package, or tests/unit on sys.path
    from tests.unit.test_canhub import _drain
except ModuleNotFoundError:
    from test_canhub import _drain  # type: ignore[no-redef]


def _frame(k: int, dlc: int) -> bytes:
    """A python-can serial frame, ID 0x10, ``dlc`` data bytes of ``k``."""
    data = k.to_bytes(8, "little")[:dlc]
    head = bytes([START]) + bytes(4) + bytes([dlc]) + (0x10).to_bytes(4, "little")
    return head + data + bytes([END])


def _open_node(path: str) -> int:
    """Open a hub port as a node does (raw, non-blocking, stale input flushed)."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    termios.tcflush(fd, termios.TCIFLUSH)
    return fd


def _until(cond, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def test_a_reconnecting_node_gets_no_frame_end_held_for_its_previous_connection(
    tmp_path: Path,
) -> None:
    """After the node's port is closed and opened again, the first bytes it gets are
    exactly the next frame sent on the bus: the end of the frame the hub had cut for the
    previous connection is dropped, not written first."""
    with SerialCanHub(2, tmp_path / "bus") as hub:
        sender, stalled = hub.ports
        tx = _open_node(hub.links[0])
        rx = _open_node(hub.links[1])
        try:
            assert _until(lambda: sender.connected and stalled.connected)
            # rx never reads: flood it until the hub holds the end of a cut frame (frames
            # of 11..19 bytes, so that the tty's fill level ends inside one)
            k = 0
            while not stalled.pending:
                assert k < 50_000, "the hub never cut a frame"
                try:
                    os.write(tx, b"".join(_frame(k + i, (k + i) % 9) for i in range(16)))
                    k += 16
                except BlockingIOError:
                    time.sleep(0.001)
            os.close(rx)  # the node dies ...
            rx = -1
            assert _until(lambda: not stalled.connected)
            rx = _open_node(hub.links[1])  # ... and is restarted
            assert _until(lambda: stalled.connected)
            os.write(tx, _frame(999, 8))
            got = bytearray()
            assert _until(lambda: got.extend(_drain(rx)) or len(got) >= len(_frame(999, 8)))
            time.sleep(0.02)  # anything more would have come with it
            got += _drain(rx)
        finally:
            os.close(tx)
            if rx >= 0:
                os.close(rx)
    assert bytes(got) == _frame(999, 8)
    assert split_frames(bytearray(got)) == ([_frame(999, 8)], 0)
