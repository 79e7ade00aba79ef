"""Small pieces shared by the command-line tools: argparse value types and SIGTERM handling."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import signal
import sys

#: what the number types take: ASCII digits, a sign, a point and an exponent, nothing
#: around them (Python's own int() and float() also take "1_0", " 3 " and other
#: scripts' digits, e.g. "٣")
_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?(inf|infinity|nan)",
                    re.IGNORECASE)  # fmt: skip


def _int(text: str) -> int:
    if not _INT.fullmatch(text):
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    return int(text)


def _float(text: str) -> float:
    if not _FLOAT.fullmatch(text):
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    return float(text)


def positive_int(text: str) -> int:
    """An integer of at least 1 (a count of steps)."""
    n = _int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def non_negative_int(text: str) -> int:
    """An integer of at least 0 (0 often meaning: no limit)."""
    n = _int(text)
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {n}")
    return n


def finite_float(text: str) -> float:
    """A finite number (no nan, inf or overflow to inf)."""
    value = _float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


#: the longest duration a command takes (a day): beyond, the clocks' arithmetic overflows
#: (``finctl watch --interval 1e10`` crashed in ``time.sleep``) and no run is meant
MAX_SECONDS = 86_400.0


def positive_seconds(text: str) -> float:
    """A finite, positive duration in seconds, at most :data:`MAX_SECONDS`."""
    value = _float(text)
    if not (math.isfinite(value) and 0.0 < value <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(
            f"must be a positive number of seconds up to {MAX_SECONDS:g} (a day), got {text}"
        )
    return value


def fifo_priority(text: str) -> int:
    """A SCHED_FIFO priority, 1–99."""
    value = _int(text)
    if not 1 <= value <= 99:
        raise argparse.ArgumentTypeError(f"a SCHED_FIFO priority is 1..99, got {value}")
    return value


#: the exit status of a command whose output could not be written (as finctl's)
EXIT_OUTPUT_CLOSED = 3


def output_closed() -> int:
    """stdout's reader has gone (``… | head``): point stdout at /dev/null, so that the
    interpreter's own flush at exit does not fail again with a traceback, and return
    :data:`EXIT_OUTPUT_CLOSED` to exit with, quietly."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    return EXIT_OUTPUT_CLOSED


def exit_on_sigterm() -> None:
    """Make SIGTERM raise SystemExit(143), so that ``with`` blocks and ``finally`` clean up
    (Python's default SIGTERM ends the process without them)."""
    signal.signal(signal.SIGTERM, _raise_exit)


def _raise_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)
