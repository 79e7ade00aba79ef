"""The plant node (hil/node.py) as the valve driver: its watchdog and frame cadence."""

from __future__ import annotations

import itertools

import can

from fincontroller.can.codec import Codec
from hil.node import PlantNode, load_node_config

_channels = itertools.count()


def _node(*overrides: str) -> tuple[PlantNode, can.BusABC]:
    channel = f"node-test-{next(_channels)}"
    node = PlantNode(load_node_config(None, [f"can.channel={channel}", *overrides]))
    return node, can.Bus(interface="virtual", channel=channel)


def test_a_repeated_valve_command_does_not_feed_the_watchdog() -> None:
    """Before: a stuck sender repeating one ValveCommand (same alive counter) kept the
    watchdog fed for ever: 5 mA stayed on and drove the fin to the 45° stop in 1 s."""
    node, tx = _node()  # node.valve_timeout_s: 0.02 s
    try:
        enc = Codec().encoder("ValveCommand")
        frozen = enc.pack(1.0, 5.0)  # enable, 5 mA; its counter never advances after this
        for _ in range(200):
            tx.send(frozen)
            node.tick(1)
        assert not node.valve_enabled and node.valve_a == 0.0
        assert node.counts["valve_timeouts"] == 1 and node.counts["valve_e2e_errors"] >= 150
        # a live sender again (advancing counters): accepted once the counter re-synchronised
        for _ in range(5):
            tx.send(enc.pack(1.0, 2.0))
            node.tick(1)
        assert node.valve_enabled and node.valve_a == 0.002
    finally:
        node.bus.close()
        tx.shutdown()


def test_periodic_frames_keep_their_cycle_through_catch_up_ticks() -> None:
    """Before: HpuStatus (10 ms) and PlantHeartbeat (100 ms) went out when ``ticks % 10 == 0``;
    a tick of 2 ms (catch-up after jitter) stepped over such multiples, and a third of the
    HpuStatus frames were never sent (66 of ~100 in 1 s of 1, 2, 1, 2 … ms ticks)."""
    node, rx = _node()
    codec = Codec()
    try:
        for i in range(666):  # 999 ms in ticks of 1, 2, 1, 2 … ms
            node.tick(1 + i % 2)
        names = []
        while (msg := rx.recv(timeout=0)) is not None:
            names.append(codec.name_of(msg.arbitration_id))
        assert names.count("HpuStatus") == 99  # one per 10 ms boundary crossed
        assert names.count("PlantHeartbeat") == 9
    finally:
        node.bus.close()
        rx.shutdown()


def test_sends_the_bus_refuses_are_failures_not_frames_sent_and_no_trace_is_kept() -> None:
    """Before: every send() call counted in frames_sent, whatever it returned (a dead bus
    showed thousands of frames sent), and the ground-truth trace grew by a row a tick
    also without ``node.trace``."""
    node, rx = _node()
    try:
        node.tick(20)
        sent = node.counts["frames_sent"]
        assert sent > 0 and node.counts["send_failures"] == 0
        node.bus.send = lambda msg: False  # type: ignore[method-assign]
        node.tick(20)
        assert node.counts["frames_sent"] == sent and node.counts["send_failures"] > 0
        assert node._trace == []  # node.trace is not set
    finally:
        node.bus.close()
        rx.shutdown()


def test_a_counter_jump_of_one_is_refused() -> None:
    import pytest

    from fincontroller.settings import ConfigError
    from hil.faults import parse_fault

    for step in (1, 2):  # the normal advance; one lost frame, which the receiver accepts
        with pytest.raises(ConfigError, match=f"fin_counter_jump step {step} is no jump"):
            parse_fault(f"fin_counter_jump={step}")
    assert parse_fault("fin_counter_jump=3").value == 3 and parse_fault("swash_counter_jump")


def test_a_repeated_ccu_command_is_counted_not_taken() -> None:
    """The node checks CcuCommand's alive counter as it does ValveCommand's. Before, the CRC
    only: a CCU repeating one frame (its ship speed among it) had every repeat taken."""
    node, tx = _node("node.speed_from_ccu=true")
    try:
        enc = Codec().encoder("CcuCommand")
        frozen = enc.pack(0, 0.0, 12.0, 0.0)  # no request, 0°, 12 kn, no reset
        for _ in range(5):
            tx.send(frozen)
            node.tick(1)
        assert node.counts["ccu_commands"] == 1 and node.counts["ccu_e2e_errors"] == 4
        assert abs(node.speed_kn - 12.0) < 1e-9  # the first one was taken
    finally:
        node.bus.close()
        tx.shutdown()


def test_a_live_node_reopens_a_lost_bus_off_its_tick() -> None:
    """With the reconnect worker of ``run()`` the tick never opens the bus itself (a serial
    pty's open blocks for tens of ms); it only adopts what the worker opened. Before, the
    tick called the blocking reconnect."""
    node, tx = _node()
    try:
        rec = node.bus.reconnect_in_background(thread=False)  # the worker's part run by hand
        node.bus._drop()  # the bus is lost
        assert not node.bus.healthy

        def blocking(_now: float) -> bool:
            raise AssertionError("the tick opened the bus itself")

        node.bus.reconnect = blocking  # type: ignore[method-assign]
        node.tick(1)  # wakes the worker, adopts nothing yet
        assert not node.bus.healthy
        rec.work()  # the worker opens the bus
        node.tick(1)  # the tick adopts it
        assert node.bus.healthy
    finally:
        node.bus.close()
        tx.shutdown()
