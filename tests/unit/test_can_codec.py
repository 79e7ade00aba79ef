"""CAN codec: round trips over every DBC range, E2E failures, counter supervision."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fincontroller.can.codec import (
    CONTROLLER_OUTPUTS,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    LOOP_INPUTS,
    Codec,
    CounterMonitor,
    E2EError,
    FrameLayout,
    UnknownFrame,
    crc8_sae_j1850,
    frame_crc,
)
from fincontroller.faults import FAULT_BITS, faults_to_mask, mask_to_faults

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import with_raw_signal
except ModuleNotFoundError:
    from loop_rig import with_raw_signal  # type: ignore[no-redef]

CODEC = Codec()
NAMES = CODEC.names
DET = settings(derandomize=True, max_examples=150, deadline=None)


def _value_strategy(layout: FrameLayout) -> st.SearchStrategy[dict[str, float]]:
    fields = {}
    for s in layout.signals:
        if s.integer:
            fields[s.name] = st.integers(math.ceil(s.minimum), math.floor(s.maximum))
        else:
            fields[s.name] = st.floats(s.minimum, s.maximum, allow_nan=False)
    return st.fixed_dictionaries(fields)


@st.composite
def frame_values(draw: st.DrawFn) -> tuple[str, dict[str, float]]:
    name = draw(st.sampled_from(NAMES))
    return name, draw(_value_strategy(CODEC.layout(name)))


def _msg(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


# --- DBC contents -----------------------------------------------------------------------


def test_dbc_is_classic_can_11_bit_with_e2e_on_every_frame() -> None:
    assert len(NAMES) == 10
    for m in CODEC.db.messages:
        assert not m.is_extended_frame and m.frame_id <= 0x7FF and m.length <= 8
        sig = {s.name: s for s in m.signals}
        assert (sig[CRC_SIGNAL].start, sig[CRC_SIGNAL].length) == (0, 8)
        assert (sig[COUNTER_SIGNAL].start, sig[COUNTER_SIGNAL].length) == (8, 4)
        # signals do not overlap and fit the DLC
        used = 0
        for s in m.signals:
            bits = ((1 << s.length) - 1) << s.start
            assert used & bits == 0, f"{m.name}.{s.name} overlaps"
            used |= bits
        assert used < 1 << (8 * m.length)
    assert CODEC.db.dbc.attributes["Baudrate"].value == 1_000_000


def test_cycle_times_and_priorities() -> None:
    assert CODEC.cycle_time_s("FinAngleSensor") == pytest.approx(0.001)
    assert CODEC.cycle_time_s("SwashAngleSensor") == pytest.approx(0.001)
    assert CODEC.cycle_time_s("ValveCommand") == pytest.approx(0.001)
    assert CODEC.cycle_time_s("HpuStatus") == pytest.approx(0.010)
    assert CODEC.cycle_time_s("ControllerStatus") == pytest.approx(0.010)
    assert CODEC.cycle_time_s("ControllerDiagnostics") == pytest.approx(0.100)
    assert 0.010 <= CODEC.cycle_time_s("CcuCommand") <= 0.020
    fast = [CODEC.frame_id(n) for n in ("FinAngleSensor", "SwashAngleSensor", "ValveCommand")]
    slow = [CODEC.frame_id(n) for n in NAMES if CODEC.cycle_time_s(n) > 0.001]
    assert max(fast) < min(slow)  # the 1 ms frames win arbitration
    assert set(LOOP_INPUTS) | set(CONTROLLER_OUTPUTS) <= set(NAMES)


def test_fault_bitmask_matches_dbc_width() -> None:
    sig = CODEC.db.get_message_by_name("ControllerStatus").get_signal_by_name("ActiveFaults")
    assert len(FAULT_BITS) == sig.length == 16
    assert len(set(FAULT_BITS)) == 16
    assert faults_to_mask(["fin_sensor_timeout"]) == 1
    assert faults_to_mask(["bus"]) == 1 << 14
    assert faults_to_mask(["internal"]) == 1 << 15  # appended: the 15 keep their bits
    assert mask_to_faults(faults_to_mask(["bus", "solver"])) == ("solver", "bus")


def test_value_tables_agree_with_runtime_enums_if_present() -> None:
    mode_table = CODEC.choices("ControllerStatus", "Mode")
    assert mode_table == {
        0: "INIT",
        1: "STANDBY",
        2: "PARK",
        3: "CONVENTIONAL",
        4: "ZERO_SPEED",
        5: "LOCAL",
        6: "FAULT",
    }
    assert CODEC.choices("ControllerStatus", "Authority") == {0: "LOCAL", 1: "REMOTE"}
    request = CODEC.choices("CcuCommand", "ModeRequest")
    assert request[0] == "NO_REQUEST"
    assert all(mode_table[k] == v for k, v in request.items() if k)
    modes = pytest.importorskip("fincontroller.runtime.modes")
    assert {m.value: m.name for m in modes.Mode} == mode_table
    assert {a.value: a.name for a in modes.Authority} == {0: "LOCAL", 1: "REMOTE"}


# --- round trips ------------------------------------------------------------------------


def test_crc_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the CRC catalogue's check value
    assert crc8_sae_j1850(b"") == 0x00


@DET
@given(frame_values())
def test_round_trip_within_one_lsb(case: tuple[str, dict[str, float]]) -> None:
    name, values = case
    layout = CODEC.layout(name)
    msg = CODEC.encode(name, values)
    assert msg.arbitration_id == layout.frame_id and not msg.is_extended_id
    assert len(msg.data) == layout.length
    got_name, got = CODEC.decode(msg)
    assert got_name == name
    for s in layout.signals:
        assert abs(got[s.name] - values[s.name]) <= s.scale * (0.5 + 1e-9), s.name
        if s.integer:
            assert got[s.name] == values[s.name] and isinstance(got[s.name], int)


@DET
@given(frame_values(), st.integers(0, 15))
def test_payload_agrees_with_cantools(case: tuple[str, dict[str, float]], counter: int) -> None:
    """The compiled layout packs exactly like cantools reading the same DBC."""
    name, values = case
    layout = CODEC.layout(name)
    data = CODEC.encode_payload(name, values, counter)
    ref = CODEC.db.decode_message(layout.frame_id, data, decode_choices=False)
    assert ref[COUNTER_SIGNAL] == counter
    assert ref[CRC_SIGNAL] == data[0] == frame_crc(layout.frame_id, data)
    _, got = CODEC.decode(_msg(layout.frame_id, data))
    for s in layout.signals:
        assert got[s.name] == pytest.approx(ref[s.name], abs=1e-9), s.name
    again = CODEC.db.encode_message(
        layout.frame_id, {**ref}, scaling=True, padding=False, strict=False
    )
    assert again == data


@DET
@given(frame_values())
def test_fast_encoder_matches_encode(case: tuple[str, dict[str, float]]) -> None:
    name, values = case
    encoder = CODEC.encoder(name)
    fast = encoder.pack(*(values[n] for n in encoder.signal_names))
    slow = CODEC.encoder(name).encode(values)
    assert fast.data == slow.data and fast.arbitration_id == slow.arbitration_id


@DET
@given(frame_values(), frame_values())
def test_refill_writes_what_pack_builds_into_the_same_frame(
    case: tuple[str, dict[str, float]], other: tuple[str, dict[str, float]]
) -> None:
    name, values = case
    packer, filler = CODEC.encoder(name), CODEC.encoder(name)
    msg = filler.message()
    data = msg.data
    for _ in range(2):  # the second refill overwrites the first one's payload entirely
        vals = [values[n] for n in filler.signal_names]
        fresh = packer.pack(*vals)
        assert filler.refill(msg, *vals) is msg and msg.data is data  # in place
        assert bytes(msg.data) == bytes(fresh.data) and msg.dlc == fresh.dlc
        assert (msg.arbitration_id, msg.is_extended_id) == (fresh.arbitration_id, False)
        if other[0] == name:
            values = other[1]


@DET
@given(frame_values())
def test_decode_into_gives_decode_values_in_one_reused_list(
    case: tuple[str, dict[str, float]],
) -> None:
    name, values = case
    dec = CODEC.decoder(NAMES)
    msg = CODEC.encode(name, values)
    out = dec.decode_into(msg)
    _, ref = dec.decode(msg)
    assert out is not None and len(out) == len(ref)
    for signal, value in ref.items():
        got = out[dec.index(name, signal)]
        assert got == value and type(got) is type(value), signal
    assert dec.decode_into(CODEC.encode(name, values)) is out  # the same list, refilled
    with pytest.raises(E2EError):
        bad = bytearray(msg.data)
        bad[0] ^= 0xFF
        dec.decode_into(_msg(msg.arbitration_id, bytes(bad)))


def test_decode_into_ignores_other_ids_and_index_names_errors() -> None:
    dec = CODEC.decoder(LOOP_INPUTS)
    status = CODEC.encoder("ControllerStatus").pack(1, 1, 0.0, 0.0, 0.0, 0)
    assert dec.decode_into(status) is None
    assert dec.index("FinAngleSensor", "AliveCounter") == 0
    assert dec.index("FinAngleSensor", "FinAngle") == 1
    with pytest.raises(KeyError):
        dec.index("FinAngleSensor", "SwashAngle")
    with pytest.raises(KeyError):
        dec.index("ControllerStatus", "Mode")


def test_counter_increments_per_name_modulo_16() -> None:
    codec = Codec()
    seen = []
    for _ in range(18):
        msg = codec.encode("FinAngleSensor", {"FinAngle": 1.0})
        seen.append(codec.decode(msg)[1][COUNTER_SIGNAL])
    assert seen == [*range(16), 0, 1]
    # another message has its own counter
    assert (
        codec.decode(codec.encode("SwashAngleSensor", {"SwashAngle": 0.0}))[1][COUNTER_SIGNAL] == 0
    )
    enc = codec.encoder("ValveCommand")
    got = [codec.decode(enc.pack(1, 0.5))[1][COUNTER_SIGNAL] for _ in range(17)]
    assert got == [*range(16), 0]


def test_encode_rejects_missing_non_finite_and_out_of_range() -> None:
    codec = Codec()
    with pytest.raises(ValueError, match="missing"):
        codec.encode("HpuStatus", {"LinePressureA": 1.0})
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode("FinAngleSensor", {"FinAngle": math.nan})
    with pytest.raises(ValueError, match="outside"):
        codec.encode("FinAngleSensor", {"FinAngle": 61.0})
    with pytest.raises(ValueError, match="non-finite"):
        codec.encoder("ValveCommand").pack(1, math.inf)
    sat = codec.encode("FinAngleSensor", {"FinAngle": 61.0}, strict=False)
    assert codec.decode(sat)[1]["FinAngle"] == pytest.approx(60.0)
    sat = codec.encoder("ValveCommand").pack(1, -5000.0)
    assert codec.decode(sat)[1]["ValveCurrent"] == pytest.approx(-1000.0)


# --- E2E failures ---------------------------------------------------------------------------


@DET
@given(frame_values(), st.data())
def test_any_single_bit_flip_is_a_crc_error(case: tuple[str, dict[str, float]], data) -> None:
    name, values = case
    layout = CODEC.layout(name)
    good = bytearray(CODEC.encode_payload(name, values, 3))
    bit = data.draw(st.integers(0, 8 * layout.length - 1), label="bit")
    good[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(E2EError) as err:
        CODEC.decode(_msg(layout.frame_id, bytes(good)))
    assert err.value.kind == "crc" and err.value.message_name == name


@DET
@given(frame_values(), st.data())
def test_wrong_length_is_a_length_error(case: tuple[str, dict[str, float]], data) -> None:
    name, values = case
    layout = CODEC.layout(name)
    good = CODEC.encode_payload(name, values, 0)
    n = data.draw(st.integers(0, 8).filter(lambda k: k != layout.length), label="dlc")
    bad = (good + bytes(8))[:n]
    with pytest.raises(E2EError) as err:
        CODEC.decode(_msg(layout.frame_id, bad))
    assert err.value.kind == "length" and err.value.message_name == name


@DET
@given(st.floats(-60, 60))
def test_frame_under_another_id_fails_crc(angle: float) -> None:
    """The data ID in the CRC: a fin frame relabelled as a swash frame is rejected."""
    data = CODEC.encode_payload("FinAngleSensor", {"FinAngle": angle * 0.75}, 1)
    with pytest.raises(E2EError) as err:
        CODEC.decode(_msg(CODEC.frame_id("SwashAngleSensor"), data))
    assert err.value.kind == "crc"


def _narrow_signals() -> list[tuple[str, str, int, int]]:
    """(message, signal, raw just below, raw just above) the DBC range, where the field
    can hold it: only the sides the field can express."""
    out = []
    for name in NAMES:
        for sl in CODEC.layout(name).signals:
            lo, hi = sl.raw_range
            if lo > sl.raw_min:
                out.append((name, sl.name, lo, lo - 1))
            if hi < sl.raw_max:
                out.append((name, sl.name, hi, hi + 1))
    return out


NARROW = _narrow_signals()


def test_the_dbc_has_signals_whose_field_exceeds_their_range() -> None:
    names = {(m, s) for m, s, _, _ in NARROW}
    assert ("FinAngleSensor", "FinAngle") in names and ("CcuCommand", "ModeRequest") in names


@pytest.mark.parametrize(("name", "signal", "edge", "beyond"), NARROW)
def test_a_value_beyond_the_dbc_range_is_a_range_error(
    name: str, signal: str, edge: int, beyond: int
) -> None:
    """Good CRC and counter, a raw value the field holds but the DBC range excludes (no
    encoder here produces it: they saturate): rejected by every decode path, with the
    message named; the raw value at the range's edge decodes."""
    layout = CODEC.layout(name)
    values = {s.name: min(max(0, s.minimum), s.maximum) for s in layout.signals}
    good = CODEC.encode_payload(name, values, 5)
    at_edge = _msg(layout.frame_id, bytes(with_raw_signal(layout, good, signal, edge)))
    assert signal in CODEC.decode(at_edge)[1]
    bad = _msg(layout.frame_id, bytes(with_raw_signal(layout, good, signal, beyond)))
    dec = CODEC.decoder([name])
    for decode in (CODEC.decode, dec.decode, dec.decode_into):
        with pytest.raises(E2EError) as err:
            decode(bad)
        assert err.value.kind == "range" and err.value.message_name == name
        assert signal in str(err.value)


@DET
@given(frame_values())
def test_every_frame_the_encoder_makes_passes_the_range_check(
    case: tuple[str, dict[str, float]],
) -> None:
    name, values = case
    fid = CODEC.frame_id(name)
    CODEC.decode(_msg(fid, CODEC.encode_payload(name, values, 2)))  # no range error
    far = {k: v * 1e6 + 1e6 for k, v in values.items()}  # saturated by the encoder
    CODEC.decode(CODEC.encoder(name).pack(*(far[s] for s in CODEC.layout(name).signal_names)))


def test_unknown_id_extended_and_remote_frames() -> None:
    with pytest.raises(UnknownFrame) as err:
        CODEC.decode(_msg(0x123, bytes(8)))
    assert err.value.frame_id == 0x123
    fid = CODEC.frame_id("FinAngleSensor")
    with pytest.raises(UnknownFrame):
        CODEC.decode(can.Message(arbitration_id=fid, data=bytes(4), is_extended_id=True))
    with pytest.raises(UnknownFrame):
        CODEC.decode(can.Message(arbitration_id=fid, is_remote_frame=True, dlc=4))
    with pytest.raises(UnknownFrame):
        CODEC.name_of(0x7FF)


def test_restricted_decoder_ignores_other_frames_and_checks_its_own() -> None:
    dec = CODEC.decoder(LOOP_INPUTS)
    assert dec.ids == frozenset(CODEC.frame_ids(LOOP_INPUTS))
    status = CODEC.encode(
        "ControllerStatus",
        {
            "Mode": 1,
            "Authority": 1,
            "FinAngle": 0,
            "PlannedReference": 0,
            "SwashCommand": 0,
            "ActiveFaults": 0,
        },
    )
    assert dec.decode(status) is None
    # even a corrupted unneeded frame is not looked at
    assert dec.decode(_msg(status.arbitration_id, bytes(2))) is None
    assert dec.decode(_msg(0x555, bytes(8))) is None
    fin = Codec().encode("FinAngleSensor", {"FinAngle": -12.5})
    assert dec.decode(fin) == ("FinAngleSensor", {COUNTER_SIGNAL: 0, "FinAngle": -12.5})
    bad = bytearray(fin.data)
    bad[2] ^= 0x10
    with pytest.raises(E2EError):
        dec.decode(_msg(fin.arbitration_id, bytes(bad)))


# --- alive counter ------------------------------------------------------------------------


def test_counter_monitor_accepts_sequence_with_wrap() -> None:
    mon = CounterMonitor()
    assert all(mon.check("Fin", c % 16) for c in range(5, 5 + 40))
    assert mon.repeats == {} and mon.jumps == {} and mon.lost == {}


def test_counter_monitor_repeat_jump_and_resync() -> None:
    mon = CounterMonitor(max_delta=2)
    assert mon.check("Fin", 14)  # first frame: always accepted
    assert not mon.check("Fin", 14)  # repeat (a duplicate): that frame only
    assert mon.check("Fin", 15)
    assert mon.check("Fin", 1)  # delta 2 over the wrap: one frame lost, tolerated
    assert mon.lost == {"Fin": 1}
    assert not mon.check("Fin", 4)  # delta 3: too many lost
    assert not mon.check("Fin", 5)  # resynchronised on 4: confirms
    assert mon.check("Fin", 6)
    assert mon.repeats == {"Fin": 1} and mon.jumps == {"Fin": 1}
    assert mon.resyncs == {"Fin": 1}
    assert mon.check("Swash", 9)  # names are independent
    assert not mon.check("Fin", 9)  # a jump; the reset forgets it …
    mon.reset("Fin")
    assert mon.check("Fin", 5)  # … after reset: first frame again
    assert mon.check("Fin", 6)


def test_counter_monitor_lets_no_frame_of_a_replayed_pair_through() -> None:
    """Before: a sender replaying two stored frames (7, 8, 7, 8, …) got every second one
    accepted (8 is a valid successor of 7), and never three bad frames in a row."""
    mon = CounterMonitor()
    assert mon.check("Fin", 6) and mon.check("Fin", 7) and mon.check("Fin", 8)
    verdicts = [mon.check("Fin", 7 + i % 2) for i in range(1000)]
    assert not any(verdicts)
    assert mon.check("Fin", 9)  # the sender recovers: 8 confirmed the sequence, 9 follows it


def test_counter_monitor_strict_and_require() -> None:
    mon = CounterMonitor(max_delta=1)
    mon.require("Ccu", 0)
    mon.require("Ccu", 1)
    with pytest.raises(E2EError) as err:
        mon.require("Ccu", 3)
    assert err.value.kind == "counter" and err.value.message_name == "Ccu"
    with pytest.raises(ValueError):
        CounterMonitor(max_delta=0)


@DET
@given(st.integers(0, 15), st.lists(st.integers(1, 15), min_size=1, max_size=30), st.data())
def test_counter_monitor_property(start: int, deltas: list[int], data) -> None:
    max_delta = data.draw(st.integers(1, 15), label="max_delta")
    mon = CounterMonitor(max_delta=max_delta)
    assert mon.check("X", start)
    c = start
    for d in deltas:
        c = (c + d) % 16
        assert mon.check("X", c) == (d <= max_delta)
        assert not mon.check("X", c)  # the same value again is always a repeat
        mon.reset("X")
        assert mon.check("X", c)


@DET
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
def test_arbitrary_frames_only_raise_codec_errors(frame_id: int, data: bytes) -> None:
    """Any 11-bit frame: decoded, or E2EError/UnknownFrame — never another exception."""
    try:
        name, values = CODEC.decode(_msg(frame_id, data))
    except (E2EError, UnknownFrame):
        return
    assert CODEC.frame_id(name) == frame_id and COUNTER_SIGNAL in values


def test_the_loops_decoder_ignores_a_remote_frame_and_a_full_counter_reset_resyncs() -> None:
    """Pins from a mutation review: ``decode_into`` (the loop's allocation-free decode) must
    ignore a remote frame on an input ID like ``decode`` does; ``CounterMonitor.reset()``
    with no name re-synchronises every frame (a jump before it is forgotten)."""
    fid = CODEC.frame_id("FinAngleSensor")
    dec = CODEC.decoder(["FinAngleSensor"])
    rtr = can.Message(arbitration_id=fid, is_remote_frame=True, dlc=4, is_extended_id=False)
    assert dec.decode_into(rtr) is None
    m = CounterMonitor()
    assert m.check("a", 0) and not m.check("a", 5)  # a jump: the next frame only confirms it
    m.reset()
    assert m.check("a", 7) and m.check("a", 8)
