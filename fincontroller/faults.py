"""Fault names shared by the runtime (supervision) and the CAN codec (fault bitmask).

The order of :data:`FAULT_BITS` *is* the wire format of ``ControllerStatus.ActiveFaults``:
bit ``i`` (value ``1 << i``) is ``FAULT_BITS[i]``. Append new names only at the end, and only
while the DBC signal still has room (16 bits, all used today); never reorder.

Bits 0..14 are the 15 faults of the issue; bit 15, ``internal``, is an exception in the
controller's own code (the tick went to the safe state and FAULT latched).
"""

from __future__ import annotations

from collections.abc import Iterable

FAULT_BITS: tuple[str, ...] = (
    "fin_sensor_timeout",
    "swash_sensor_timeout",
    "fin_sensor_e2e",
    "swash_sensor_e2e",
    "fin_out_of_range",
    "follow_up",
    "over_travel",
    "hpu_overpressure",
    "charge_pressure_low",
    "oil_temperature_high",
    "oil_level_low",
    "solver",
    "overrun",
    "non_finite",
    "bus",
    "internal",
)

#: name -> bit value (``1 << index``)
FAULT_MASK: dict[str, int] = {name: 1 << i for i, name in enumerate(FAULT_BITS)}

#: every defined bit set
ALL_FAULTS_MASK: int = (1 << len(FAULT_BITS)) - 1


def faults_to_mask(names: Iterable[str]) -> int:
    """Bitmask of the given fault names; an unknown name is a ``KeyError`` (a programming bug)."""
    mask = 0
    for name in names:
        mask |= FAULT_MASK[name]
    return mask


def mask_to_faults(mask: int) -> tuple[str, ...]:
    """Fault names set in ``mask``, in bit order; bits beyond the defined ones are ignored."""
    return tuple(name for i, name in enumerate(FAULT_BITS) if mask >> i & 1)
