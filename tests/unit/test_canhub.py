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


def test_a_filtered_port_gets_remote_frames_for_its_ids_and_the_counters_are_told(
    tmp_path: Path,
) -> None:
    """Before: the filter compared the whole ID word, flags included, so a remote frame
    for an accepted ID was dropped (socketcan's filter passes it); and the hub's counters
    were never shown."""
    import time

    import can

    with SerialCanHub(2, tmp_path / "bus", {1: frozenset({0x10})}) as hub:
        rx = can.Bus(interface="serial", channel=hub.links[1], timeout=0.01)
        try:
            time.sleep(0.1)
            tx = can.Bus(interface="serial", channel=hub.links[0])
            try:
                tx.send(can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=0,
                                    is_extended_id=False))  # fmt: skip
                tx.send(can.Message(arbitration_id=0x10, is_extended_id=True, data=b"x"))
                tx.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b"y"))
                tx.send(can.Message(arbitration_id=0x12, is_extended_id=False, data=b"w"))
                tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"z"))
                got: list[can.Message] = []
                deadline = time.monotonic() + 2.0
                while len(got) < 2 and time.monotonic() < deadline:
                    if (msg := rx.recv(0.01)) is not None:
                        got.append(msg)
            finally:
                tx.shutdown()
        finally:
            rx.shutdown()
        line = hub.counters_line()
    assert [(m.is_remote_frame, bytes(m.data)) for m in got] == [(True, b""), (False, b"z")]
    # three filtered, one kept besides the remote frame (the count is of the rejected ones)
    assert "forwarded 5 frames" in line and "port1: in 0, lost 0, filtered 3" in line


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


def _hub_main(argv: list[str]) -> int:
    import argparse

    from hil.canhub import add_arguments, main

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return main(parser.parse_args(argv))


def test_bad_hub_arguments_are_exit_2_with_a_message(tmp_path: Path, capsys) -> None:
    """Before: ValueError / FileNotFoundError tracebacks (exit 1), and a filter for a port
    the hub does not have was ignored silently."""
    d = str(tmp_path / "links")
    for argv, needle in (
        (["--ports", "1", "--dir", d], "a bus needs 2..64 ports, got 1"),
        (["--ports", "2", "--dir", d, "--filter", "x"], "--filter 'x': expected PORT=ID"),
        (["--ports", "2", "--dir", d, "--filter", "1=zz"], "--filter '1=zz': invalid literal"),
        (["--ports", "2", "--dir", d, "--filter", "7=0x10"], "port 7: the hub has ports 0..1"),
        (["--ports", "2", "--dir", d, "--filter", "1=0x800"], "CAN IDs are 11-bit"),
        (["--ports", "2", "--dir", "/proc/no-such-dir"], "No such file or directory"),
    ):
        assert _hub_main(argv) == 2, argv
        assert needle in capsys.readouterr().err, argv
    assert not os.path.exists(d) or not os.listdir(d)


def test_a_hub_that_fails_half_way_removes_the_links_it_made(tmp_path: Path, monkeypatch) -> None:
    """Before: 4 089 dangling links were left (ENOSPC on openpty), pointing at pty numbers
    the kernel hands out again: a node opening one would get someone else's terminal."""
    import pytest

    real_openpty = os.openpty
    calls = {"n": 0}

    def openpty():
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(28, "No space left on device")
        return real_openpty()

    monkeypatch.setattr(os, "openpty", openpty)
    with pytest.raises(OSError):
        SerialCanHub(4, tmp_path)
    assert os.listdir(tmp_path) == []


def test_split_frames_resyncs_past_garbage_and_refuses_an_impossible_length() -> None:
    """Direct pins of the framing (a mutation review found none): a stray byte before a
    frame is skipped and counted; a header claiming more than 8 data bytes is no frame."""

    def fr(i: int, d: bytes = b"") -> bytes:
        head = bytes([START]) + bytes(4) + bytes([len(d)]) + i.to_bytes(4, "little")
        return head + d + bytes([END])

    good = fr(0x10, b"ab")
    assert split_frames(bytearray(b"\xaa" + good)) == ([good], 1)
    bad = bytes([START]) + bytes(4) + bytes([9]) + bytes(13) + bytes([END])
    assert split_frames(bytearray(bad))[0] == []
