"""Fault injection for the HIL plant node: what can go wrong on a real rig, on demand.

A fault is ``name[=value][@start_s[+duration_s]]`` (times from the node's start; without
``@`` it is active from the start, without ``+`` until the end), e.g. ``fin_dropout@2+1``,
``swash_noise=0.5``, ``flood=5000@1``, ``charge=0.5@3``.

| name | value | effect |
|---|---|---|
| ``fin_dropout`` / ``swash_dropout`` | — | the sensor frame is not sent |
| ``fin_frozen`` / ``swash_frozen`` | — | the sensor repeats its last frame (value and counter) |
| ``fin_noise`` / ``swash_noise`` | σ [deg] | extra Gaussian noise on the reading |
| ``fin_bad_crc`` / ``swash_bad_crc`` | — | the CRC byte is corrupted |
| ``fin_counter_jump`` / ``swash_counter_jump`` | step (default 5) | counter advances by step |
| ``fin_delay`` / ``swash_delay`` | ms | extra transport delay of the reading |
| ``flood`` | frames/s | unrelated frames (ID 0x555, not in the DBC) |
| ``garbage`` | frames/s | random IDs, lengths and payloads (seeded), never a loop input ID |
| ``relief`` | MPa | relief valve cracks at this pressure (physical) |
| ``charge`` | MPa | charge (replenishing) pressure (physical, and reported) |
| ``pressure_offset`` | MPa | HPU line pressure sensors read high by this much |
| ``oil_temperature`` | °C | reported oil temperature |
| ``oil_level`` | % | reported oil level |
| ``pause`` | — | the plant node freezes: no physics, no frames |
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

from fincontroller.settings import ConfigError, bounded

FAULT_NAMES = (
    "fin_dropout",
    "swash_dropout",
    "fin_frozen",
    "swash_frozen",
    "fin_noise",
    "swash_noise",
    "fin_bad_crc",
    "swash_bad_crc",
    "fin_counter_jump",
    "swash_counter_jump",
    "fin_delay",
    "swash_delay",
    "flood",
    "garbage",
    "relief",
    "charge",
    "pressure_offset",
    "oil_temperature",
    "oil_level",
    "pause",
)
#: the values each fault takes (its unit as in the table above); beyond, the fault is refused
#: (before: ``fin_delay=-5`` crashed the running node with an IndexError). The HPU faults
#: take the ranges of the signals they fake, from the DBC (:func:`value_range`).
VALUE_RANGES: dict[str, tuple[float, float]] = {
    "fin_noise": (0.0, 45.0),
    "swash_noise": (0.0, 45.0),
    "fin_counter_jump": (0.0, 15.0),  # 0: the default step, 5
    "swash_counter_jump": (0.0, 15.0),
    "fin_delay": (0.0, 10_000.0),
    "swash_delay": (0.0, 10_000.0),
    "flood": (0.0, 100_000.0),
    "garbage": (0.0, 100_000.0),
}
#: HPU fault → the HpuStatus signal whose DBC range bounds its value
HPU_SIGNALS = {
    "relief": "LinePressureA",
    "pressure_offset": "LinePressureA",  # an offset either way, up to the full range
    "charge": "ChargePressure",
    "oil_temperature": "OilTemperature",
    "oil_level": "OilLevel",
}
#: the faults that need ``=VALUE`` (a counter jump has a default step)
NEEDS_VALUE = (set(VALUE_RANGES) | set(HPU_SIGNALS)) - {"fin_counter_jump", "swash_counter_jump"}
_NUMBER = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"  # no sign: a '+' ends the start time
_SPEC = re.compile(
    r"^(?P<name>[a-z_]+)(?:=(?P<value>[-+0-9.eE]+))?"
    rf"(?:@(?P<at>{_NUMBER})(?:\+(?P<dur>{_NUMBER}))?)?$"
)


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault (the ``faults`` list of the plant node configuration)."""

    name: str = bounded(choices=FAULT_NAMES)
    value: float = 0.0
    at_s: float = bounded(0.0, min=0.0)
    duration_s: float | None = bounded(None, min=0.0)

    def active(self, t_s: float) -> bool:
        if t_s < self.at_s:
            return False
        return self.duration_s is None or t_s < self.at_s + self.duration_s


def parse_fault(text: str) -> FaultSpec:
    """``name[=value][@start[+duration]]`` → FaultSpec, or a ConfigError naming the problem."""
    m = _SPEC.match(text.strip())
    if not m:
        raise ConfigError(f"--fault {text!r}: expected name[=value][@start_s[+duration_s]]")
    name = m["name"]
    if name not in FAULT_NAMES:
        raise ConfigError(
            f"--fault {text!r}: unknown fault {name!r} (known: {', '.join(FAULT_NAMES)})"
        )
    if name in NEEDS_VALUE and m["value"] is None:
        raise ConfigError(f"--fault {text!r}: {name} needs a value ({name}=VALUE)")
    try:
        value = float(m["value"]) if m["value"] is not None else 0.0
        at = float(m["at"]) if m["at"] is not None else 0.0
        dur = float(m["dur"]) if m["dur"] is not None else None
    except ValueError as exc:
        raise ConfigError(f"--fault {text!r}: {exc}") from exc
    if not (math.isfinite(at) and at >= 0 and (dur is None or 0 <= dur < math.inf)):
        raise ConfigError(f"--fault {text!r}: times must be finite and ≥ 0")
    spec = FaultSpec(name=name, value=value, at_s=at, duration_s=dur)
    check_fault(spec, f"--fault {text!r}")
    return spec


@functools.cache
def value_range(name: str) -> tuple[float, float]:
    """The values fault ``name`` takes; (0, 0) for one that takes none."""
    signal = HPU_SIGNALS.get(name)
    if signal is None:
        return VALUE_RANGES.get(name, (0.0, 0.0))
    from fincontroller.can.codec import Codec

    sig = next(x for x in Codec().layout("HpuStatus").signals if x.name == signal)
    return (-sig.maximum, sig.maximum) if name == "pressure_offset" else (sig.minimum, sig.maximum)


def check_fault(spec: FaultSpec, where: str) -> None:
    """``ConfigError`` unless the fault's value lies in :func:`value_range` (finite)."""
    lo, hi = value_range(spec.name)
    if not (math.isfinite(spec.value) and lo <= spec.value <= hi):
        if lo == hi:
            raise ConfigError(f"{where}: {spec.name} takes no value")
        raise ConfigError(f"{where}: {spec.name} value {spec.value:g} is outside [{lo:g}, {hi:g}]")
    if spec.name.endswith("_counter_jump") and not (spec.value == 0 or spec.value >= 3):
        # 1 is the counter's normal advance, 2 a lost frame the receiver accepts
        # (CounterMonitor max_delta 2): no fault at all (both accepted before)
        raise ConfigError(f"{where}: {spec.name} step {spec.value:g} is no jump (3..15; 0: 5)")


class ActiveFaults:
    """The faults in force at the current time, looked up cheaply once per tick."""

    def __init__(self, specs: tuple[FaultSpec, ...] | list[FaultSpec]) -> None:
        self.specs = tuple(specs)
        self.now: dict[str, float] = {}

    def update(self, t_s: float) -> dict[str, float]:
        if self.specs:
            self.now = {f.name: f.value for f in self.specs if f.active(t_s)}
        return self.now
