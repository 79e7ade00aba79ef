"""Mode machine: every requested transition of the table, allowed and refused, with reasons."""

from __future__ import annotations

import itertools

import pytest

from fincontroller.runtime.modes import (
    ACTIVE_MODES,
    CCU_MODES,
    REQUESTABLE,
    Authority,
    Conditions,
    Mode,
    ModeMachine,
    Source,
    parse_mode,
)

OK = Conditions(ccu_command_fresh=True, ship_speed_kn=0.0, zero_speed_max_kn=3.0)

# docs/operator.md's transition table, written out here (not taken from modes.py, which would
# make a wrong table the test's own expectation): requested transitions allowed, from → to
_S, _P, _C, _Z, _L = Mode.STANDBY, Mode.PARK, Mode.CONVENTIONAL, Mode.ZERO_SPEED, Mode.LOCAL
TABLE: dict[Mode, set[Mode]] = {
    Mode.INIT: set(),
    _S: {_P, _C, _Z, _L},
    _P: {_S, _C, _Z, _L},
    _C: {_S, _P, _Z, _L},
    _Z: {_S, _P, _C, _L},
    _L: {_S, _P, _C, _Z},
    Mode.FAULT: set(),
}
#: what the CCU may request (docs/operator.md: CCU ModeRequest STANDBY/PARK/CONVENTIONAL/ZERO_SPEED)
CCU_REQUESTS = {_S, _P, _C, _Z}


def test_the_tables_in_the_code_are_the_documented_ones() -> None:
    assert {m: set(t) for m, t in REQUESTABLE.items()} == TABLE
    assert set(CCU_MODES) == CCU_REQUESTS


def machine_in(mode: Mode, authority: Authority) -> ModeMachine:
    m = ModeMachine(authority)
    if mode is Mode.INIT:
        return m
    m.startup_complete()
    if mode is Mode.FAULT:
        m.trip()
    elif mode is not Mode.STANDBY:
        m.mode = mode  # placing the machine directly; reaching it is tested separately
    return m


@pytest.mark.parametrize(("src", "dst"), list(itertools.product(Mode, Mode)))
def test_operator_under_local_authority_follows_the_table(src: Mode, dst: Mode) -> None:
    m = machine_in(src, Authority.LOCAL)
    d = m.request_mode(dst, Source.OPERATOR, OK)
    if src in (Mode.INIT, Mode.FAULT):
        assert not d.accepted and d.reason
        assert m.mode is src
    elif src is dst:
        assert d.accepted and m.mode is src
    elif dst in TABLE[src]:
        assert d.accepted, d.reason
        assert m.mode is dst
    else:
        assert not d.accepted
        assert "not allowed" in d.reason
        assert m.mode is src


@pytest.mark.parametrize(("src", "dst"), list(itertools.product(Mode, Mode)))
def test_ccu_under_remote_authority(src: Mode, dst: Mode) -> None:
    m = machine_in(src, Authority.REMOTE)
    d = m.request_mode(dst, Source.CCU, OK)
    allowed = (dst in CCU_REQUESTS and dst in TABLE[src]) or (src is dst and dst in CCU_REQUESTS)
    assert d.accepted is allowed, (src, dst, d.reason)
    assert m.mode is (dst if d.accepted else src)
    if not d.accepted:
        assert d.reason


def test_init_and_fault_reasons() -> None:
    m = ModeMachine(Authority.LOCAL)
    assert "INIT" in m.request_mode(Mode.PARK, Source.OPERATOR, OK).reason
    m.startup_complete()
    m.trip()
    assert "reset" in m.request_mode(Mode.PARK, Source.OPERATOR, OK).reason


def test_ccu_ignored_under_local_authority_is_counted() -> None:
    m = machine_in(Mode.STANDBY, Authority.LOCAL)
    d = m.request_mode(Mode.PARK, Source.CCU, OK)
    assert not d.accepted and "LOCAL" in d.reason
    assert m.ccu_ignored == 1 and m.refused == 1
    assert m.mode is Mode.STANDBY
    m.trip()
    assert not m.reset(Source.CCU, None).accepted
    assert m.ccu_ignored == 2 and m.mode is Mode.FAULT


def test_ccu_may_not_request_local_mode() -> None:
    m = machine_in(Mode.STANDBY, Authority.REMOTE)
    d = m.request_mode(Mode.LOCAL, Source.CCU, OK)
    assert not d.accepted and "may not request LOCAL" in d.reason


def test_operator_under_remote_authority_may_only_stop() -> None:
    for mode in ACTIVE_MODES - {Mode.LOCAL}:
        m = machine_in(mode, Authority.REMOTE)
        d = m.request_mode(
            Mode.PARK if mode is not Mode.PARK else Mode.ZERO_SPEED, Source.OPERATOR, OK
        )
        assert not d.accepted and "REMOTE" in d.reason
        assert m.request_mode(Mode.STANDBY, Source.OPERATOR, OK).accepted
        assert m.mode is Mode.STANDBY


def test_operator_under_remote_authority_is_refused_the_mode_the_ccu_chose() -> None:
    """Before: asking for the mode the fin was already in was "accepted" (finctl exit 0)."""
    for mode in ACTIVE_MODES - {Mode.LOCAL}:
        m = machine_in(mode, Authority.REMOTE)
        refused = m.refused
        d = m.request_mode(mode, Source.OPERATOR, OK)
        assert not d.accepted and "REMOTE" in d.reason
        assert m.mode is mode and m.refused == refused + 1
    m = machine_in(Mode.STANDBY, Authority.REMOTE)
    assert m.request_mode(Mode.STANDBY, Source.OPERATOR, OK).accepted  # stopping: always


def test_a_ccu_reporting_a_fault_cannot_be_followed() -> None:
    m = machine_in(Mode.STANDBY, Authority.REMOTE)
    faulted = Conditions(ccu_command_fresh=True, ccu_faulted=True)
    for target in (Mode.CONVENTIONAL, Mode.ZERO_SPEED):
        d = m.request_mode(target, Source.CCU, faulted)
        assert not d.accepted and "heartbeat reports a fault" in d.reason
    assert m.request_mode(Mode.PARK, Source.CCU, faulted).accepted  # parking needs no CCU


def test_guards() -> None:
    m = machine_in(Mode.STANDBY, Authority.REMOTE)
    d = m.request_mode(Mode.LOCAL, Source.OPERATOR, OK)
    assert not d.accepted and "REMOTE" in d.reason
    m = machine_in(Mode.STANDBY, Authority.LOCAL)
    stale = Conditions(ccu_command_fresh=False)
    for target in (Mode.CONVENTIONAL, Mode.ZERO_SPEED):
        d = m.request_mode(target, Source.OPERATOR, stale)
        assert not d.accepted and "fresh CCU command" in d.reason
    fast = Conditions(ccu_command_fresh=True, ship_speed_kn=10.0, zero_speed_max_kn=3.0)
    d = m.request_mode(Mode.ZERO_SPEED, Source.OPERATOR, fast)
    assert not d.accepted and "ship speed" in d.reason
    assert m.request_mode(Mode.CONVENTIONAL, Source.OPERATOR, fast).accepted


def test_authority_changes() -> None:
    m = machine_in(Mode.STANDBY, Authority.REMOTE)
    assert not m.request_authority(Authority.LOCAL, Source.CCU).accepted
    assert m.request_authority(Authority.LOCAL, Source.OPERATOR).accepted
    assert m.authority is Authority.LOCAL
    assert m.request_mode(Mode.LOCAL, Source.OPERATOR, OK).accepted
    d = m.request_authority(Authority.REMOTE, Source.OPERATOR)
    assert not d.accepted and "LOCAL mode" in d.reason
    assert m.request_mode(Mode.PARK, Source.OPERATOR, OK).accepted
    assert m.request_authority(Authority.REMOTE, Source.OPERATOR).accepted


def test_setpoint_needs_local_mode() -> None:
    m = machine_in(Mode.PARK, Authority.LOCAL)
    assert not m.check_setpoint(Source.OPERATOR).accepted
    m.request_mode(Mode.LOCAL, Source.OPERATOR, OK)
    assert m.check_setpoint(Source.OPERATOR).accepted
    assert not m.check_setpoint(Source.CCU).accepted


def test_trip_reset_and_system_transitions() -> None:
    m = ModeMachine()
    assert m.mode is Mode.INIT
    assert not m.fallback(Mode.PARK)  # not from INIT
    assert m.trip() and m.mode is Mode.FAULT
    assert not m.trip()  # already latched
    assert not m.fallback(Mode.STANDBY)  # FAULT is left by reset only
    d = m.reset(Source.OPERATOR, "fin_sensor_timeout")
    assert not d.accepted and "fin_sensor_timeout" in d.reason and m.mode is Mode.FAULT
    assert m.reset(Source.OPERATOR, None).accepted and m.mode is Mode.STANDBY
    assert not m.startup_complete()  # only from INIT
    m.mode = Mode.CONVENTIONAL
    assert m.fallback(Mode.PARK) and m.mode is Mode.PARK
    assert not m.fallback(Mode.STANDBY)


def test_parse_mode() -> None:
    assert parse_mode("zero-speed") is Mode.ZERO_SPEED
    assert parse_mode("Local") is Mode.LOCAL
    with pytest.raises(ValueError, match="modes:"):
        parse_mode("warp")
