"""Operating modes and control authority (design.md §5) as a pure state machine.

No clock, no I/O: the loop passes in the facts a decision needs (:class:`Conditions`) and
applies the answer at a tick boundary. Every refused request is answered with a reason.

Who may do what (documented for operators in docs/operator.md):

* authority is the operator's to give: ``finctl authority local|remote`` is accepted from the
  operator at any time, except that handing authority back to REMOTE while the fin is in
  LOCAL mode is refused (leave LOCAL mode first). The CCU cannot change authority.
* under REMOTE authority the CCU chooses STANDBY / PARK / CONVENTIONAL / ZERO_SPEED and may
  reset a latched fault; the operator may still command STANDBY (stop) and reset.
* under LOCAL authority the operator chooses any mode (LOCAL included) and the setpoint;
  CCU mode and reset requests are ignored, counted and answered as refused.
* LOCAL mode needs LOCAL authority; CONVENTIONAL and ZERO_SPEED need a fresh CCU command;
  ZERO_SPEED needs the ship speed at or below the zero-speed threshold.
* FAULT is entered only by a trip (``trip``) and left only by ``reset``, which is refused
  while any trip cause is still present; reset leads to STANDBY.
* INIT is left only by the system: to STANDBY when every sensor is valid, to FAULT when a
  sensor is still missing after the start-up grace period.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Mode(enum.IntEnum):
    """Operating modes; the integer values are the CAN encoding of the mode signals."""

    INIT = 0
    STANDBY = 1
    PARK = 2
    CONVENTIONAL = 3
    ZERO_SPEED = 4
    LOCAL = 5
    FAULT = 6


class Authority(enum.IntEnum):
    LOCAL = 0  # the operator (finctl)
    REMOTE = 1  # the central control unit (CCU)


class Source(enum.Enum):
    OPERATOR = "operator"
    CCU = "ccu"
    SYSTEM = "system"


#: modes in which the fin servo runs (valve driven); the others write a neutral valve command
ACTIVE_MODES = frozenset({Mode.PARK, Mode.CONVENTIONAL, Mode.ZERO_SPEED, Mode.LOCAL})

#: requested transitions (operator or CCU) that the table allows, before guard conditions
REQUESTABLE: dict[Mode, frozenset[Mode]] = {
    Mode.INIT: frozenset(),
    Mode.STANDBY: frozenset({Mode.PARK, Mode.CONVENTIONAL, Mode.ZERO_SPEED, Mode.LOCAL}),
    Mode.PARK: frozenset({Mode.STANDBY, Mode.CONVENTIONAL, Mode.ZERO_SPEED, Mode.LOCAL}),
    Mode.CONVENTIONAL: frozenset({Mode.STANDBY, Mode.PARK, Mode.ZERO_SPEED, Mode.LOCAL}),
    Mode.ZERO_SPEED: frozenset({Mode.STANDBY, Mode.PARK, Mode.CONVENTIONAL, Mode.LOCAL}),
    Mode.LOCAL: frozenset({Mode.STANDBY, Mode.PARK, Mode.CONVENTIONAL, Mode.ZERO_SPEED}),
    Mode.FAULT: frozenset(),
}

#: transitions only the system makes
SYSTEM_TRANSITIONS: dict[Mode, frozenset[Mode]] = {
    Mode.INIT: frozenset({Mode.STANDBY, Mode.FAULT}),
    Mode.STANDBY: frozenset({Mode.FAULT}),
    Mode.PARK: frozenset({Mode.FAULT}),
    Mode.CONVENTIONAL: frozenset({Mode.FAULT, Mode.PARK}),
    Mode.ZERO_SPEED: frozenset({Mode.FAULT, Mode.PARK}),
    Mode.LOCAL: frozenset({Mode.FAULT}),
    Mode.FAULT: frozenset({Mode.STANDBY}),  # by reset only
}

#: modes the CCU may request (LOCAL is the operator's)
CCU_MODES = frozenset({Mode.STANDBY, Mode.PARK, Mode.CONVENTIONAL, Mode.ZERO_SPEED})


@dataclass(frozen=True, slots=True)
class Decision:
    accepted: bool
    reason: str = ""


ACCEPTED = Decision(True)
UNCHANGED = Decision(True, "already in that mode")


@dataclass(frozen=True, slots=True)
class Conditions:
    """Facts a mode decision depends on, supplied by the loop."""

    ccu_command_fresh: bool = False
    ship_speed_kn: float = 0.0
    zero_speed_max_kn: float = 3.0
    #: the CCU's heartbeat reports FAULT or STOPPING: its commands are not to be followed
    ccu_faulted: bool = False
    #: the HPU's last (fresh) status reports its motor stopped: the pump gives no flow
    hpu_motor_stopped: bool = False


def parse_mode(text: str) -> Mode:
    """``"zero_speed"`` / ``"ZERO-SPEED"`` → Mode.ZERO_SPEED; ValueError names the choices."""
    key = text.strip().upper().replace("-", "_")
    try:
        return Mode[key]
    except KeyError:
        names = ", ".join(m.name.lower() for m in Mode)
        raise ValueError(f"unknown mode {text!r} (modes: {names})") from None


class ModeMachine:
    """Current mode and authority, and the rules for changing them."""

    __slots__ = ("authority", "ccu_ignored", "mode", "refused", "transitions")

    def __init__(self, authority: Authority = Authority.REMOTE) -> None:
        self.mode = Mode.INIT
        self.authority = authority
        self.ccu_ignored = 0  # CCU requests ignored because authority is LOCAL
        self.refused = 0  # every refused request, any source
        self.transitions = 0

    # -- requests ---------------------------------------------------------------------------
    def request_mode(self, target: Mode, source: Source, cond: Conditions) -> Decision:
        """A mode change asked by the operator or the CCU; applied only when accepted."""
        d = self._check_mode(target, source, cond)
        if not d.accepted:
            self.refused += 1
            if source is Source.CCU and self.authority is Authority.LOCAL:
                self.ccu_ignored += 1
        elif d is not UNCHANGED:
            self._enter(target)
        return d

    def _check_mode(self, target: Mode, source: Source, cond: Conditions) -> Decision:
        if source is Source.SYSTEM:
            return Decision(False, "system transitions use trip/reset/startup")
        if source is Source.CCU and self.authority is Authority.LOCAL:
            return Decision(False, "authority is LOCAL: CCU requests are ignored")
        if source is Source.CCU and target not in CCU_MODES:
            return Decision(False, f"the CCU may not request {target.name}")
        if self.mode is Mode.INIT:
            return Decision(False, "still in INIT (waiting for valid sensor data)")
        if self.mode is Mode.FAULT:
            return Decision(False, "FAULT is latched: reset first")
        if (
            source is Source.OPERATOR
            and self.authority is Authority.REMOTE
            and target is not Mode.STANDBY
        ):
            # before "already in that mode": under REMOTE the operator's request is refused
            # whatever mode the CCU chose (it was "accepted" when it matched)
            return Decision(False, "authority is REMOTE: the operator may only request STANDBY")
        if target is self.mode:
            return UNCHANGED
        if target not in REQUESTABLE[self.mode]:
            return Decision(False, f"{self.mode.name} -> {target.name} is not allowed")
        if target is Mode.LOCAL and self.authority is not Authority.LOCAL:
            return Decision(False, "LOCAL mode needs LOCAL authority")
        if target in ACTIVE_MODES and cond.hpu_motor_stopped:
            return Decision(False, f"{target.name}: the HPU reports its motor stopped (no flow)")
        if target in (Mode.CONVENTIONAL, Mode.ZERO_SPEED) and cond.ccu_faulted:
            return Decision(False, f"{target.name}: the CCU's heartbeat reports a fault")
        if target in (Mode.CONVENTIONAL, Mode.ZERO_SPEED) and not cond.ccu_command_fresh:
            return Decision(False, f"{target.name} needs a fresh CCU command")
        if target is Mode.ZERO_SPEED and cond.ship_speed_kn > cond.zero_speed_max_kn:
            return Decision(
                False,
                f"ZERO_SPEED needs ship speed <= {cond.zero_speed_max_kn:g} kn "
                f"(now {cond.ship_speed_kn:.1f} kn)",
            )
        return ACCEPTED

    def request_authority(self, authority: Authority, source: Source) -> Decision:
        if source is not Source.OPERATOR:
            self.refused += 1
            return Decision(False, "only the operator may change authority")
        if authority is self.authority:
            return Decision(True, "already that authority")
        if authority is Authority.REMOTE and self.mode is Mode.LOCAL:
            self.refused += 1
            return Decision(False, "leave LOCAL mode before handing authority to REMOTE")
        self.authority = authority
        return ACCEPTED

    def check_setpoint(self, source: Source) -> Decision:
        """Whether a local setpoint is accepted now (LOCAL mode, from the operator)."""
        if source is not Source.OPERATOR:
            return Decision(False, "only the operator gives a local setpoint")
        if self.mode is not Mode.LOCAL:
            return Decision(False, f"setpoint needs LOCAL mode (mode is {self.mode.name})")
        return ACCEPTED

    # -- system events ----------------------------------------------------------------------
    def startup_complete(self) -> bool:
        """INIT → STANDBY once every sensor is valid; False if not in INIT."""
        if self.mode is not Mode.INIT:
            return False
        self._enter(Mode.STANDBY)
        return True

    def trip(self) -> bool:
        """Latch FAULT (from any mode); True if this changed the mode."""
        if self.mode is Mode.FAULT:
            return False
        self._enter(Mode.FAULT)
        return True

    def fallback(self, target: Mode) -> bool:
        """A system-initiated degradation listed in SYSTEM_TRANSITIONS (e.g. CCU lost → PARK)."""
        if self.mode not in ACTIVE_MODES or target is Mode.FAULT:
            return False
        if target not in SYSTEM_TRANSITIONS[self.mode]:
            return False
        self._enter(target)
        return True

    def reset(self, source: Source, trip_cause_present: str | None) -> Decision:
        """Clear a latched FAULT → STANDBY; refused while a trip cause (named) is present."""
        if source is Source.CCU and self.authority is Authority.LOCAL:
            self.refused += 1
            self.ccu_ignored += 1
            return Decision(False, "authority is LOCAL: CCU requests are ignored")
        if self.mode is not Mode.FAULT:
            return Decision(True, "no latched fault")
        if trip_cause_present:
            self.refused += 1
            return Decision(False, f"cause still present: {trip_cause_present}")
        self._enter(Mode.STANDBY)
        return ACCEPTED

    def _enter(self, mode: Mode) -> None:
        self.mode = mode
        self.transitions += 1
