"""What the loop's steady-state ticks allocate (tracemalloc over lock-step ticks, FakeClock).

The figures come from :func:`fincontroller.bench.loop.measure_allocations` (also printed by
``fincontroller bench loop --alloc``); docs/benchmarks.md explains them. Byte counts are
CPython's: measured on 3.11.
"""

from __future__ import annotations

import pytest

from fincontroller.bench.loop import measure_allocations

TICKS = 1000


@pytest.fixture(scope="module")
def own() -> dict:
    return measure_allocations(TICKS, "pid1", deferred=True)


def test_measured_in_the_steady_state(own: dict) -> None:
    assert own["mode"] == "ZERO_SPEED" and own["faults"] == [] and own["ticks"] == TICKS


def test_no_tick_keeps_an_allocation(own: dict) -> None:
    """What survives is the newest state (ns times, samples, frames in flight): ~35 blocks
    whatever the number of ticks (36 after 2000, 32 after 4000); a tick that kept one block
    would add TICKS."""
    assert own["blocks_grown"] <= 64
    assert measure_allocations(TICKS, "pid1")["blocks_grown"] <= 64  # python-can's too


def test_the_ticks_own_temporaries_are_a_few_small_objects(own: dict) -> None:
    """The loop's own code (bus I/O done outside the traced tick): in an ordinary tick at
    most ~330 B of temporaries are alive at once (floats, ns ints, iterators, the payload's
    bytes), measured 328 B. Before: 612 B, with a dict per decoded frame, two memoryviews per
    CRC and a new can.Message (and bytearray) per frame sent."""
    assert own["peak_bytes"]["p50"] <= 400


def test_deferred_bus_sends_what_was_sent_even_if_the_frame_is_refilled() -> None:
    """The loop re-fills one can.Message per output; sent twice in a tick (shutdown's repeated
    neutral) the deferred bus must still flush both contents, not the last one twice."""
    import can

    from fincontroller.bench.loop import DeferredBus

    class Sink:
        def __init__(self) -> None:
            self.sent: list[tuple[int, bytes]] = []

        def send(self, msg: can.Message) -> bool:
            self.sent.append((msg.arbitration_id, bytes(msg.data)))
            return True

    sink = Sink()
    bus = DeferredBus(sink)
    frame = can.Message(arbitration_id=0x20, data=bytearray(b"\x01\x02\x03\x04\x05"))
    bus.send(frame)
    frame.data[:] = b"\x09\x09\x09\x09\x09"
    bus.send(frame)
    bus.flush()
    assert sink.sent == [(0x20, b"\x01\x02\x03\x04\x05"), (0x20, b"\x09\x09\x09\x09\x09")]
