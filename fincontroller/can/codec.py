"""CAN codec: frames of ``fin_ehss.dbc`` to and from physical values, with E2E protection.

The DBC (read with cantools) is the single source of truth for IDs, lengths, signal layout,
scaling, ranges and cycle times. At construction the codec compiles every message into a
:class:`FrameLayout` (shifts, masks, scales as plain numbers), so the per-frame work is one
``int.from_bytes``, a few shifts and a table-driven CRC: no cantools call on the hot path.
The compiled layout is checked against cantools itself in the tests.

E2E scheme (every frame, see docs/can.md):

* byte 0 is ``Crc``: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected;
  check value 0x4B for ``b"123456789"``) over the *data ID* — the frame ID as two bytes, low
  byte first — followed by payload bytes 1..DLC-1. The data ID makes a frame that arrives
  under the wrong ID fail its CRC.
* bits 8..11 are ``AliveCounter``: +1 per frame sent, modulo 16, per message name.
  :meth:`Codec.encode` fills it; :meth:`Codec.decode` returns it and does *not* judge it —
  that is :class:`CounterMonitor`'s job (it needs per-sender history).

Physical values are in DBC units (deg, mA, MPa, kn, ...): this module is an edge of the
system, where degrees are allowed; converting to SI is the caller's job.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import cantools

DBC_PATH = Path(__file__).with_name("fin_ehss.dbc")
CRC_SIGNAL = "Crc"
COUNTER_SIGNAL = "AliveCounter"
COUNTER_MODULO = 16

#: the frames the controller's tick consumes (for :meth:`Codec.decoder` and receive filters)
LOOP_INPUTS: tuple[str, ...] = (
    "FinAngleSensor",
    "SwashAngleSensor",
    "HpuStatus",
    "CcuCommand",
    "CcuHeartbeat",
)
#: what the loop's bus accepts: its inputs, and ValveCommand, which on a bus where the
#: controller does not receive its own frames only another sender can have sent (a second
#: master commanding the valve: counted and reported, never obeyed)
LOOP_RECEIVES: tuple[str, ...] = (*LOOP_INPUTS, "ValveCommand")
#: the frames the controller sends
CONTROLLER_OUTPUTS: tuple[str, ...] = (
    "ValveCommand",
    "ControllerStatus",
    "ControllerDiagnostics",
    "ControllerHeartbeat",
)


# --- CRC-8/SAE-J1850 -----------------------------------------------------------------------

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def _crc8_table(poly: int) -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_CRC8_TABLE = _crc8_table(CRC8_POLY)


def crc8_update(crc: int, data: Iterable[int]) -> int:
    """Feed ``data`` into a running (not yet xor-ed out) CRC-8/SAE-J1850 register."""
    table = _CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data`` (init 0xFF, xorout 0xFF); ``b"123456789"`` gives 0x4B."""
    return crc8_update(CRC8_INIT, data) ^ CRC8_XOROUT


def _payload_crc(seed: int, payload: bytes | bytearray) -> int:
    """CRC of ``payload[1:]`` from the register ``seed`` (indexing: no slice, no view)."""
    table = _CRC8_TABLE
    crc = seed
    for i in range(1, len(payload)):
        crc = table[crc ^ payload[i]]
    return crc ^ CRC8_XOROUT


def frame_crc(frame_id: int, payload: bytes | bytearray) -> int:
    """E2E CRC of a frame: data ID (frame ID low, high byte) then ``payload[1:]``."""
    crc = crc8_update(CRC8_INIT, (frame_id & 0xFF, (frame_id >> 8) & 0xFF))
    return crc8_update(crc, payload[1:]) ^ CRC8_XOROUT


# --- errors --------------------------------------------------------------------------------


class E2EError(Exception):
    """A frame failed its end-to-end check: ``kind`` is ``"crc"``, ``"counter"`` or
    ``"length"``; or a signal lies outside its DBC range: ``"range"`` (CRC and counter good,
    the value not: a sender's fault or a corruption the CRC missed, unusable either way)."""

    KINDS = ("crc", "counter", "length", "range")

    def __init__(self, message_name: str, kind: str, detail: str = "") -> None:
        if kind not in self.KINDS:
            raise ValueError(f"unknown E2E error kind {kind!r}")
        self.message_name = message_name
        self.kind = kind
        self.detail = detail
        super().__init__(f"{message_name}: E2E {kind} error" + (f" ({detail})" if detail else ""))


class UnknownFrame(Exception):  # noqa: N818 - name fixed by the API
    """A frame whose ID is not in the DBC (or not among the IDs a decoder was built for)."""

    def __init__(self, frame_id: int) -> None:
        self.frame_id = frame_id
        super().__init__(f"unknown CAN frame ID 0x{frame_id:03X}")


# --- compiled layout -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Little-endian signal: ``raw = (payload >> start) & mask``; ``phys = raw*scale+offset``."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    integer: bool  # scale 1 and an integer offset: decoded values are ints
    choices: Mapping[int, str]

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    @property
    def raw_range(self) -> tuple[int, int]:
        """The raw values the DBC range ``[minimum, maximum]`` encodes to (as the encoders
        round and saturate), within what the field holds."""
        lo, hi = self.raw_min, self.raw_max
        if math.isfinite(self.minimum):
            lo = max(lo, round((self.minimum - self.offset) / self.scale))
        if math.isfinite(self.maximum):
            hi = min(hi, round((self.maximum - self.offset) / self.scale))
        return lo, hi


@dataclass(frozen=True, slots=True)
class FrameLayout:
    """A DBC message compiled for fast packing; ``signals`` excludes ``Crc`` and the counter."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float
    signals: tuple[SignalLayout, ...]
    crc_seed: int  # CRC register after the two data-ID bytes
    #: ``AliveCounter`` then the signal names: the order of decoded value lists
    value_names: tuple[str, ...] = ()
    #: per signal ``(start, mask, sign bit or 0, 1 << length, scale, offset, raw_lo,
    #: raw_hi)`` for unpacking; ``raw_lo..raw_hi`` is what the DBC range encodes to
    unpack_fields: tuple[tuple[int, int, int, int, float, float, int, int], ...] = ()

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)


def _compile(msg: cantools.database.Message) -> FrameLayout:
    if msg.is_extended_frame or msg.frame_id > 0x7FF:
        raise ValueError(f"{msg.name}: only 11-bit IDs are allowed")
    if msg.length > 8 or msg.is_fd:
        raise ValueError(f"{msg.name}: classic CAN frames only (DLC <= 8)")
    if not msg.cycle_time:
        raise ValueError(f"{msg.name}: GenMsgCycleTime missing")
    by_name = {s.name: s for s in msg.signals}
    crc, cnt = by_name.get(CRC_SIGNAL), by_name.get(COUNTER_SIGNAL)
    if crc is None or (crc.start, crc.length) != (0, 8):
        raise ValueError(f"{msg.name}: needs an 8-bit {CRC_SIGNAL} signal in byte 0")
    if cnt is None or (cnt.start, cnt.length) != (8, 4):
        raise ValueError(f"{msg.name}: needs a 4-bit {COUNTER_SIGNAL} signal at bits 8..11")
    out = []
    for s in msg.signals:
        if s.byte_order != "little_endian" or s.is_float or s.is_multiplexer:
            raise ValueError(f"{msg.name}.{s.name}: only plain little-endian integer signals")
        if s.name in (CRC_SIGNAL, COUNTER_SIGNAL):
            continue
        # counts, flags, enumerations: unit scale, integer offset -> decoded as int
        integer = s.scale == 1 and float(s.offset).is_integer()
        choices = {int(k): str(v) for k, v in (s.choices or {}).items()}
        out.append(
            SignalLayout(
                name=s.name,
                start=s.start,
                length=s.length,
                signed=s.is_signed,
                scale=1 if integer else float(s.scale),
                offset=int(s.offset) if integer else float(s.offset),
                minimum=s.minimum if s.minimum is not None else -math.inf,
                maximum=s.maximum if s.maximum is not None else math.inf,
                unit=s.unit or "",
                integer=integer,
                choices=choices,
            )
        )
    seed = crc8_update(CRC8_INIT, (msg.frame_id & 0xFF, msg.frame_id >> 8))
    return FrameLayout(
        name=msg.name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time_s=msg.cycle_time / 1000.0,
        signals=tuple(out),
        crc_seed=seed,
        value_names=(COUNTER_SIGNAL, *(s.name for s in out)),
        unpack_fields=tuple(
            (
                s.start,
                s.mask,
                s.raw_max + 1 if s.signed else 0,
                s.mask + 1,
                s.scale,
                s.offset,
                *s.raw_range,
            )
            for s in out
        ),
    )


def _pack(layout: FrameLayout, values: Mapping[str, float], counter: int, strict: bool) -> bytes:
    """Payload bytes of ``layout`` with ``values`` (physical), ``counter`` and the CRC."""
    word = (counter & 0xF) << 8
    for s in layout.signals:
        try:
            phys = values[s.name]
        except KeyError:
            raise ValueError(f"{layout.name}: signal {s.name!r} missing") from None
        if not math.isfinite(phys):
            raise ValueError(f"{layout.name}.{s.name}: non-finite value {phys!r}")
        if phys < s.minimum or phys > s.maximum:
            if strict:
                raise ValueError(
                    f"{layout.name}.{s.name}: {phys!r} outside [{s.minimum:g}, {s.maximum:g}]"
                )
            phys = s.minimum if phys < s.minimum else s.maximum
        raw = round((phys - s.offset) / s.scale)
        if raw < s.raw_min:  # rounding at a range edge that the raw field cannot hold
            raw = s.raw_min
        elif raw > s.raw_max:
            raw = s.raw_max
        word |= (raw & s.mask) << s.start
    payload = bytearray(word.to_bytes(layout.length, "little"))
    payload[0] = _payload_crc(layout.crc_seed, payload)
    return bytes(payload)


def _unpack_into(layout: FrameLayout, data: bytes | bytearray, out: list) -> None:
    """``out[0]`` = ``AliveCounter``, ``out[1:]`` = physical values in DBC signal order.

    A raw value outside the signal's DBC range (which no encoder here produces: they
    saturate) raises :class:`E2EError` ``kind="range"``: the frame is not used.
    """
    word = int.from_bytes(data, "little")
    out[0] = (word >> 8) & 0xF
    i = 1
    for start, mask, sign, full, scale, offset, lo, hi in layout.unpack_fields:
        raw = (word >> start) & mask
        if raw & sign:
            raw -= full
        if raw < lo or raw > hi:
            sig = layout.signals[i - 1]
            raise E2EError(
                layout.name,
                "range",
                f"{sig.name} {raw * scale + offset:g} outside [{sig.minimum:g}, {sig.maximum:g}]",
            )
        out[i] = raw * scale + offset
        i += 1


def _unpack(layout: FrameLayout, data: bytes | bytearray) -> dict[str, float]:
    """Physical values (and ``AliveCounter``) of a payload already checked for length/CRC."""
    out: list = [0] * len(layout.value_names)
    _unpack_into(layout, data, out)
    return dict(zip(layout.value_names, out, strict=True))


def _check(layout: FrameLayout, data: bytes | bytearray) -> None:
    if len(data) != layout.length:
        raise E2EError(layout.name, "length", f"DLC {len(data)}, expected {layout.length}")
    crc = _payload_crc(layout.crc_seed, data)
    if crc != data[0]:
        raise E2EError(layout.name, "crc", f"got 0x{data[0]:02X}, computed 0x{crc:02X}")


# --- public codec --------------------------------------------------------------------------


class Codec:
    """Encode/decode the frames of the DBC with E2E checks (see module docstring)."""

    def __init__(self, dbc_path: str | Path | None = None) -> None:
        self.dbc_path = Path(dbc_path) if dbc_path is not None else DBC_PATH
        self.db = cantools.database.load_file(str(self.dbc_path), strict=True)
        self.layouts: dict[str, FrameLayout] = {m.name: _compile(m) for m in self.db.messages}
        self._by_id: dict[int, FrameLayout] = {lay.frame_id: lay for lay in self.layouts.values()}
        self._counters: dict[str, int] = dict.fromkeys(self.layouts, 0)

    # -- look-ups
    @property
    def names(self) -> tuple[str, ...]:
        """Message names in DBC order."""
        return tuple(self.layouts)

    def layout(self, name: str) -> FrameLayout:
        try:
            return self.layouts[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in {self.dbc_path.name}") from None

    def frame_id(self, name: str) -> int:
        return self.layout(name).frame_id

    def cycle_time_s(self, name: str) -> float:
        """``GenMsgCycleTime`` of message ``name`` in seconds."""
        return self.layout(name).cycle_time_s

    def name_of(self, frame_id: int) -> str:
        try:
            return self._by_id[frame_id].name
        except KeyError:
            raise UnknownFrame(frame_id) from None

    def choices(self, name: str, signal: str) -> dict[int, str]:
        """Value table of a signal (e.g. ``ControllerStatus.Mode``): code -> name."""
        for s in self.layout(name).signals:
            if s.name == signal:
                return dict(s.choices)
        raise KeyError(f"{name}: no signal {signal!r}")

    # -- encode
    def encode(
        self, name: str, signals: Mapping[str, float], *, strict: bool = True
    ) -> can.Message:
        """A ready-to-send frame; fills ``AliveCounter`` (per name, +1 mod 16) and ``Crc``.

        Every non-E2E signal must be given, in DBC units. A non-finite value is always a
        ``ValueError``; a value outside the DBC range is one too with ``strict`` (default),
        else it is saturated to the range.
        """
        layout = self.layout(name)
        counter = self._counters[name]
        data = _pack(layout, signals, counter, strict)
        self._counters[name] = (counter + 1) % COUNTER_MODULO
        return can.Message(
            arbitration_id=layout.frame_id, data=data, is_extended_id=False, check=False
        )

    def encode_payload(
        self, name: str, signals: Mapping[str, float], counter: int, *, strict: bool = True
    ) -> bytes:
        """Payload with an explicit counter (no codec state touched); for tests and tools."""
        return _pack(self.layout(name), signals, counter, strict)

    def encoder(self, name: str) -> FrameEncoder:
        """A fast encoder for one message with its own counter (for the 1 ms valve command)."""
        return FrameEncoder(self.layout(name))

    # -- decode
    def decode(self, msg: can.Message) -> tuple[str, dict[str, float]]:
        """``(name, values)`` of a frame; values include ``AliveCounter`` (not judged here).

        Raises :class:`UnknownFrame` for an ID not in the DBC (or an extended/remote/error
        frame) and :class:`E2EError` (``length`` or ``crc``) for a corrupted one.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            raise UnknownFrame(msg.arbitration_id)
        layout = self._by_id.get(msg.arbitration_id)
        if layout is None:
            raise UnknownFrame(msg.arbitration_id)
        data = msg.data
        _check(layout, data)
        return layout.name, _unpack(layout, data)

    def decoder(self, names: Iterable[str]) -> FrameDecoder:
        """A decoder restricted to ``names``: other IDs are recognised by one dict miss."""
        return FrameDecoder([self.layout(n) for n in names])

    def frame_ids(self, names: Iterable[str]) -> tuple[int, ...]:
        return tuple(self.frame_id(n) for n in names)


class FrameEncoder:
    """Encoder for one message; ``pack(*values)`` takes the signals in DBC order."""

    __slots__ = ("_counter", "_crc_seed", "_fields", "frame_id", "layout", "length", "name")

    def __init__(self, layout: FrameLayout) -> None:
        self.layout = layout
        self.name = layout.name
        self.frame_id = layout.frame_id
        self.length = layout.length
        self._crc_seed = layout.crc_seed
        self._fields = tuple(
            (s.start, s.mask, s.scale, s.offset, s.minimum, s.maximum, s.raw_min, s.raw_max)
            for s in layout.signals
        )
        self._counter = 0

    @property
    def signal_names(self) -> tuple[str, ...]:
        return self.layout.signal_names

    def skip(self, frames: int) -> None:
        """Advance the alive counter as if ``frames`` frames had been sent (fault injection)."""
        self._counter = (self._counter + frames) & 0xF

    def encode(self, signals: Mapping[str, float], *, strict: bool = True) -> can.Message:
        """As :meth:`Codec.encode`, with this encoder's own counter."""
        data = _pack(self.layout, signals, self._counter, strict)
        self._counter = (self._counter + 1) & 0xF
        return can.Message(
            arbitration_id=self.frame_id, data=data, is_extended_id=False, check=False
        )

    def pack(self, *values: float) -> can.Message:
        """Frame from positional values in DBC signal order; out-of-range values saturate.

        Non-finite values raise ``ValueError`` (the caller must never send NaN).
        """
        payload = bytearray(self._word(values).to_bytes(self.length, "little"))
        self._seal(payload)
        return can.Message(
            arbitration_id=self.frame_id, data=payload, is_extended_id=False, check=False
        )

    def message(self) -> can.Message:
        """A frame of this message (zero payload) to re-fill with :meth:`refill`."""
        return can.Message(
            arbitration_id=self.frame_id,
            data=bytearray(self.length),
            is_extended_id=False,
            check=False,
        )

    def refill(self, msg: can.Message, *values: float) -> can.Message:
        """As :meth:`pack`, writing the payload into ``msg`` (from :meth:`message`) in place.

        For a sender that keeps one frame per message: the transports copy or serialise a
        frame on ``send`` (python-can ``virtual`` deep-copies it per receiver, ``serial``
        and ``socketcan`` serialise it), so re-filling it afterwards changes nothing sent.
        """
        data = msg.data
        data[:] = self._word(values).to_bytes(self.length, "little")  # same length: in place
        self._seal(data)
        return msg

    def _word(self, values: tuple[float, ...]) -> int:
        """The payload as an integer (CRC byte 0), with the next alive counter."""
        if len(values) != len(self._fields):
            raise ValueError(f"{self.name}: expected {len(self._fields)} values")
        word = self._counter << 8
        isfinite = math.isfinite
        for phys, (start, mask, scale, offset, lo, hi, rlo, rhi) in zip(
            values, self._fields, strict=True
        ):
            if not isfinite(phys):
                raise ValueError(f"{self.name}: non-finite value {phys!r}")
            if phys < lo:
                phys = lo
            elif phys > hi:
                phys = hi
            raw = round((phys - offset) / scale)
            if raw < rlo:
                raw = rlo
            elif raw > rhi:
                raw = rhi
            word |= (raw & mask) << start
        self._counter = (self._counter + 1) & 0xF
        return word

    def _seal(self, payload: bytearray) -> None:
        """Write the CRC into byte 0."""
        payload[0] = _payload_crc(self._crc_seed, payload)


class FrameDecoder:
    """Decoder for a fixed set of messages (the loop's inputs).

    ``decode(msg)`` returns ``None`` for any other ID *without decoding it*, so unneeded
    frames cost one dict look-up. E2E length/CRC failures raise :class:`E2EError`.
    ``decode_into(msg)`` is the same without a new dict per frame: it writes into one list
    per message, preallocated here (``AliveCounter`` at 0, then the signals in DBC order;
    :meth:`index` gives a signal's position).
    """

    __slots__ = ("_by_id", "_slots", "ids", "names")

    def __init__(self, layouts: Iterable[FrameLayout]) -> None:
        self._by_id = {lay.frame_id: lay for lay in layouts}
        self.ids = frozenset(self._by_id)
        self.names = tuple(lay.name for lay in self._by_id.values())
        self._slots = {fid: (lay, [0] * len(lay.value_names)) for fid, lay in self._by_id.items()}

    def index(self, name: str, signal: str) -> int:
        """Position of ``signal`` of message ``name`` in the list of :meth:`decode_into`."""
        for lay in self._by_id.values():
            if lay.name == name:
                if signal in lay.value_names:
                    return lay.value_names.index(signal)
                raise KeyError(f"{name}: no signal {signal!r}")
        raise KeyError(f"decoder has no message {name!r}")

    def decode(self, msg: can.Message) -> tuple[str, dict[str, float]] | None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        layout = self._by_id.get(msg.arbitration_id)
        if layout is None:
            return None
        data = msg.data
        _check(layout, data)
        return layout.name, _unpack(layout, data)

    def decode_into(self, msg: can.Message) -> list | None:
        """The message's value list, overwritten with this frame; None for another ID.

        The list is reused by the next frame of the same message: copy what must last.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        slot = self._slots.get(msg.arbitration_id)
        if slot is None:
            return None
        layout, out = slot
        data = msg.data
        _check(layout, data)
        _unpack_into(layout, data, out)
        return out


class CounterMonitor:
    """Alive-counter supervision per message name (AUTOSAR-style delta check).

    With ``delta = (counter - last) mod 16``:

    * the first frame after construction or :meth:`reset` is accepted;
    * ``delta == 0`` (repeated frame, e.g. a stuck sender) is an error;
    * ``1 <= delta <= max_delta`` is accepted; ``delta - 1`` frames were lost (counted in
      :attr:`lost`). The default ``max_delta = 2`` tolerates one lost frame, which the
      sensor timeout (3 cycle times) would not catch either;
    * ``delta > max_delta`` (too many lost, or out of order) is an error.

    After an error the monitor re-synchronises on the new value, so one discontinuity gives
    one error, not an error storm; but after a jump the next frame is not accepted yet, even
    as a valid successor: it only confirms the new sequence (counted in :attr:`resyncs`),
    and the one after it is accepted. So a jump costs two frames, and a sender replaying two
    stored frames (counters 7, 8, 7, 8, …: every 8 → 7 is a jump) never gets a frame through
    (before, every second one was accepted). A repeat (a duplicated frame) costs that frame
    only. Call :meth:`reset` after a timeout of that message.
    """

    def __init__(self, max_delta: int = 2) -> None:
        if not 1 <= max_delta <= COUNTER_MODULO - 1:
            raise ValueError(f"max_delta must be in [1, {COUNTER_MODULO - 1}], got {max_delta}")
        self.max_delta = max_delta
        self._last: dict[str, int] = {}
        self.repeats: dict[str, int] = {}
        self.jumps: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        self.resyncs: dict[str, int] = {}
        self._unsynced: set[str] = set()  # had an error; the next successor only confirms

    def check(self, name: str, counter: int) -> bool:
        """True if ``counter`` is an acceptable successor of the last one seen for ``name``."""
        counter = int(counter) & 0xF
        last = self._last.get(name)
        self._last[name] = counter
        if last is None:
            return True
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:  # a duplicate (double reception): the next successor is fine
            self.repeats[name] = self.repeats.get(name, 0) + 1
            return False
        if delta > self.max_delta:
            self.jumps[name] = self.jumps.get(name, 0) + 1
            self._unsynced.add(name)
            return False
        if delta > 1:
            self.lost[name] = self.lost.get(name, 0) + delta - 1
        if name in self._unsynced:  # the first successor after an error: confirms only
            self._unsynced.discard(name)
            self.resyncs[name] = self.resyncs.get(name, 0) + 1
            return False
        return True

    def require(self, name: str, counter: int) -> None:
        """As :meth:`check`, raising :class:`E2EError` ``kind="counter"`` on failure."""
        last = self._last.get(name)
        if not self.check(name, counter):
            raise E2EError(name, "counter", f"{last} -> {int(counter) & 0xF}")

    def reset(self, name: str | None = None) -> None:
        """Forget the history of ``name`` (or of every message): next frame is accepted."""
        if name is None:
            self._last.clear()
            self._unsynced.clear()
        else:
            self._last.pop(name, None)
            self._unsynced.discard(name)
