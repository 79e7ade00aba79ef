"""CAN transports: virtual (in-process), serial over a socat pty pair, socketcan if present."""

from __future__ import annotations

import errno
import os
import random
import socket
import subprocess
import sys
import threading
import time
import tty
import uuid
from pathlib import Path

import can
import pytest

from fincontroller.can.bus import BusConfig, ManagedBus, filter_ids, open_bus
from fincontroller.can.codec import LOOP_INPUTS, Codec, E2EError, UnknownFrame
from fincontroller.can.ptypair import SocatError, SocatPtyPair, socat_available
from fincontroller.settings import ConfigError, from_mapping

needs_socat = pytest.mark.skipif(
    not socat_available(), reason="socat not installed: serial transport over a pty pair untested"
)


def _virtual(**kw) -> BusConfig:
    return BusConfig(interface="virtual", channel=f"test-{uuid.uuid4().hex}", **kw)


def _fin(codec: Codec, angle: float) -> can.Message:
    return codec.encode("FinAngleSensor", {"FinAngle": angle})


def _status(codec: Codec) -> can.Message:
    return codec.encode(
        "ControllerStatus",
        {
            "Mode": 1,
            "Authority": 1,
            "FinAngle": 0.0,
            "PlannedReference": 0.0,
            "SwashCommand": 0.0,
            "ActiveFaults": 0,
        },
    )


def _wait_drain(bus: ManagedBus, n: int, timeout_s: float = 2.0) -> list[can.Message]:
    """Collect ``n`` frames from a cross-process transport (polling, not blocking)."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got.extend(bus.drain(n - len(got)))
        if len(got) < n:
            time.sleep(0.001)
    return got


# --- configuration --------------------------------------------------------------------------


def test_config_from_mapping_names_the_key() -> None:
    cfg = from_mapping(BusConfig, {"interface": "serial", "channel": "/dev/pts/9"}, "can")
    assert cfg.interface == "serial" and cfg.bitrate == 1_000_000
    with pytest.raises(ConfigError, match=r"can\.interface"):
        from_mapping(BusConfig, {"interface": "udp_multicast"}, "can")
    with pytest.raises(ConfigError, match=r"can\.bitrate"):
        from_mapping(BusConfig, {"bitrate": 2_000_000}, "can")
    with pytest.raises(ConfigError, match=r"can\.filters\[0\]"):
        from_mapping(BusConfig, {"filters": ["x"]}, "can")
    with pytest.raises(ConfigError, match="11-bit"):
        from_mapping(BusConfig, {"filters": [0x800]}, "can")
    assert from_mapping(BusConfig, {"filters": [16, 0x11]}, "can").filters == (16, 17)


def test_filter_ids_from_dbc_names_and_config() -> None:
    codec = Codec()
    assert filter_ids(BusConfig()) is None
    ids = filter_ids(BusConfig(filters=(0x700,)), LOOP_INPUTS, codec)
    assert ids == frozenset({0x700, *codec.frame_ids(LOOP_INPUTS)})


# --- virtual ------------------------------------------------------------------------------


def test_virtual_send_receive_and_nonblocking_drain() -> None:
    codec = Codec()
    cfg = _virtual()
    with ManagedBus(cfg) as tx, ManagedBus(cfg) as rx:
        assert tx.healthy and rx.healthy
        assert rx.recv_nowait() is None  # nothing pending: returns at once
        assert rx.drain(8) == []
        for i in range(5):
            assert tx.send(_fin(codec, float(i)))
        first = rx.drain(3)
        rest = rx.drain(8)
        angles = [codec.decode(m)[1]["FinAngle"] for m in first + rest]
        assert len(first) == 3 and angles == [0.0, 1.0, 2.0, 3.0, 4.0]
        buf: list[can.Message] = [_fin(codec, 9.0)]
        assert rx.drain(4, into=buf) is buf and buf == []  # cleared, reused
        assert tx.frames_sent == 5 and rx.frames_received == 5
        assert tx.error_count == rx.error_count == 0


def test_virtual_filters_from_receive_names() -> None:
    codec = Codec()
    cfg = _virtual()
    with ManagedBus(cfg) as tx, ManagedBus(cfg, receive=LOOP_INPUTS, codec=codec) as rx:
        for _ in range(3):
            tx.send(_status(codec))  # not a loop input
        tx.send(_fin(codec, 5.0))
        tx.send(_status(codec))
        got = rx.drain(8)
        assert [codec.decode(m)[0] for m in got] == ["FinAngleSensor"]
        assert rx.frames_filtered == 4
        # a 29-bit frame numbered like an input is another frame: filtered, as by the
        # kernel's filters with socketcan (before, it passed uncounted)
        fin_id = codec.frame_id("FinAngleSensor")
        tx.send(can.Message(arbitration_id=fin_id, data=b"\0" * 4, is_extended_id=True))
        assert rx.drain(8) == [] and rx.frames_filtered == 5


def test_recv_nowait_skips_filtered_frames_and_drain_is_bounded() -> None:
    codec = Codec()
    cfg = _virtual()
    with ManagedBus(cfg) as tx, ManagedBus(cfg, receive=["FinAngleSensor"], codec=codec) as rx:
        tx.send(_status(codec))
        tx.send(_fin(codec, 2.0))
        msg = rx.recv_nowait()
        assert msg is not None and codec.decode(msg)[1]["FinAngle"] == 2.0
        for _ in range(100):  # a flood of frames nobody asked for
            tx.send(_status(codec))
        tx.send(_fin(codec, 3.0))
        assert rx.drain(2) == []  # gives up after 4 * max_frames reads
        assert rx.frames_filtered == 1 + 8
        got = []
        for _ in range(30):
            got += rx.drain(2)
        assert [codec.decode(m)[1]["FinAngle"] for m in got] == [3.0]


def test_open_bus_sets_python_can_filters() -> None:
    codec = Codec()
    cfg = _virtual()
    raw_rx = open_bus(cfg, receive=["SwashAngleSensor"], codec=codec)
    raw_tx = open_bus(cfg)
    try:
        raw_tx.send(_fin(codec, 1.0))
        raw_tx.send(codec.encode("SwashAngleSensor", {"SwashAngle": 2.0}))
        msg = raw_rx.recv(timeout=1.0)
        assert msg is not None and codec.decode(msg)[0] == "SwashAngleSensor"
    finally:
        raw_rx.shutdown()
        raw_tx.shutdown()


def test_receive_own_messages() -> None:
    codec = Codec()
    with ManagedBus(_virtual(receive_own_messages=True)) as bus:
        bus.send(_fin(codec, 3.0))
        assert codec.decode(bus.drain(2)[0])[1]["FinAngle"] == 3.0


# --- error handling with a scripted bus --------------------------------------------------------


class _ScriptedBus(can.BusABC):
    """A bus whose send/recv raise the queued exceptions, then succeed."""

    def __init__(self, send_errors=(), recv_errors=()) -> None:
        super().__init__(channel="scripted")
        self.send_errors = list(send_errors)
        self.recv_errors = list(recv_errors)
        self.sent: list[can.Message] = []
        self.closed = False

    def send(self, msg, timeout=None) -> None:
        if self.send_errors:
            raise self.send_errors.pop(0)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        if self.recv_errors:
            raise self.recv_errors.pop(0)
        return None, False

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


def test_transient_errors_are_counted_then_the_bus_goes_down() -> None:
    codec = Codec()
    scripted = _ScriptedBus(send_errors=[can.CanOperationError("arbitration lost")] * 3)
    bus = ManagedBus(BusConfig(max_consecutive_errors=3), opener=lambda cfg: scripted)
    msg = _fin(codec, 0.0)
    assert not bus.send(msg) and bus.healthy  # one bad send: counted, still up
    assert not bus.send(msg) and bus.healthy
    assert not bus.send(msg) and not bus.healthy  # third in a row: down
    assert scripted.closed and bus.error_count == 3 and bus.send_failures == 3
    assert not bus.send(msg) and bus.send_failures == 4  # down: refused, not raised
    assert bus.recv_nowait() is None and bus.drain(5) == []


def test_success_resets_the_consecutive_count_and_enobufs_is_transient() -> None:
    codec = Codec()
    full = OSError(errno.ENOBUFS, "No buffer space available")
    timeout = can.CanTimeoutError("tx")
    scripted = _ScriptedBus(send_errors=[full, full])
    bus = ManagedBus(BusConfig(max_consecutive_errors=3), opener=lambda cfg: scripted)
    msg = _fin(codec, 0.0)
    assert not bus.send(msg) and not bus.send(msg)
    assert bus.healthy  # a full transmit queue is not a vanished bus
    assert bus.send(msg) and len(scripted.sent) == 1  # success: the streak restarts
    scripted.send_errors = [timeout, timeout]
    assert not bus.send(msg) and not bus.send(msg) and bus.healthy
    scripted.send_errors = [full]
    assert not bus.send(msg) and not bus.healthy  # third failure in a row: down
    assert bus.error_count == 5 and bus.send_failures == 5


def _opener(opened: list[_ScriptedBus], failures: list[BaseException]):
    """Opens a scripted bus; once one is open, raises ``failures`` one by one, then opens."""

    def opener(cfg: BusConfig) -> can.BusABC:
        if opened and failures:
            raise failures.pop(0)
        opened.append(_ScriptedBus())
        return opened[-1]

    return opener


def test_vanished_device_goes_down_at_once_and_reconnect_backs_off() -> None:
    codec = Codec()
    opened: list[_ScriptedBus] = []
    cfg = BusConfig(reconnect_initial_s=0.1, reconnect_max_s=0.25)
    bus = ManagedBus(cfg, opener=_opener(opened, [OSError(errno.ENODEV, "No such device")] * 3))
    assert bus.healthy
    # a read error caused by an OSError: the device is gone
    opened[0].recv_errors = [can.CanOperationError("read")]
    opened[0].recv_errors[0].__cause__ = OSError(errno.EIO, "Input/output error")
    assert bus.recv_nowait() is None and not bus.healthy and opened[0].closed
    assert not bus.reconnect(10.0)  # attempt 1 fails; next no earlier than 10.1
    assert bus.next_attempt_s == pytest.approx(10.1)
    assert not bus.reconnect(10.05)  # backoff not expired: no attempt made
    assert bus.open_failures == 1
    assert not bus.reconnect(10.1)  # attempt 2 fails; delay 0.2
    assert bus.next_attempt_s == pytest.approx(10.3)
    assert not bus.reconnect(10.3)  # attempt 3 fails; delay capped at 0.25
    assert bus.next_attempt_s == pytest.approx(10.55)
    assert bus.reconnect(10.55) and bus.healthy  # attempt 4 succeeds
    assert bus.reconnects == 1 and bus.open_failures == 3
    assert bus.send(_fin(codec, 1.0)) and len(opened[-1].sent) == 1


def test_a_reopened_bus_is_proven_by_a_send_and_an_unproven_drop_backs_off() -> None:
    codec = Codec()
    down = OSError(errno.ENETDOWN, "Network is down")
    opened: list[_ScriptedBus] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        # the second to the fourth bus: the first send finds the device down
        opened.append(_ScriptedBus(send_errors=[down] if 1 <= len(opened) <= 3 else []))
        return opened[-1]

    cfg = BusConfig(reconnect_initial_s=0.1, reconnect_max_s=0.25)
    bus = ManagedBus(cfg, opener=opener)
    assert bus.healthy and bus.proven  # the first open is trusted until it fails
    msg = _fin(codec, 0.0)
    bus._error(OSError(errno.EIO, "Input/output error"))  # a proven bus vanishes
    assert bus.reconnect(10.0) and bus.healthy and not bus.proven  # reopened at once
    assert not bus.send(msg) and not bus.healthy  # down before it sent a frame
    assert not bus.reconnect(10.0)  # that counts as a failed open: wait 0.1 s
    assert bus.next_attempt_s == pytest.approx(10.1) and len(opened) == 2
    assert bus.reconnect(10.1) and not bus.send(msg)  # again unproven and down
    assert not bus.reconnect(10.1) and bus.next_attempt_s == pytest.approx(10.3)  # 0.2 s
    assert bus.reconnect(10.3) and not bus.send(msg)
    assert not bus.reconnect(10.3) and bus.next_attempt_s == pytest.approx(10.55)  # capped
    assert bus.reconnect(10.55) and bus.send(msg) and bus.proven  # proven: backoff reset
    assert bus.stats()["proven"] and bus.reconnects == 4 and len(opened) == 5
    bus._error(OSError(errno.EIO, "Input/output error"))
    assert bus.reconnect(10.6)  # a proven bus that vanishes is reopened at once, as before


class _ListeningBus(_ScriptedBus):
    """A scripted bus that delivers the frames in ``incoming``."""

    def __init__(self) -> None:
        super().__init__()
        self.incoming: list[can.Message] = []

    def _recv_internal(self, timeout):
        if self.incoming:
            return self.incoming.pop(0), False
        return super()._recv_internal(timeout)


def test_a_listener_is_proven_by_a_received_frame_so_its_backoff_resets() -> None:
    """A logger never sends. Before, its reopened bus was never proven, so every drop
    counted as a failed open and the backoff doubled each time, to 2 s: five hub restarts
    left gaps of 0.11, 0.22, 0.41, 0.80 and 1.59 s in the log."""
    codec = Codec()
    opened: list[_ListeningBus] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        opened.append(_ListeningBus())
        return opened[-1]

    cfg = BusConfig(reconnect_initial_s=0.1, reconnect_max_s=2.0)

    def drop_reopen_receive(bus: ManagedBus, t: float) -> bool:
        bus._error(OSError(errno.EIO, "Input/output error"))
        if not bus.reconnect(t):
            return False
        opened[-1].incoming.append(_fin(codec, 1.0))
        assert len(bus.drain(5)) == 1
        return True

    listener = ManagedBus(cfg, opener=opener, proven_by="receive")
    for _ in range(3):  # each reopened bus proven by its frame: reopened at once each time
        assert drop_reopen_receive(listener, 10.0) and listener.proven
    sender = ManagedBus(cfg, opener=opener)  # proven by a send only
    assert drop_reopen_receive(sender, 10.0) and not sender.proven  # the first drop: at once
    assert not drop_reopen_receive(sender, 10.0)  # unproven: a failed open, backing off
    assert sender.next_attempt_s == pytest.approx(10.1)
    with pytest.raises(ValueError, match="proven_by"):
        ManagedBus(cfg, opener=opener, proven_by="both")


def test_background_reconnect_keeps_the_backoff_and_the_owner_only_adopts() -> None:
    """The worker's part (work) opens with the backoff; the owner's poll never opens."""
    codec = Codec()
    opened: list[_ScriptedBus] = []
    cfg = BusConfig(reconnect_initial_s=0.1, reconnect_max_s=0.25)
    bus = ManagedBus(cfg, opener=_opener(opened, [OSError(errno.ENODEV, "No such device")] * 2))
    rc = bus.reconnect_in_background(clock=lambda: 0.0, thread=False)
    bus._error(OSError(errno.EIO, "Input/output error"))  # the device vanished
    assert not bus.healthy and opened[0].closed
    for _ in range(3):
        assert not bus.reconnect_nowait()  # the owner: no open attempt, ever
    assert bus.open_failures == 0 and len(opened) == 1
    assert not rc.work(10.0) and bus.next_attempt_s == pytest.approx(10.1)  # attempt 1 fails
    assert not rc.work(10.05) and bus.open_failures == 1  # backoff not expired: no attempt
    assert not rc.work(10.1) and bus.next_attempt_s == pytest.approx(10.3)  # attempt 2 fails
    assert rc.work(10.3) and len(opened) == 2  # attempt 3 opens: waiting for the owner
    assert not bus.healthy and bus.send(_fin(codec, 0.0)) is False  # not yet adopted
    assert rc.work(10.4) and len(opened) == 2  # no second bus while one waits
    assert bus.reconnect_nowait() and bus.healthy and bus.reconnects == 1
    assert bus.send(_fin(codec, 1.0)) and len(opened[1].sent) == 1
    assert not rc.work(10.5) and len(opened) == 2  # healthy: nothing to do
    bus.close()
    assert opened[1].closed and bus.reconnector is None


def test_background_reconnect_thread_opens_while_the_owner_keeps_going() -> None:
    """A slow open (blocked here until released) never holds up the owner's calls."""
    entered, release = threading.Event(), threading.Event()
    opened: list[_ScriptedBus] = []
    owner = threading.get_ident()

    def opener(cfg: BusConfig) -> can.BusABC:
        if opened:
            assert threading.get_ident() != owner  # never on the owner's thread
            entered.set()
            assert release.wait(5.0)
        opened.append(_ScriptedBus())
        return opened[-1]

    bus = ManagedBus(BusConfig(reconnect_initial_s=0.001), opener=opener)
    rc = bus.reconnect_in_background()
    bus._error(OSError(errno.EIO, "Input/output error"))
    msg = _fin(Codec(), 0.0)
    assert not bus.reconnect_nowait()  # wakes the worker
    assert entered.wait(5.0)
    for _ in range(200):  # the worker is blocked inside the open meanwhile
        assert not bus.reconnect_nowait()
        bus.send(msg)
    assert bus.send_failures == 200 and len(opened) == 1 and not release.is_set()
    release.set()
    deadline = time.monotonic() + 5.0
    while not bus.reconnect_nowait() and time.monotonic() < deadline:
        time.sleep(0.001)
    assert bus.healthy and bus.reconnects == 1 and len(opened) == 2
    bus.close()
    assert rc.thread is not None and not rc.thread.is_alive()  # close stops the worker
    assert opened[1].closed


def test_stopping_the_worker_mid_open_closes_the_bus_it_opened() -> None:
    entered, release = threading.Event(), threading.Event()
    opened: list[_ScriptedBus] = []

    def opener(cfg: BusConfig) -> can.BusABC:
        if opened:
            entered.set()
            assert release.wait(5.0)
        opened.append(_ScriptedBus())
        return opened[-1]

    bus = ManagedBus(BusConfig(), opener=opener)
    rc = bus.reconnect_in_background()
    bus._error(OSError(errno.EIO, "Input/output error"))
    assert not bus.reconnect_nowait()  # wakes the worker
    assert entered.wait(5.0)
    rc.stop(timeout_s=0.05)  # the open is still in progress
    release.set()
    rc.thread.join(5.0)
    assert not rc.thread.is_alive() and len(opened) == 2 and opened[1].closed
    assert not bus.reconnect_nowait() and not bus.healthy
    bus.close()


def test_open_failure_at_start_does_not_raise() -> None:
    def opener(cfg: BusConfig) -> can.BusABC:
        raise can.CanInitializationError("no such interface")

    bus = ManagedBus(BusConfig(), opener=opener)
    assert not bus.healthy and bus.open_failures == 1 and "no such interface" in bus.last_error
    assert bus.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False)) is False
    assert bus.stats()["healthy"] is False


# --- serial over socat -------------------------------------------------------------------------


@pytest.fixture
def pty_pair(tmp_path: Path):
    pair = SocatPtyPair(links=(tmp_path / "a", tmp_path / "b"))
    pair.start()
    yield pair
    pair.stop()


def _serial(path: str, **kw) -> BusConfig:
    return BusConfig(interface="serial", channel=path, **kw)


def _raw_pty() -> tuple[int, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)  # as pyserial opens it (O_NONBLOCK)
    return master, slave


def test_tty_write_slowed_by_preemption_is_not_a_timeout(monkeypatch) -> None:
    """A frame written completely is sent, however long the thread was off the CPU meanwhile
    (pyserial's own write reports that as a write time-out, i.e. "not sent")."""
    import serial

    import fincontroller.can.bus as busmod

    master, slave = _raw_pty()
    real_write = os.write

    def preempted_write(fd: int, data) -> int:
        time.sleep(0.01)  # 5 × the 2 ms time-out, inside the call
        return real_write(fd, data)

    try:
        monkeypatch.setattr(busmod.os, "write", preempted_write)
        assert busmod.TtyWriter(slave, 0.002)(b"\xaa0123456789\xbb") == 12
        monkeypatch.undo()
        assert os.read(master, 64) == b"\xaa0123456789\xbb"
        # the same through pyserial's write: the bytes went out, yet it raises
        ser = serial.serial_for_url(os.ttyname(slave), timeout=0, write_timeout=0.002)
        try:
            monkeypatch.setattr(os, "write", preempted_write)
            with pytest.raises(serial.SerialTimeoutException):
                ser.write(b"\xaa0123456789\xbb")
            monkeypatch.undo()
            assert os.read(master, 64) == b"\xaa0123456789\xbb"
        finally:
            ser.close()
    finally:
        os.close(master)
        os.close(slave)


def test_tty_write_times_out_only_on_a_full_buffer() -> None:
    import serial

    from fincontroller.can.bus import TtyWriter

    master, slave = _raw_pty()
    try:
        write = TtyWriter(slave, 0.02)
        t0 = time.monotonic()
        with pytest.raises(serial.SerialTimeoutException):
            for _ in range(100_000):  # nobody reads the other end: the buffer fills
                write(b"\x00" * 64)
        assert 0.02 <= time.monotonic() - t0 < 5.0
    finally:
        os.close(master)
        os.close(slave)


@needs_socat
def test_serial_over_socat_both_directions(pty_pair: SocatPtyPair) -> None:
    codec = Codec()
    assert pty_pair.alive and Path(pty_pair.a).exists() and pty_pair.ptys is not None
    with (
        ManagedBus(_serial(pty_pair.a)) as a,
        ManagedBus(_serial(pty_pair.b), receive=LOOP_INPUTS, codec=codec) as b,
    ):
        assert a.healthy and b.healthy
        from fincontroller.can.bus import TtyWriter

        assert isinstance(a.bus._ser.write, TtyWriter)  # not pyserial's write (see above)
        assert b.drain(4) == []  # nothing pending: does not wait
        a.send(_status(codec))  # filtered out on b
        for i in range(10):
            assert a.send(_fin(codec, i * 0.5))
        got = _wait_drain(b, 10)
        assert [codec.decode(m)[1]["FinAngle"] for m in got] == [i * 0.5 for i in range(10)]
        b.send(codec.encoder("ValveCommand").pack(1, -2.5))
        back = _wait_drain(a, 1)
        assert codec.decode(back[0]) == (
            "ValveCommand",
            {"AliveCounter": 0, "ValveEnable": 1, "ValveCurrent": -2.5},
        )
        assert b.frames_filtered == 1 and a.error_count == b.error_count == 0
        # a wall-clock timestamp does not fit the serial framing's u32 ms: the message is
        # refused and counted, the bus stays up
        stamped = _fin(codec, 1.0)
        stamped.timestamp = time.time()
        for _ in range(5):
            assert not a.send(stamped)
        assert a.healthy and a.invalid_messages == 5 and a.send(_fin(codec, 1.0))


@needs_socat
def test_a_reopened_serial_port_does_not_deliver_what_its_pty_held(
    pty_pair: SocatPtyPair,
) -> None:
    """Frames its previous owner left unread (a hung daemon or plant node, restarted) are
    not delivered as new on the next open: pyserial's open() flushes the tty's input (a
    review suspected they were; this guards it)."""
    codec = Codec()
    with ManagedBus(_serial(pty_pair.a)) as a:
        b = ManagedBus(_serial(pty_pair.b), receive=LOOP_INPUTS, codec=codec)
        for i in range(20):
            assert a.send(_fin(codec, i * 0.5))
        time.sleep(0.2)  # through socat into b's pty, where its owner does not read (hangs)
        b.close()  # ... and is restarted
        with ManagedBus(_serial(pty_pair.b), receive=LOOP_INPUTS, codec=codec) as b2:
            assert a.send(_fin(codec, 33.0))
            got = _wait_drain(b2, 1)
            assert [codec.decode(m)[1]["FinAngle"] for m in got] == [33.0]
            time.sleep(0.05)
            assert b2.drain(50) == []


@needs_socat
def test_serial_across_processes(pty_pair: SocatPtyPair) -> None:
    codec = Codec()
    child = (
        "import sys\n"
        "from fincontroller.can.bus import BusConfig, ManagedBus\n"
        "from fincontroller.can.codec import Codec\n"
        "c = Codec()\n"
        "bus = ManagedBus(BusConfig(interface='serial', channel=sys.argv[1]))\n"
        "ok = all(bus.send(c.encode('SwashAngleSensor', {'SwashAngle': i / 4})) "
        "for i in range(20))\n"
        "bus.close()\n"
        "sys.exit(0 if ok else 1)\n"
    )
    with ManagedBus(_serial(pty_pair.b)) as rx:
        proc = subprocess.run(
            [sys.executable, "-c", child, pty_pair.a], timeout=30, capture_output=True
        )
        assert proc.returncode == 0, proc.stderr.decode()
        got = _wait_drain(rx, 20)
    assert [codec.decode(m)[1]["SwashAngle"] for m in got] == [i / 4 for i in range(20)]


@needs_socat
def test_serial_vanished_bus_then_reconnect(pty_pair: SocatPtyPair) -> None:
    codec = Codec()
    a = ManagedBus(_serial(pty_pair.a), receive=LOOP_INPUTS, codec=codec)
    b = ManagedBus(_serial(pty_pair.b), receive=LOOP_INPUTS, codec=codec)
    try:
        assert a.send(_fin(codec, 1.0)), a.last_error
        assert len(_wait_drain(b, 1)) == 1
        pty_pair.kill()  # the "cable" is cut abruptly
        # neither side raises; both notice the loss within a few calls
        deadline = time.monotonic() + 2.0
        while (a.healthy or b.healthy) and time.monotonic() < deadline:
            a.send(_fin(codec, 2.0))
            b.drain(4)
            time.sleep(0.001)
        assert not a.healthy and not b.healthy
        assert a.error_count >= 1 and b.error_count >= 1 and a.last_error
        assert a.reconnect(100.0) is False  # nothing to open while socat is gone
        assert b.reconnect(100.0) is False
        pty_pair.start()  # same link names, new ptys
        assert a.reconnect(100.0 + 10.0) and b.reconnect(100.0 + 10.0)
        assert a.reconnects == 1 and b.reconnects == 1
        assert a.send(_fin(codec, 3.0)), a.last_error
        got = _wait_drain(b, 1)
        assert codec.decode(got[0])[1]["FinAngle"] == 3.0
    finally:
        a.close()
        b.close()


@needs_socat
def test_serial_line_noise_never_raises(pty_pair: SocatPtyPair) -> None:
    """Garbage bytes on the tty between frames: counted errors, no exception, frames resume."""

    codec = Codec()
    rng = random.Random(1)
    rx = ManagedBus(_serial(pty_pair.b))
    tx = ManagedBus(_serial(pty_pair.a))
    raw = os.open(pty_pair.a, os.O_RDWR | os.O_NOCTTY)
    good = 0
    try:
        for _ in range(50):
            noise = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            if rng.random() < 0.5:  # a false start byte followed by junk
                noise += b"\xaa" + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))
            os.write(raw, noise)
            tx.send(_fin(codec, 1.0))
            deadline = time.monotonic() + 0.05
            while time.monotonic() < deadline:
                for msg in rx.drain(8):
                    try:
                        name, values = codec.decode(msg)
                    except (E2EError, UnknownFrame):
                        continue  # misframed junk is rejected by the codec
                    assert name == "FinAngleSensor" and values["FinAngle"] == 1.0
                    good += 1
                    deadline = 0.0
                if not rx.healthy:
                    rx.reconnect(time.monotonic())
                time.sleep(0.0005)
        assert rx.recv_errors > 0  # the noise was seen and counted
        assert good >= 25  # junk may swallow the frame right after it, not most of them
    finally:
        os.close(raw)
        rx.close()
        tx.close()


@needs_socat
def test_socat_pair_without_links_reports_ptys() -> None:
    with SocatPtyPair() as pair:
        assert pair.a.startswith("/dev/") and pair.b.startswith("/dev/") and pair.a != pair.b
        assert os.path.exists(pair.a) and pair.pid is not None
    assert not pair.alive


@needs_socat
def test_socat_pair_links_are_removed_on_stop_and_replaced_on_restart(tmp_path: Path) -> None:
    links = (tmp_path / "x", tmp_path / "y")
    pair = SocatPtyPair(links=links)
    pair.start()
    first = os.path.realpath(links[0])
    pair.kill()  # abrupt: socat cannot clean up
    pair.start()  # a stale link would make socat fail; start() replaces it
    assert pair.alive and Path(os.path.realpath(links[0])).exists()
    pair.stop()
    assert not links[0].is_symlink() and not links[1].is_symlink()
    assert first.startswith("/dev/")


def test_socat_missing_is_a_clear_error() -> None:
    with pytest.raises(SocatError, match="not found"):
        SocatPtyPair(socat="socat-does-not-exist-here").start()


# --- socketcan -------------------------------------------------------------------------------


def test_socketcan_vcan0_if_the_kernel_has_it() -> None:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError) as exc:
        pytest.skip(f"kernel has no SocketCAN (CONFIG_CAN unset?): {exc}")
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("no vcan0 interface: ip link add dev vcan0 type vcan && ip link set up vcan0")
    codec = Codec()
    cfg = BusConfig(interface="socketcan", channel="vcan0", receive_own_messages=False)
    try:
        a, b = ManagedBus(cfg), ManagedBus(cfg, receive=LOOP_INPUTS, codec=codec)
    except OSError as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"cannot open vcan0: {exc}")
    try:
        if not (a.healthy and b.healthy):
            pytest.skip(f"cannot open vcan0: {a.last_error or b.last_error}")
        a.send(_status(codec))
        a.send(_fin(codec, 4.0))
        got = _wait_drain(b, 1)
        assert codec.decode(got[0])[1]["FinAngle"] == 4.0
    finally:
        a.close()
        b.close()


def test_the_reconnect_benchmark_times_real_opens() -> None:
    """Since a bus closed before it sent a frame counts as a failed open (backoff), the bench's
    reconnect row timed calls that returned at once (0.2 µs "opens"); it now proves each bus
    before closing it and refuses a call that did not open."""
    import uuid

    from fincontroller.can.bench import _bus_cases

    cfg = BusConfig(interface="virtual", channel=f"bench-test-{uuid.uuid4().hex}")
    cases, close = _bus_cases(Codec(), cfg, cfg, "virtual")
    try:
        _, reopen, before, after = next(c for c in cases if "reconnect" in c[0])
        assert before is None and after is not None
        for _ in range(5):
            reopen()  # raises if no bus was opened
            after()
    finally:
        close()
