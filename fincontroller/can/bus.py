"""CAN bus from configuration (python-can), and a supervised wrapper for the real-time loop.

Transports (``can.interface``): ``socketcan`` (``can0`` in production, ``vcan0`` for HIL
where the kernel has vcan), ``serial`` (python-can's serial framing over a tty, e.g. one end
of a socat pty pair — see :mod:`fincontroller.can.ptypair`) and ``virtual`` (in-process).

:class:`ManagedBus` is what the loop talks to. Its receive and send calls never block
(beyond a bounded partial-frame wait on ``serial``) and never raise: errors are counted,
a vanished bus (device gone, ``OSError``, hang-up, or ``max_consecutive_errors`` failed sends
in a row, or failed receives in a row: each direction counts its own streak) turns
``healthy`` False and closes the underlying bus, and :meth:`ManagedBus.reconnect` reopens it
with exponential backoff measured on the *caller's* clock — nothing here sleeps. A reopened
bus is *proven* once a frame has been sent on it (or, for an owner that only listens,
``proven_by="receive"``, received); one that goes down again before that
counts as a failed open (the backoff grows, the next attempt waits for it), so a device that
opens but cannot send is not reopened every tick. The runtime maps a bus that is not
``healthy`` or not yet ``proven`` to the ``bus`` fault.

Opening a python-can bus is a blocking call (up to tens of ms for serial), so a real-time
owner does not call :meth:`ManagedBus.reconnect`: :class:`Reconnector`
(:meth:`ManagedBus.reconnect_in_background`) opens the new bus on a worker thread
(:meth:`ManagedBus.reopen`, the slow half) and the owner swaps it in with
:meth:`ManagedBus.reconnect_nowait` (:meth:`ManagedBus.adopt`, the fast half), never blocking.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import can

from fincontroller.can.codec import Codec
from fincontroller.settings import ConfigError, bounded

INTERFACES = ("socketcan", "serial", "virtual")
_POLL_BAD = select.POLLERR | select.POLLHUP | select.POLLNVAL


@dataclass(frozen=True)
class BusConfig:
    """The ``can`` section of the daemon/HIL configuration."""

    interface: str = bounded("virtual", choices=INTERFACES, doc="python-can interface")
    channel: str = bounded("fin0", doc="can0 / vcan0, a tty path for serial, any name virtual")
    bitrate: int = bounded(
        1_000_000, min=10_000, max=1_000_000, doc="bit/s; socketcan: set on the link"
    )
    receive_own_messages: bool = bounded(False, doc="also receive frames this bus sent")
    filters: tuple[int, ...] | None = bounded(None, doc="accepted 11-bit IDs; None = all")
    serial_baudrate: int = bounded(921_600, min=9_600, max=12_000_000, doc="tty baud")
    serial_frame_timeout_s: float = bounded(
        0.002, min=0.0, max=0.1, doc="longest wait for the rest of a partly received frame"
    )
    serial_write_timeout_s: float = bounded(
        0.002, min=0.0, max=0.1, doc="longest wait when the tty buffer is full"
    )
    reconnect_initial_s: float = bounded(0.1, min=0.001, max=60.0, doc="first retry delay")
    reconnect_max_s: float = bounded(2.0, min=0.001, max=600.0, doc="retry delay cap")
    max_consecutive_errors: int = bounded(3, min=1, max=1000, doc="errors in a row => down")

    def __post_init__(self) -> None:
        for fid in self.filters or ():
            if not 0 <= fid <= 0x7FF:
                raise ConfigError(f"filters: 0x{fid:X} is not an 11-bit ID")


def filter_ids(
    cfg: BusConfig, receive: Iterable[str] | None = None, codec: Codec | None = None
) -> frozenset[int] | None:
    """IDs to accept: ``cfg.filters`` plus the DBC IDs of the ``receive`` messages; None = all."""
    ids: set[int] | None = None
    if cfg.filters is not None:
        ids = set(cfg.filters)
    if receive is not None:
        codec = codec or Codec()
        ids = (ids or set()) | set(codec.frame_ids(receive))
    return frozenset(ids) if ids is not None else None


def open_bus(
    cfg: BusConfig,
    receive: Iterable[str] | None = None,
    codec: Codec | None = None,
    *,
    install_filters: bool = True,
) -> can.BusABC:
    """A python-can bus for ``cfg``; may raise (``can.CanError``, ``OSError``, ...).

    ``receive`` (DBC message names) adds those IDs to ``cfg.filters``; with
    ``install_filters`` they become python-can ``can_filters`` (in the kernel for
    socketcan, in software in ``recv`` for the other interfaces).
    """
    ids = filter_ids(cfg, receive, codec) if install_filters else None
    can_filters = (
        [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]
        if ids is not None
        else None
    )
    kwargs: dict[str, Any] = {
        "interface": cfg.interface,
        "channel": cfg.channel,
        "can_filters": can_filters,
        "receive_own_messages": cfg.receive_own_messages,
    }
    if cfg.interface == "serial":
        kwargs.pop("receive_own_messages")
        kwargs["baudrate"] = cfg.serial_baudrate
        kwargs["timeout"] = cfg.serial_frame_timeout_s
    bus = can.Bus(**kwargs)
    if cfg.interface == "serial":
        ser = getattr(bus, "_ser", None)
        if ser is not None:  # never block forever on a full tty buffer
            ser.write_timeout = cfg.serial_write_timeout_s
            if isinstance(getattr(ser, "fd", None), int):
                ser.write = TtyWriter(ser.fd, cfg.serial_write_timeout_s)
    return bus


class TtyWriter:
    """``write`` for a serial bus's non-blocking tty: the time-out bounds only the wait for
    buffer space.

    pyserial's own ``Serial.write`` checks its write time-out after every ``os.write``, also
    after the last one: a frame written completely, by a thread that was preempted for longer
    than the time-out during the call, is reported as ``SerialTimeoutException`` ("not
    sent"), and three of those in a row take the bus down. Here a write that completes
    never times out; a full buffer is waited on for at most ``timeout_s``, then the rest of
    the frame is given up (``SerialTimeoutException``, as pyserial raises).
    """

    __slots__ = ("_error", "_timeout_error", "fd", "timeout_s")

    def __init__(self, fd: int, timeout_s: float) -> None:
        import serial  # pyserial, present with the serial interface

        self.fd = fd
        self.timeout_s = timeout_s
        self._error, self._timeout_error = serial.SerialException, serial.SerialTimeoutException

    def __call__(self, data: bytes | bytearray) -> int:
        view = memoryview(data)
        deadline = -1.0
        while view:
            try:
                written = os.write(self.fd, view)
                if written:
                    view = view[written:]
                    continue  # a write that made progress never waits
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                raise self._error(f"write failed: {exc}") from exc
            now = time.monotonic()
            if deadline < 0.0:
                deadline = now + self.timeout_s
            if now >= deadline:
                raise self._timeout_error("Write timeout")
            select.select((), (self.fd,), (), deadline - now)
        return len(data)


_TRANSIENT_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR})


def _is_vanish(exc: BaseException) -> bool:
    """An error that means the device or link is gone (as opposed to one bad or late frame).

    ``OSError`` anywhere in the cause chain counts (``serial.SerialException`` is one), except
    time-outs and a full transmit queue (``ENOBUFS``/``EAGAIN``), which are transient.
    """
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, (can.CanTimeoutError, TimeoutError)):
            return False
        if type(seen).__name__ == "SerialTimeoutException":
            return False
        if isinstance(seen, OSError):
            return seen.errno not in _TRANSIENT_ERRNOS
        seen = seen.__cause__ or seen.__context__
    return False


class ManagedBus:
    """Non-blocking, non-raising bus for the loop; see the module docstring."""

    def __init__(
        self,
        cfg: BusConfig,
        *,
        receive: Iterable[str] | None = None,
        codec: Codec | None = None,
        opener: Callable[[BusConfig], can.BusABC] | None = None,
        open_now: bool = True,
        proven_by: str = "send",
    ) -> None:
        """``proven_by``: what proves a reopened bus (and resets the backoff): ``"send"``,
        a frame sent (the loop's default); ``"receive"``, a frame received, for an owner
        that never sends (a logger: before, its backoff grew with every drop, to 2 s)."""
        if proven_by not in ("send", "receive"):
            raise ValueError(f"proven_by: 'send' or 'receive', got {proven_by!r}")
        self._proven_by_receive = proven_by == "receive"
        self.cfg = cfg
        self.ids = filter_ids(cfg, receive, codec)
        self._receive = tuple(receive) if receive is not None else None
        self._codec = codec
        self._opener = opener or self._default_open
        self.bus: can.BusABC | None = None
        self._poll: Any = None
        self.healthy = False
        self.error_count = 0  # every failed operation (open, send, receive)
        self.send_failures = 0  # send() calls that returned False (including while down)
        self.recv_errors = 0  # failed reads and error frames
        self.error_frames = 0  # error frames (bus errors the controller reported), of those
        self.open_failures = 0
        self.invalid_messages = 0  # send() refused by python-can as malformed
        self.reconnects = 0  # successful re-opens after the first open
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_filtered = 0
        self.last_error = ""
        self._send_errors_in_row = 0
        self._recv_errors_in_row = 0
        self._opened_once = False
        self.proven = False  # a frame was sent on the bus in use (the first open: assumed)
        self._unproven_drop = False  # the last bus went down before it was proven
        self._backoff_s = cfg.reconnect_initial_s
        self._next_attempt_s = float("-inf")
        self.reconnector: Reconnector | None = None
        if open_now:
            self._open()

    # -- life cycle
    def _default_open(self, cfg: BusConfig) -> can.BusABC:
        # python-can's software filter makes recv(timeout=0) return None for a filtered frame
        # even when more are queued, so outside the kernel (socketcan) this class filters.
        kernel = cfg.interface == "socketcan"
        return open_bus(cfg, self._receive, self._codec, install_filters=kernel)

    def _open(self) -> bool:
        bus = self._try_open()
        if bus is None:
            return False
        self.adopt(bus)
        return True

    def _try_open(self) -> can.BusABC | None:
        """Open a new underlying bus (blocking); None, counted, if that fails."""
        try:
            return self._opener(self.cfg)
        except Exception as exc:
            self.open_failures += 1
            self.error_count += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return None

    def adopt(self, bus: can.BusABC) -> None:
        """Put a newly opened ``bus`` in use (owner's thread; fast, no blocking call)."""
        self.bus = bus
        self._poll = None
        try:
            fd = bus.fileno()
        except Exception:
            fd = -1
        if isinstance(fd, int) and fd >= 0 and self.cfg.interface != "virtual":
            self._poll = select.poll()
            self._poll.register(fd, select.POLLIN | _POLL_BAD)
        if self._opened_once:
            self.reconnects += 1
        # The first open is trusted until it fails; a reopened bus proves itself by sending a
        # frame, and only then is the backoff reset (see the module docstring).
        self.proven = not self._opened_once
        self._opened_once = True
        self._send_errors_in_row = 0
        self._recv_errors_in_row = 0
        self._next_attempt_s = float("-inf")
        self.healthy = True

    def _drop(self) -> None:
        bus, self.bus, self._poll = self.bus, None, None
        if bus is not None and not self.proven:
            self._unproven_drop = True  # before healthy turns False: the worker reads both
        self.healthy = False
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # already broken: nothing more to do than note it
                self.last_error = f"shutdown: {type(exc).__name__}: {exc}"

    def _error(self, exc: BaseException, in_row: int = 1) -> None:
        """Count a failed operation; ``in_row``: failures in a row of that direction."""
        self.error_count += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        if _is_vanish(exc) or in_row >= self.cfg.max_consecutive_errors:
            self._drop()

    def reconnect(self, now_s: float) -> bool:
        """Try to reopen a down bus if its backoff has expired at ``now_s``; True if healthy.

        The delay between attempts doubles from ``reconnect_initial_s`` up to
        ``reconnect_max_s``. Opening is a blocking call (up to tens of ms): a real-time owner
        uses :meth:`reconnect_in_background` and :meth:`reconnect_nowait` instead.
        """
        if self.healthy:
            return True
        bus = self.reopen(now_s)
        if bus is None:
            return False
        self.adopt(bus)
        return True

    def reopen(self, now_s: float) -> can.BusABC | None:
        """The slow half of :meth:`reconnect`: a new, not yet adopted bus, or None.

        Opens only if the backoff has expired at ``now_s`` (else None at once); a failed
        open is counted and doubles the backoff. Called by :class:`Reconnector` on its
        worker thread while the bus is down; then the owner's calls touch nothing of this
        (``send`` counts ``send_failures`` only, ``drain`` reads nothing).
        """
        if self._unproven_drop:
            # the last bus went down before it sent a frame: that open counts as failed
            self._unproven_drop = False
            self._next_attempt_s = now_s + self._backoff_s
            self._backoff_s = min(2.0 * self._backoff_s, self.cfg.reconnect_max_s)
            return None
        if now_s < self._next_attempt_s:
            return None
        bus = self._try_open()
        if bus is None:
            self._next_attempt_s = now_s + self._backoff_s
            self._backoff_s = min(2.0 * self._backoff_s, self.cfg.reconnect_max_s)
        return bus

    def reconnect_in_background(
        self, *, clock: Callable[[], float] = time.monotonic, thread: bool = True
    ) -> Reconnector:
        """Reopen this bus off the owner's thread from now on (see :class:`Reconnector`).

        Call it from a non-real-time thread: the worker inherits its creator's scheduling
        policy and CPU affinity. ``thread=False`` (tests): no thread, call ``work()``.
        """
        if self.reconnector is None:
            self.reconnector = Reconnector(self, clock=clock, thread=thread)
        return self.reconnector

    def reconnect_nowait(self) -> bool:
        """Owner's thread, never blocks: adopt a bus the worker opened; True if healthy.

        Without :meth:`reconnect_in_background` nothing reopens the bus here.
        """
        r = self.reconnector
        return r.poll() if r is not None else self.healthy

    @property
    def next_attempt_s(self) -> float:
        """Caller-clock time before which :meth:`reconnect` will not try again."""
        return self._next_attempt_s

    def close(self) -> None:
        """Stop the reconnect worker, shut the bus down; ``reconnect`` can still reopen it."""
        r, self.reconnector = self.reconnector, None
        if r is not None:
            r.stop()
        self._drop()

    def __enter__(self) -> ManagedBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- receive
    def recv_nowait(self) -> can.Message | None:
        """The next accepted frame, or None (nothing pending, filtered, down, or an error)."""
        for _ in range(4):  # a few filtered/garbage frames may precede a wanted one
            msg, more = self._recv_one()
            if msg is not None or not more:
                return msg
        return None

    def _recv_one(self) -> tuple[can.Message | None, bool]:
        """(frame or None, whether more input may be pending)."""
        bus = self.bus
        if bus is None:
            return None, False
        try:
            if self._poll is not None:
                events = self._poll.poll(0)
                if not events:
                    return None, False
                ev = events[0][1]
                if ev & _POLL_BAD and not ev & select.POLLIN:
                    raise OSError("bus hung up (POLLHUP/POLLERR)")
            msg = bus.recv(timeout=0)
        except Exception as exc:
            self.recv_errors += 1
            self._recv_errors_in_row += 1
            self._error(exc, self._recv_errors_in_row)
            return None, False
        self._recv_errors_in_row = 0
        if msg is None:
            # serial: a resynchronisation byte was consumed; more may follow
            return None, self._poll is not None
        if msg.is_error_frame:
            self.recv_errors += 1
            self.error_frames += 1
            self.error_count += 1
            # SocketCAN puts the error class (CAN_ERR_BUSOFF, CAN_ERR_CRTL, …) in the ID
            self.last_error = f"error frame (class 0x{msg.arbitration_id:X})"
            return None, True
        if not self.proven and self._proven_by_receive:
            self.proven = True
            self._backoff_s = self.cfg.reconnect_initial_s
        if self.ids is not None and (msg.is_extended_id or msg.arbitration_id not in self.ids):
            # the IDs are 11-bit: a 29-bit frame with the same number is another frame (as
            # the kernel's filters with socketcan; before, it passed here, uncounted)
            self.frames_filtered += 1
            return None, True
        self.frames_received += 1
        return msg, True

    def drain(self, max_frames: int, into: list[can.Message] | None = None) -> list[can.Message]:
        """Up to ``max_frames`` pending accepted frames, oldest first, without blocking.

        With ``into`` given, that list is cleared, filled and returned (no new list per tick).
        At most ``4 * max_frames`` reads are made, so a flood of filtered frames is bounded.
        """
        out = into if into is not None else []
        out.clear()
        for _ in range(4 * max_frames):
            if len(out) >= max_frames:
                break
            msg, more = self._recv_one()
            if msg is not None:
                out.append(msg)
            elif not more:
                break
        return out

    # -- send
    def send(self, msg: can.Message) -> bool:
        """Queue ``msg`` for transmission; False (counted) if the bus is down or refused it."""
        bus = self.bus
        if bus is None:
            self.send_failures += 1
            return False
        try:
            bus.send(msg, timeout=0)
        except (ValueError, TypeError, struct.error) as exc:
            # the message, not the bus, is bad (e.g. serial: a timestamp beyond 32-bit ms):
            # counted, but not towards taking the bus down
            self.send_failures += 1
            self.invalid_messages += 1
            self.error_count += 1
            self.last_error = f"invalid message: {type(exc).__name__}: {exc}"
            return False
        except Exception as exc:
            self.send_failures += 1
            self._send_errors_in_row += 1
            self._error(exc, self._send_errors_in_row)
            return False
        self._send_errors_in_row = 0
        if not self.proven:
            self.proven = True
            self._backoff_s = self.cfg.reconnect_initial_s
        self.frames_sent += 1
        return True

    def stats(self) -> dict[str, Any]:
        """Counters for status/telemetry (off the hot path)."""
        return {
            "interface": self.cfg.interface,
            "channel": self.cfg.channel,
            "healthy": self.healthy,
            "proven": self.proven,
            "error_count": self.error_count,
            "send_failures": self.send_failures,
            "recv_errors": self.recv_errors,
            "error_frames": self.error_frames,
            "open_failures": self.open_failures,
            "invalid_messages": self.invalid_messages,
            "reconnects": self.reconnects,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "frames_filtered": self.frames_filtered,
            "last_error": self.last_error,
        }


def _shutdown_quietly(bus: can.BusABC) -> None:
    with contextlib.suppress(Exception):  # a bus nobody will use: nothing more to do
        bus.shutdown()


class Reconnector:
    """Reopens a down :class:`ManagedBus` on a worker thread; its owner swaps the bus in.

    Owner (the loop's tick), every tick while the bus is down: :meth:`poll` — never blocks;
    it adopts a bus the worker has opened, else wakes the worker. Worker: wakes, calls
    :meth:`ManagedBus.reopen` at ``clock()`` and sleeps until the backoff expires, until a
    bus is open (handed over through one attribute) or :meth:`stop`. ``thread=False`` starts
    no thread: a test calls :meth:`work` for the worker's part, deterministically.
    """

    def __init__(
        self, bus: ManagedBus, *, clock: Callable[[], float] = time.monotonic, thread: bool = True
    ) -> None:
        self.bus = bus
        self._clock = clock
        self._pending: can.BusABC | None = None  # opened by the worker, not yet adopted
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._stop_lock = threading.Lock()  # worker vs stop(); the owner's poll() takes none
        self.thread: threading.Thread | None = None
        if thread:
            self.thread = threading.Thread(target=self._run, name="can-reconnect", daemon=True)
            self.thread.start()

    def poll(self) -> bool:
        """Owner's thread, non-blocking: True if the bus is healthy after this call."""
        bus = self.bus
        if bus.healthy:
            return True
        new = self._pending
        if new is not None:
            bus.adopt(new)  # healthy before the slot is cleared: the worker opens no second
            self._pending = None
            return True
        if not self._wake.is_set():
            self._wake.set()
        return False

    def work(self, now_s: float | None = None) -> bool:
        """The worker's part once: an attempt if due; True if a bus awaits adoption."""
        if self._pending is None and not self.bus.healthy and not self._stopping.is_set():
            new = self.bus.reopen(self._clock() if now_s is None else now_s)
            with self._stop_lock:  # stop() takes the slot under the same lock
                if new is not None and self._stopping.is_set():
                    _shutdown_quietly(new)
                    new = None
                self._pending = new
        return self._pending is not None

    def _run(self) -> None:
        while not self._stopping.is_set():
            self._wake.wait()
            if self._stopping.is_set():
                break
            if self.work() or self.bus.healthy:
                self._wake.clear()  # until poll() finds the bus down again
                continue
            delay = self.bus.next_attempt_s - self._clock()
            self._stopping.wait(delay if delay > 0.001 else 0.001)

    def stop(self, timeout_s: float = 1.0) -> None:
        """End the worker (waits up to ``timeout_s`` for an open in progress)."""
        self._stopping.set()
        self._wake.set()
        if self.thread is not None:
            self.thread.join(timeout_s)
        with self._stop_lock:
            new, self._pending = self._pending, None
        if new is not None:
            _shutdown_quietly(new)
