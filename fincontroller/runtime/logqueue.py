"""Log events handed from the real-time thread to a non-real-time logging thread.

The loop never formats or writes a log line: it appends ``(event, fields)`` to a bounded
deque (an O(1), lock-free-under-the-GIL append; only rare events — mode changes, faults,
refusals — are queued, never one per tick). A daemon thread drains the deque and hands the
events to structlog. When the deque is full the oldest event is dropped and counted.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

Sink = Callable[[str, dict[str, Any]], None]


class LogQueue:
    """Bounded event queue: ``put`` from the loop, ``drain``/``start`` on the other side."""

    def __init__(self, maxlen: int = 4096, output: Any = None) -> None:
        """``output``: the writer the sink ends in (with a ``failures`` count), if any."""
        self.output = output
        self._q: collections.deque[tuple[str, dict[str, Any], float]] = collections.deque(
            maxlen=maxlen
        )
        self.maxlen = maxlen
        self.put_count = 0
        self.taken = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def put(self, event: str, fields: dict[str, Any]) -> None:
        """Queue an event; its wall-clock time is taken now (the line is written later)."""
        self.put_count += 1
        self._q.append((event, fields, time.time()))

    @property
    def dropped(self) -> int:
        """Events lost because the queue was full when they were put, plus log lines the
        output could not write (:class:`~fincontroller.runtime.logoutput.LineWriter`)."""
        lost = self.put_count - self.taken - len(self._q)
        return lost + (self.output.failures if self.output is not None else 0)

    def drain(self, sink: Sink, *, stamp: bool = False) -> int:
        """Pass every queued event to ``sink``; returns how many.

        With ``stamp`` the fields get ``event_time`` (ISO 8601 UTC of the moment of ``put``),
        since the logger's own timestamp is the time of writing.
        """
        n = 0
        while True:
            try:
                event, fields, t = self._q.popleft()
            except IndexError:
                return n
            self.taken += 1
            n += 1
            if stamp:
                fields = {**fields, "event_time": _iso(t)}
            sink(event, fields)

    def start(self, sink: Sink, period_s: float = 0.05) -> None:
        """Drain into ``sink`` (stamped) every ``period_s`` on a thread until :meth:`stop`."""

        def run() -> None:
            while not self._stop.wait(period_s):
                self.drain(sink, stamp=True)
            self.drain(sink, stamp=True)

        self._thread = threading.Thread(target=run, name="fin-log", daemon=True)
        self._thread.start()

    def stop(self, sink: Sink | None = None, timeout_s: float = 1.0) -> bool:
        """Stop the thread after a final drain (into ``sink`` if no thread was started).

        False when the thread did not end within ``timeout_s``: its sink is blocked (a
        write to a stdout nobody reads, e.g. a stalled journald stream), and the caller
        must not write to that output itself."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            ended = not self._thread.is_alive()
            self._thread = None
            return ended
        if sink is not None:
            self.drain(sink)
        return True


def _iso(t: float) -> str:
    frac = f"{t % 1:.6f}"[1:]
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + frac + "Z"
