"""ManagedBus: a reopened bus that proves itself resets the reconnect backoff.

The backoff grows while reopened buses go down before they are proven (each such bus
counts as a failed open). Once one is proven — a frame sent on it, or received for an
owner with ``proven_by="receive"`` — the device is known to work again: if it vanishes
later, the next failed open waits ``reconnect_initial_s``, not the grown delay.
"""

from __future__ import annotations

import errno

import can
import pytest

from fincontroller.can.bus import BusConfig, ManagedBus

INITIAL_S = 0.125  # binary fractions: the caller's clock times below add up exactly
MAX_S = 1.0


class _Device:
    """What the opener reaches: ``present`` False, opens fail (ENODEV); ``broken`` True,
    each operation on an open bus fails (EIO: the device is gone)."""

    def __init__(self) -> None:
        self.present = True
        self.broken = False
        self.buses: list[_DeviceBus] = []

    def open(self, cfg: BusConfig) -> can.BusABC:
        if not self.present:
            raise OSError(errno.ENODEV, "No such device")
        self.buses.append(_DeviceBus(self))
        return self.buses[-1]


class _DeviceBus(can.BusABC):
    def __init__(self, device: _Device) -> None:
        super().__init__(channel="device")
        self.device = device
        self.incoming: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.device.broken:
            raise OSError(errno.EIO, "Input/output error")

    def _recv_internal(self, timeout: float | None):
        if self.device.broken:
            raise OSError(errno.EIO, "Input/output error")
        if self.incoming:
            return self.incoming.pop(0), False
        return None, False


def _frame() -> can.Message:
    return can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False)


def _use(bus: ManagedBus, device: _Device, listener: bool) -> bool:
    """One use of the bus by its owner (a send, or for a listener a drain of what the
    device delivered); True if a frame went through."""
    if listener:
        if bus.bus is not None and not device.broken:
            device.buses[-1].incoming.append(_frame())
        return len(bus.drain(5)) == 1
    return bus.send(_frame())


def _grow_then_prove(bus: ManagedBus, device: _Device, listener: bool) -> None:
    """Two reopened buses go down unproven (backoff 1×, 2×, then 4× INITIAL_S), the third
    works and is proven."""
    t1 = INITIAL_S  # the first unproven drop waits INITIAL_S
    t2 = t1 + 2 * INITIAL_S  # the second twice that
    device.broken = True
    assert not _use(bus, device, listener) and not bus.healthy  # a proven bus vanishes
    assert bus.reconnect(0.0) and not bus.proven  # a proven bus's drop: reopened at once
    assert not _use(bus, device, listener) and not bus.healthy  # down before proof
    assert not bus.reconnect(0.0) and bus.next_attempt_s == t1
    assert bus.reconnect(t1) and not _use(bus, device, listener)
    assert not bus.reconnect(t1) and bus.next_attempt_s == t2
    device.broken = False  # the device works again
    assert bus.reconnect(t2) and not bus.proven
    assert _use(bus, device, listener) and bus.proven


@pytest.mark.parametrize("proven_by", ["send", "receive"])
def test_a_proven_reopen_resets_the_backoff_to_its_initial_delay(proven_by: str) -> None:
    """After the proof the device vanishes for good: the first failed reopen waits
    reconnect_initial_s, and the delays double from there, instead of going on from the
    4 × reconnect_initial_s the unproven reopens had grown the backoff to."""
    device = _Device()
    cfg = BusConfig(reconnect_initial_s=INITIAL_S, reconnect_max_s=MAX_S)
    listener = proven_by == "receive"
    bus = ManagedBus(cfg, opener=device.open, proven_by=proven_by)
    assert bus.healthy and bus.proven  # the first open is trusted
    _grow_then_prove(bus, device, listener)
    device.present, device.broken = False, True
    assert not _use(bus, device, listener) and not bus.healthy  # the proven bus vanishes
    assert not bus.reconnect(10.0)  # tried at once (a proven bus), the open fails
    assert bus.open_failures == 1
    assert bus.next_attempt_s == 10.0 + INITIAL_S
    assert not bus.reconnect(10.0 + INITIAL_S)
    assert bus.next_attempt_s == 10.0 + 3 * INITIAL_S
