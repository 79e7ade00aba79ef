"""systemd notification protocol (sd_notify) over the ``NOTIFY_SOCKET`` datagram socket.

Implemented here in a few lines instead of a dependency: a message is ``KEY=VALUE`` lines
sent as one datagram to the path in ``NOTIFY_SOCKET`` (a leading ``@`` means the Linux
abstract namespace). Without ``NOTIFY_SOCKET`` (not started by systemd) every call is a
no-op. Sending never raises: a failure is counted and the last error kept.

Sending never blocks either: a manager that stops reading lets its queue fill
(``/proc/sys/net/unix/max_dgram_qlen``, 10 by default), and a blocking ``sendto`` then
waits for good, holding up the thread that must act on SIGTERM. With ``MSG_DONTWAIT`` the
message is dropped (``EAGAIN``) and counted instead; the next watchdog tries again.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """``READY=1``, ``STATUS=…``, ``WATCHDOG=1``, ``STOPPING=1`` to the service manager."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET", "")
        if addr.startswith("@"):
            addr = "\0" + addr[1:]
        self.address = addr or None
        self.failures = 0
        self.sent = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        if self.address is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            except OSError as exc:
                self.failures += 1
                self.last_error = str(exc)
        self.watchdog_usec = watchdog_usec(env)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1 (a quarter of the manager's timeout: one check that
        finds the loop unhealthy, or a late one, still leaves two more before the timeout;
        at half of it a single skipped ping got the service killed), or None if not asked."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 4e6

    def notify(self, message: str) -> bool:
        if self._sock is None or self.address is None:
            return False
        try:
            data = message.encode("utf-8", "replace")
            self._sock.sendto(data, socket.MSG_DONTWAIT, self.address)
        except OSError as exc:
            self.failures += 1
            self.last_error = str(exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1\n" + (f"STATUS={status}\n" if status else ""))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}\n")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1\n")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1\n" + (f"STATUS={_one_line(status)}\n" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def watchdog_usec(env: Mapping[str, str]) -> int | None:
    """The service manager's watchdog timeout for this process [µs], or None if not asked."""
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None  # meant for another process
    try:
        usec = int(raw)
    except ValueError:
        return None
    return usec if usec > 0 else None
