"""CAN bus from configuration (python-can), and a supervised wrapper for the real-time loop.

Transports (``can.interface``): ``socketcan`` (``can0`` in production, ``vcan0`` for HIL
where the kernel has vcan), ``serial`` (python-can's serial framing over a tty, e.g. one end
of a socat pty pair — see :mod:`fincontroller.can.ptypair`) and ``virtual`` (in-process).

:class:`ManagedBus` is what the loop talks to. Its receive and send calls never block
(beyond a bounded partial-frame wait on ``serial``) and never raise: errors are counted,
a vanished bus (device gone, ``OSError``, hang-up, or ``max_consecutive_errors`` failures in
a row) turns ``healthy`` False and closes the underlying bus, and :meth:`ManagedBus.reconnect`
reopens it with exponential backoff measured on the *caller's* clock — nothing here sleeps.
The runtime maps ``healthy == False`` to the ``bus`` fault.
"""

from __future__ import annotations

import errno
import select
import struct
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
    return bus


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
    ) -> None:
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
        self.recv_errors = 0
        self.open_failures = 0
        self.invalid_messages = 0  # send() refused by python-can as malformed
        self.reconnects = 0  # successful re-opens after the first open
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_filtered = 0
        self.last_error = ""
        self._consecutive = 0
        self._opened_once = False
        self._backoff_s = cfg.reconnect_initial_s
        self._next_attempt_s = float("-inf")
        if open_now:
            self._open()

    # -- life cycle
    def _default_open(self, cfg: BusConfig) -> can.BusABC:
        # python-can's software filter makes recv(timeout=0) return None for a filtered frame
        # even when more are queued, so outside the kernel (socketcan) this class filters.
        kernel = cfg.interface == "socketcan"
        return open_bus(cfg, self._receive, self._codec, install_filters=kernel)

    def _open(self) -> bool:
        try:
            bus = self._opener(self.cfg)
        except Exception as exc:
            self.open_failures += 1
            self._error(exc, vanished=True)
            return False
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
        self._opened_once = True
        self.healthy = True
        self._consecutive = 0
        self._backoff_s = self.cfg.reconnect_initial_s
        return True

    def _drop(self) -> None:
        bus, self.bus, self._poll = self.bus, None, None
        self.healthy = False
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # already broken: nothing more to do than note it
                self.last_error = f"shutdown: {type(exc).__name__}: {exc}"

    def _error(self, exc: BaseException, *, vanished: bool = False) -> None:
        self.error_count += 1
        self._consecutive += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        if vanished or _is_vanish(exc) or self._consecutive >= self.cfg.max_consecutive_errors:
            self._drop()

    def reconnect(self, now_s: float) -> bool:
        """Try to reopen a down bus if its backoff has expired at ``now_s``; True if healthy.

        The delay between attempts doubles from ``reconnect_initial_s`` up to
        ``reconnect_max_s``. Opening is a (short) blocking system call: call this from the
        loop's slow path, not on every tick.
        """
        if self.healthy:
            return True
        if now_s < self._next_attempt_s:
            return False
        if self._open():
            self._next_attempt_s = float("-inf")
            return True
        self._next_attempt_s = now_s + self._backoff_s
        self._backoff_s = min(2.0 * self._backoff_s, self.cfg.reconnect_max_s)
        return False

    @property
    def next_attempt_s(self) -> float:
        """Caller-clock time before which :meth:`reconnect` will not try again."""
        return self._next_attempt_s

    def close(self) -> None:
        """Shut the bus down; the object stays usable (``reconnect`` reopens it)."""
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
            self._error(exc)
            return None, False
        self._consecutive = 0
        if msg is None:
            # serial: a resynchronisation byte was consumed; more may follow
            return None, self._poll is not None
        if msg.is_error_frame:
            self.recv_errors += 1
            self.error_count += 1
            return None, True
        if self.ids is not None and msg.arbitration_id not in self.ids:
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
            self._error(exc)
            return False
        self._consecutive = 0
        self.frames_sent += 1
        return True

    def stats(self) -> dict[str, Any]:
        """Counters for status/telemetry (off the hot path)."""
        return {
            "interface": self.cfg.interface,
            "channel": self.cfg.channel,
            "healthy": self.healthy,
            "error_count": self.error_count,
            "send_failures": self.send_failures,
            "recv_errors": self.recv_errors,
            "open_failures": self.open_failures,
            "invalid_messages": self.invalid_messages,
            "reconnects": self.reconnects,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "frames_filtered": self.frames_filtered,
            "last_error": self.last_error,
        }
