"""The serial CAN hub writes whole frames to a node that stops reading (no cut frames)."""

from __future__ import annotations

import os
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
    frames to a node that did not read)."""
    hub = SerialCanHub(2, tmp_path / "bus")
    r, w = os.pipe()  # a pipe fills up like the pty of a node that does not read
    os.set_blocking(w, False)
    os.set_blocking(r, False)
    port = _Port(w, "pipe", tmp_path / "pipe", None)
    try:
        sent = 0
        for _ in range(2000):  # 19-byte frames, 8 per write: far beyond the pipe's buffer
            hub._write(port, [frame(sent + i) for i in range(8)])
            sent += 8
        assert port.frames_lost > 0  # the buffer filled: frames were lost, whole
        received = bytearray()
        while True:
            try:
                chunk = os.read(r, 65536)
            except BlockingIOError:
                break
            received += chunk
        hub._write(port, [frame(sent)])  # the begun frame's end goes out first
        received += os.read(r, 65536)
        frames, skipped = split_frames(received)
        assert skipped == 0 and not received  # no garbage, no cut frame left over
        ks = [int.from_bytes(f[10:18], "little") for f in frames]
        assert ks == sorted(ks) and ks[-1] == sent  # in order, and the bus goes on
        assert len(ks) + port.frames_lost == sent + 1  # every frame written or counted lost
    finally:
        os.close(r)
        os.close(w)
        hub.stop()
