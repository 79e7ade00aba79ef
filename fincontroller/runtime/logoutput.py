"""The daemon's log output: one line per event on stdout, never raising.

A log line that cannot be written (the reader of a pipe gone, a journald stream closed,
stdout closed) must not take the daemon down: the loop would lose its log thread, SIGTERM
would end in a traceback (exit 1) and the main thread could die before the valve is made
neutral. So a failed write is counted and the stream is given up: its file descriptor is
pointed at ``/dev/null`` (the interpreter's own flush at exit then succeeds too) and every
later line is counted as lost (``log_dropped`` in the status).
"""

from __future__ import annotations

import contextlib
import os
from typing import TextIO


class LineWriter:
    """A structlog logger (every level method is :meth:`msg`) that counts what it loses."""

    def __init__(self, file: TextIO) -> None:
        self._file = file
        self.failures = 0  # lines lost: the failed one and every one after it
        self.broken = False
        self.last_error = ""

    def msg(self, message: str) -> None:
        if self.broken:
            self.failures += 1
            return
        try:
            print(message, file=self._file, flush=True)
        except (OSError, ValueError) as exc:  # ValueError: the file object was closed
            self.failures += 1
            self.broken = True
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._discard_output()

    log = debug = info = warn = warning = err = error = critical = exception = msg
    failure = fatal = msg

    def give_up(self, reason: str) -> None:
        """Write nothing more (every later line counted as lost): the output is blocked, and
        another thread is stuck writing to it (whose lock a new write would wait for)."""
        if not self.broken:
            self.broken = True
            self.last_error = reason

    def _discard_output(self) -> None:
        """Point the stream's descriptor at /dev/null: what is still buffered, and the
        interpreter's flush at exit, then go nowhere instead of failing again."""
        with contextlib.suppress(OSError, ValueError):
            fd = self._file.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)
