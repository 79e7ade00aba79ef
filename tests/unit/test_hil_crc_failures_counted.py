"""The HIL tools check CRC and alive counter of what they read and count what they refuse:
the CCU tool a ControllerStatus (``status_e2e_errors``), the plant node a CcuCommand
(``ccu_e2e_errors``, not ``valve_e2e_errors``)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import can

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import Codec
from hil.ccu import Ccu
from hil.node import PlantNode, load_node_config


def _corrupted(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[-1] ^= 0x5A  # a payload byte changed in transit: the CRC no longer matches
    return can.Message(
        arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=msg.is_extended_id
    )


@contextlib.contextmanager
def _ccu_on_a_virtual_bus(channel: str) -> Iterator[tuple[Ccu, can.BusABC, Codec]]:
    """The CCU tool on a virtual bus, and a bus to send it frames from."""
    codec = Codec()
    bus = ManagedBus(BusConfig(interface="virtual", channel=channel), receive=("ControllerStatus",))
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        yield Ccu(bus, codec), tx, codec
    finally:
        bus.close()
        tx.shutdown()


def test_the_ccu_tool_counts_a_controller_status_with_a_bad_crc() -> None:
    with _ccu_on_a_virtual_bus("ccu-crc") as (ccu, tx, codec):
        enc = codec.encoder("ControllerStatus")
        tx.send(_corrupted(enc.pack(3, 1, 10.0, 10.0, 5.0, 0)))
        ccu.cycle()
        assert ccu.status_e2e_errors == 1 and ccu.status_log == []
        tx.send(enc.pack(3, 1, 10.0, 10.0, 5.0, 0))  # a good one is still taken
        ccu.cycle()
        assert ccu.status_e2e_errors == 1 and len(ccu.status_log) == 1


def test_a_controller_repeating_one_status_frame_is_not_believed() -> None:
    """The CCU tool checks ControllerStatus's alive counter and counts what fails. Before,
    only the CRC: a stuck controller repeating one status had all five repeats logged."""
    with _ccu_on_a_virtual_bus("ccu-status-repeat") as (ccu, tx, codec):
        frame = codec.encoder("ControllerStatus").pack(3, 1, 10.0, 10.0, 5.0, 0)
        for _ in range(5):
            tx.send(frame)  # the same alive counter every time
            ccu.cycle()
        assert len(ccu.status_log) == 1 and ccu.status_e2e_errors == 4


def test_the_plant_node_counts_a_ccu_command_with_a_bad_crc() -> None:
    node = PlantNode(load_node_config(None, ["can.channel=node-ccu-crc"]))
    tx = can.Bus(interface="virtual", channel="node-ccu-crc")
    try:
        enc = Codec().encoder("CcuCommand")
        tx.send(_corrupted(enc.pack(0, 0.0, 12.0, 0.0)))
        node.tick(1)
        assert node.counts["ccu_e2e_errors"] == 1 and node.counts["valve_e2e_errors"] == 0
        assert node.counts["ccu_commands"] == 0
    finally:
        node.bus.close()
        tx.shutdown()
