"""The service's YAML configuration (``fincontroller run --config FILE --set KEY=VALUE``).

Loading order: the defaults of the dataclasses below, the file merged over them, then the
``--set`` overrides, then validation by :func:`fincontroller.settings.from_mapping`: an
unknown key, a wrong type or a value out of range is a :class:`ConfigError` naming the
dotted key. ``can.interface``, ``can.channel`` and ``service.socket`` have no default.
Degrees, MPa, %, kn at this edge; :func:`supervision_limits` converts to SI once.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fincontroller.can.bus import BusConfig
from fincontroller.can.codec import CONTROLLER_OUTPUTS, LOOP_INPUTS, Codec
from fincontroller.control.config import ControllerConfig
from fincontroller.control.fin import FinServo
from fincontroller.controller_config import load_controller_config
from fincontroller.runtime.supervision import Limits
from fincontroller.settings import (
    ConfigError,
    apply_overrides,
    bounded,
    from_mapping,
    load_yaml,
    merge_trees,
    parse_override,
)

INTERFACES = ("socketcan", "virtual", "serial")


@dataclass(frozen=True)
class CanSection:
    interface: str = bounded(choices=INTERFACES, doc="python-can interface")
    channel: str = bounded(doc="can0, vcan0, a virtual channel name or a serial device")
    bitrate: int = bounded(1_000_000, min=10_000, max=1_000_000)
    dbc: str | None = bounded(None, doc="DBC file; default: the packaged fin_ehss.dbc")
    serial_baudrate: int = bounded(921_600, min=9600, max=12_000_000)


@dataclass(frozen=True)
class ServiceSection:
    socket: str = bounded(doc="operator socket path (finctl)")
    socket_group: str | None = bounded(None, doc="group owning the socket (mode 0660)")
    watchdog: bool = True
    status_period_s: float = bounded(0.02, min=0.001, max=1.0, doc="status snapshot period")
    can_status: bool = True  # send ControllerStatus / Diagnostics / Heartbeat frames
    log_level: str = bounded("info", choices=("debug", "info", "warning", "error"))
    log_format: str = bounded("auto", choices=("auto", "json", "console"))


@dataclass(frozen=True)
class LoopSection:
    rate_hz: int = bounded(1000, min=100, max=5000, doc="base tick (swashplate PD, valve)")
    fin_rate_hz: int = bounded(200, min=10, max=5000, doc="fin loop (TD → ESO → MPC, or PID)")
    history_ticks: int = bounded(10_000, min=100, max=10_000_000, doc="timing window")
    spin_us: int = bounded(150, min=0, max=5000, doc="busy-wait before each deadline")


MAX_CPUS = 1024  # CPU_SETSIZE of glibc: sched_setaffinity refuses larger numbers


@dataclass(frozen=True)
class RealtimeSection:
    sched_fifo_priority: int | None = bounded(None, min=1, max=99)
    cpu_affinity: list[int] | None = None
    mlockall: bool = False
    gc_freeze: bool = True
    #: refuse to run (exit 1, valve neutral) when a requested setting is not applied;
    #: false: run without it and log realtime_not_applied (development, HIL on a VM)
    required: bool = False


@dataclass(frozen=True)
class FollowUpSection:
    band_deg: float = bounded(3.0, min=0.1, max=20.0)
    warning_s: float = bounded(1.0, min=0.01, max=60.0)
    trip_s: float = bounded(3.0, min=0.01, max=120.0)


@dataclass(frozen=True)
class HpuLimits:
    pressure_warning_mpa: float = bounded(14.5, min=0.0, max=40.0)
    pressure_trip_mpa: float = bounded(15.5, min=0.0, max=40.0)
    charge_warning_mpa: float = bounded(1.2, min=0.0, max=5.0)
    charge_trip_mpa: float = bounded(0.8, min=0.0, max=5.0)
    oil_temperature_warning_c: float = bounded(60.0, min=-40.0, max=150.0)
    oil_temperature_trip_c: float = bounded(70.0, min=-40.0, max=150.0)
    oil_level_warning_pct: float = bounded(30.0, min=0.0, max=100.0)
    oil_level_trip_pct: float = bounded(15.0, min=0.0, max=100.0)


@dataclass(frozen=True)
class SupervisionSection:
    sensor_timeout_cycles: float = bounded(
        2.0,
        min=1.5,
        max=500.0,
        doc="timeout = k × DBC cycle time; production keeps k ≤ 2 (detection ≤ 3 cycles), "
        "HIL over ptys on a shared VM needs more (deploy/hil.yaml)",
    )
    startup_grace_s: float = bounded(1.0, min=0.01, max=60.0)
    e2e_trip_consecutive: int = bounded(3, min=1, max=100)
    e2e_window_frames: int = bounded(
        20, min=1, max=256, doc="of each sensor's last frames, e2e_trip_in_window bad ones trip"
    )
    e2e_trip_in_window: int = bounded(5, min=1, max=256)
    fin_range_deg: float = bounded(47.0, min=1.0, max=60.0)
    swash_range_deg: float = bounded(
        33.0,
        min=1.0,
        max=45.0,
        doc="a swashplate sample beyond ±this is dropped and counted (implausible_samples); "
        "if they persist, swash_sensor_timeout trips",
    )
    fin_rate_limit_deg_s: float = bounded(150.0, min=1.0, max=10_000.0)
    out_of_range_consecutive: int = bounded(3, min=1, max=100)
    over_travel_deg: float = bounded(44.0, min=1.0, max=60.0)
    mechanical_stop_deg: float = bounded(
        45.0, min=1.0, max=45.0, doc="the fin's mechanical stop (design: rocker at ±45°)"
    )
    follow_up: FollowUpSection = field(default_factory=FollowUpSection)
    hpu: HpuLimits = field(default_factory=HpuLimits)
    solver_trip_streak: int = bounded(5, min=1, max=10_000)
    overrun_trip_streak: int = bounded(5, min=1, max=10_000)
    bus_trip_s: float = bounded(0.1, min=0.0, max=10.0)
    warning_hold_s: float = bounded(2.0, min=0.0, max=600.0, doc="status lists recent warnings")
    safe_state: str = bounded(
        "valve_neutral",
        choices=("valve_neutral", "swash_zero"),
        doc="STANDBY/FAULT output: valve neutral (0 A), or swashplate PD to 0° (docs/operator.md)",
    )


@dataclass(frozen=True)
class ControllerSection:
    name: str = bounded("pid1", doc="pid1, pid2, mpc, or a site file's own PID preset")
    config: str | None = bounded(
        None, doc="site controller YAML, laid over the packaged controller.yaml key by key"
    )
    overrides: list[str] = field(default_factory=list)  # KEY=VALUE on the controller YAML


@dataclass(frozen=True)
class SpeedLimitPoint:
    speed_kn: float = bounded(min=0.0, max=40.0)
    limit_deg: float = bounded(min=0.0, max=43.0)


def _default_speed_limit() -> list[SpeedLimitPoint]:
    """Placeholder table: 30° up to 14 kn, then constant lift (∝ v²·α) from 22° at 18 kn.

    Set it from the fin's structural rating on a real installation.
    """
    pts = ((0.0, 30.0), (14.0, 30.0), (18.0, 22.0), (24.0, 12.4), (30.0, 8.0))
    return [SpeedLimitPoint(v, a) for v, a in pts]


@dataclass(frozen=True)
class ModesSection:
    initial_authority: str = bounded("remote", choices=("local", "remote"))
    ccu_timeout_s: float = bounded(0.1, min=0.01, max=10.0, doc="CCU command considered lost")
    # |fin| limit vs ship speed, linear between the points, held beyond the ends
    conventional_speed_limit: list[SpeedLimitPoint] = field(default_factory=_default_speed_limit)
    zero_speed_max_kn: float = bounded(3.0, min=0.0, max=40.0)
    zero_speed_limit_deg: float = bounded(43.0, min=1.0, max=43.0)
    local_limit_deg: float = bounded(43.0, min=1.0, max=43.0)


@dataclass(frozen=True)
class ServiceConfig:
    can: CanSection
    service: ServiceSection
    loop: LoopSection = field(default_factory=LoopSection)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)
    supervision: SupervisionSection = field(default_factory=SupervisionSection)
    controller: ControllerSection = field(default_factory=ControllerSection)
    modes: ModesSection = field(default_factory=ModesSection)

    @property
    def base_tick_s(self) -> float:
        return 1.0 / self.loop.rate_hz

    @property
    def fin_decimation(self) -> int:
        return self.loop.rate_hz // self.loop.fin_rate_hz


# --- loading --------------------------------------------------------------------------------


def _defaults(cls: type) -> dict[str, Any]:
    """The tree of defaults of dataclass ``cls`` (required fields left out)."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
            out[f.name] = _plain(value)
        elif dataclasses.is_dataclass(hints[f.name]):
            out[f.name] = _defaults(hints[f.name])
    return out


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)  # type: ignore[arg-type]
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def config_tree(path: str | Path | None, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """Defaults ← file ← overrides, as a plain tree (not validated)."""
    tree = _defaults(ServiceConfig)
    if path is not None:
        tree = merge_trees(tree, load_yaml(path))
    return apply_overrides(tree, overrides)


def load_service_config(path: str | Path | None, overrides: Iterable[str] = ()) -> ServiceConfig:
    """Read, override and validate; every error is a ConfigError naming the dotted key."""
    cfg = from_mapping(ServiceConfig, config_tree(path, overrides))
    validate(cfg)
    return cfg


def service_config_from(tree: dict[str, Any], overrides: Iterable[str] = ()) -> ServiceConfig:
    """As :func:`load_service_config` from an in-memory tree merged over the defaults."""
    full = apply_overrides(merge_trees(_defaults(ServiceConfig), tree), overrides)
    cfg = from_mapping(ServiceConfig, full)
    validate(cfg)
    return cfg


IFNAMSIZ = 16  # Linux network interface names: at most 15 bytes and the NUL
UNIX_PATH_MAX = 108  # sun_path of sockaddr_un: at most 107 bytes and the NUL


def _check_names(cfg: ServiceConfig) -> None:
    """The CAN channel and the operator socket: names the kernel will take."""
    ch = cfg.can.channel
    if not ch.strip() or ch != ch.strip():
        raise ConfigError(f"can.channel: {ch!r} is blank or has surrounding whitespace")
    if cfg.can.interface == "socketcan":
        name = ch.encode()
        if len(name) >= IFNAMSIZ or "/" in ch or any(c.isspace() for c in ch) or ch in (".", ".."):
            raise ConfigError(
                f"can.channel: {ch!r} is not a network interface name (socketcan: e.g. can0, "
                f"at most {IFNAMSIZ - 1} bytes, no '/'; a tty path needs can.interface=serial)"
            )
    sock = cfg.service.socket
    if "\0" in sock:  # the kernel would cut the path there (and Path() refuses it)
        raise ConfigError(f"service.socket: {sock!r} contains a NUL character")
    if not sock.startswith("/") or sock != sock.strip():
        raise ConfigError(
            f"service.socket: {sock!r} must be an absolute path (the daemon's working "
            "directory under systemd is /, finctl's default is /run/fincontroller/control.sock)"
        )
    n = len(os.fsencode(sock))
    if n >= UNIX_PATH_MAX:
        raise ConfigError(
            f"service.socket: the path is {n} bytes; a Unix socket path takes at most "
            f"{UNIX_PATH_MAX - 1}"
        )
    group = cfg.service.socket_group
    if group is not None and (not group.strip() or group != group.strip()):
        raise ConfigError(f"service.socket_group: {group!r} is blank or has surrounding whitespace")
    if group is not None and "\0" in group:  # getgrnam() would raise ValueError
        raise ConfigError(f"service.socket_group: {group!r} contains a NUL character")


def validate(cfg: ServiceConfig) -> None:
    """Cross-field checks that a single field's range cannot express."""
    _check_names(cfg)
    lp = cfg.loop
    if lp.fin_rate_hz > lp.rate_hz or lp.rate_hz % lp.fin_rate_hz:
        raise ConfigError(
            f"loop.fin_rate_hz: {lp.fin_rate_hz} must divide loop.rate_hz ({lp.rate_hz})"
        )
    if cfg.realtime.cpu_affinity is not None:
        if not cfg.realtime.cpu_affinity:
            raise ConfigError(
                "realtime.cpu_affinity: an empty list pins to no CPU; leave the key out (or "
                "null) to keep the process's own affinity"
            )
        for i, cpu in enumerate(cfg.realtime.cpu_affinity):
            if not 0 <= cpu < MAX_CPUS:
                raise ConfigError(
                    f"realtime.cpu_affinity[{i}]: {cpu} is not a CPU number (0..{MAX_CPUS - 1})"
                )
    sv = cfg.supervision
    if sv.e2e_trip_in_window > sv.e2e_window_frames:  # could never trip
        raise ConfigError(
            f"supervision.e2e_trip_in_window: {sv.e2e_trip_in_window} must not exceed "
            f"supervision.e2e_window_frames ({sv.e2e_window_frames})"
        )
    fu = cfg.supervision.follow_up
    if fu.trip_s < fu.warning_s:
        raise ConfigError(
            f"supervision.follow_up.trip_s: {fu.trip_s} must be >= warning_s ({fu.warning_s})"
        )
    h = cfg.supervision.hpu
    for key, warn, trip, high in (
        ("pressure_trip_mpa", h.pressure_warning_mpa, h.pressure_trip_mpa, True),
        ("charge_trip_mpa", h.charge_warning_mpa, h.charge_trip_mpa, False),
        ("oil_temperature_trip_c", h.oil_temperature_warning_c, h.oil_temperature_trip_c, True),
        ("oil_level_trip_pct", h.oil_level_warning_pct, h.oil_level_trip_pct, False),
    ):
        if (trip < warn) if high else (trip > warn):
            raise ConfigError(
                f"supervision.hpu.{key}: {trip:g} must be {'>=' if high else '<='} "
                f"the warning level {warn:g}"
            )
    pts = cfg.modes.conventional_speed_limit
    if not pts:
        raise ConfigError("modes.conventional_speed_limit: needs at least one point")
    for i in range(1, len(pts)):
        if pts[i].speed_kn <= pts[i - 1].speed_kn:
            raise ConfigError(
                f"modes.conventional_speed_limit[{i}].speed_kn: speeds must increase "
                f"({pts[i].speed_kn:g} after {pts[i - 1].speed_kn:g})"
            )
    _check_zero_speed_load(cfg)
    travel = cfg.supervision.over_travel_deg
    stop = cfg.supervision.mechanical_stop_deg
    if travel >= stop:  # the fin cannot pass its stop: the over_travel trip could never fire
        raise ConfigError(
            f"supervision.over_travel_deg: {travel:g} must be below "
            f"supervision.mechanical_stop_deg ({stop:g})"
        )
    if cfg.supervision.fin_range_deg <= travel:  # a reading beyond the travel is still plausible
        raise ConfigError(
            f"supervision.fin_range_deg: {cfg.supervision.fin_range_deg:g} must be above "
            f"supervision.over_travel_deg ({travel:g})"
        )
    for key, value in _mode_limits(cfg):
        if value >= travel:  # an accepted command would trip over_travel on arrival
            raise ConfigError(
                f"{key}: {value:g} must be below supervision.over_travel_deg ({travel:g})"
            )
    if cfg.controller.config is not None and not Path(cfg.controller.config).is_file():
        raise ConfigError(f"controller.config: no such file: {cfg.controller.config}")
    if cfg.can.dbc is not None and not Path(cfg.can.dbc).is_file():
        raise ConfigError(f"can.dbc: no such file: {cfg.can.dbc}")


def _check_zero_speed_load(cfg: ServiceConfig) -> None:
    """ZERO_SPEED may not load the fin beyond what the speed-limit table rates.

    ZERO_SPEED commands up to ``zero_speed_limit_deg`` at any speed up to
    ``zero_speed_max_kn``; the fin's lift grows as v²·α (eq. 14). Its highest load,
    limit·v_max², must not exceed the highest the conventional table allows at one of its
    points, max(limit_i·v_i²): at 25 kn and 43° it would be 3.4 × the default table's.
    """
    m = cfg.modes
    pts = m.conventional_speed_limit
    rated = max(p.limit_deg * p.speed_kn**2 for p in pts)
    load = m.zero_speed_limit_deg * m.zero_speed_max_kn**2
    if load > 0.0 and rated == 0.0:
        raise ConfigError(
            "modes.conventional_speed_limit: no point above 0 kn rates the fin's load, so "
            f"ZERO_SPEED up to modes.zero_speed_max_kn ({m.zero_speed_max_kn:g} kn) cannot be "
            "checked against it; give the rated limit at a speed (e.g. the design speed)"
        )
    if load > rated:
        top = max(pts, key=lambda p: p.limit_deg * p.speed_kn**2)
        v_ok = math.sqrt(rated / m.zero_speed_limit_deg)
        raise ConfigError(
            f"modes.zero_speed_max_kn: {m.zero_speed_max_kn:g} kn at the zero-speed limit "
            f"{m.zero_speed_limit_deg:g}° loads the fin (lift ∝ v²·α) beyond the highest "
            f"rating of modes.conventional_speed_limit ({top.limit_deg:g}° at "
            f"{top.speed_kn:g} kn); at most {v_ok:.1f} kn"
        )


def check_host(cfg: ServiceConfig) -> None:
    """What the configuration names on this machine and must exist here: the socket's group.

    Not part of :func:`validate`, so that a target's configuration can be loaded and checked
    elsewhere: start-up refuses a failure of it (exit 2), ``--check`` reports it as a warning.
    """
    group = cfg.service.socket_group
    if group is not None:
        import grp

        try:
            grp.getgrnam(group)
        except KeyError:
            raise ConfigError(
                f"service.socket_group: no such group on this machine: {group!r}"
            ) from None


def _check_loop_periods_not_set(cfg: ServiceConfig) -> None:
    """The loop's rates set the controller's periods: a site controller file or override
    that sets another ``fin_loop_period_s`` / ``base_tick_s`` is refused (before, it was
    replaced without a word, so an edited period looked as if it had taken effect)."""
    imposed = {"base_tick_s": cfg.base_tick_s, "fin_loop_period_s": 1.0 / cfg.loop.fin_rate_hz}
    given: list[tuple[str, str, Any]] = []
    if cfg.controller.config is not None:
        tree = load_yaml(cfg.controller.config)
        given += [(f"{cfg.controller.config}: {k}", k, tree[k]) for k in imposed if k in tree]
    for text in cfg.controller.overrides:
        key, value = parse_override(text)
        if key in imposed:
            given.append((f"overrides: {key}", key, value))  # under "controller: " (the caller)
    for where, key, value in given:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (ok and math.isclose(value, imposed[key], rel_tol=1e-9)):
            raise ConfigError(
                f"{where}: {value!r} differs from the loop's {imposed[key]:g} s; the periods "
                "come from loop.rate_hz and loop.fin_rate_hz (leave the key out)"
            )


def controller_config(cfg: ServiceConfig) -> ControllerConfig:
    """The controller's config, with the loop rates of the service config imposed on it."""
    overrides = [
        *cfg.controller.overrides,
        f"base_tick_s={cfg.base_tick_s!r}",
        f"fin_loop_period_s={1.0 / cfg.loop.fin_rate_hz!r}",
    ]
    try:
        _check_loop_periods_not_set(cfg)
        ccfg = load_controller_config(cfg.controller.config, overrides)
    except ConfigError as exc:
        raise ConfigError(f"controller: {exc}") from exc
    from fincontroller.control.registry import available_controllers

    _check_mode_limits(cfg, ccfg)
    if cfg.controller.name not in available_controllers(ccfg):
        known = ", ".join(available_controllers(ccfg))
        raise ConfigError(
            f"controller.name: {cfg.controller.name!r} is not available in this build "
            f"(available: {known})"
        )
    return ccfg


def _mode_limits(cfg: ServiceConfig) -> list[tuple[str, float]]:
    """Every |fin command| limit of the modes [deg], with its dotted key."""
    m = cfg.modes
    limits = [
        ("modes.local_limit_deg", m.local_limit_deg),
        ("modes.zero_speed_limit_deg", m.zero_speed_limit_deg),
    ]
    limits += [
        (f"modes.conventional_speed_limit[{i}].limit_deg", p.limit_deg)
        for i, p in enumerate(m.conventional_speed_limit)
    ]
    return limits


def _check_mode_limits(cfg: ServiceConfig, ccfg: ControllerConfig) -> None:
    """No mode may command beyond the controller's ``fin_limit_deg``.

    The MPC law clips its command there while the loop's follow-up check compares the fin
    with the mode's (larger) command: an accepted set-point would end in a follow_up trip.
    """
    fin_lim = ccfg.fin_limit_deg
    for key, value in _mode_limits(cfg):
        if value > fin_lim:
            raise ConfigError(
                f"{key}: {value:g} exceeds the controller's fin_limit_deg ({fin_lim:g})"
            )
    swash = cfg.supervision.swash_range_deg
    if swash <= ccfg.swash_limit_deg:  # the set-points' own range would be dropped
        raise ConfigError(
            f"supervision.swash_range_deg: {swash:g} must be above the controller's "
            f"swash_limit_deg ({ccfg.swash_limit_deg:g})"
        )


def fin_servo(cfg: ServiceConfig, ccfg: ControllerConfig) -> FinServo:
    """The fin servo of ``controller.name``, built as part of validation.

    Values the control core refuses although each is in its range (ESO gains not Hurwitz or
    not stable at Ts, a Riccati weight that does not stabilise, …) are a ConfigError like any
    other bad value, so ``--check`` finds them and start-up exits 2 before touching the bus.
    """
    from fincontroller.control.registry import build_fin_servo

    try:
        return build_fin_servo(cfg.controller.name, ccfg)
    except ValueError as exc:
        raise ConfigError(f"controller: {exc}") from exc


def can_codec(cfg: ServiceConfig) -> Codec:
    """The codec of ``can.dbc`` (default: the packaged DBC), checked as part of validation.

    The file must parse, and every frame the loop reads or sends must be there with the
    packaged DBC's signals in the same order (the loop's encoders pack positionally and it
    reads signals by name); otherwise a ConfigError naming ``can.dbc``.
    """
    try:
        codec = Codec(cfg.can.dbc)
    except Exception as exc:  # cantools' parse errors, and the codec's own ValueErrors
        raise ConfigError(f"can.dbc: {cfg.can.dbc}: {exc}") from exc
    if cfg.can.dbc is not None:
        _check_site_dbc(cfg.can.dbc, codec)
    _check_ccu_timeout(cfg, codec)
    _check_hpu_levels(cfg, codec)
    _check_valve_cycle(cfg, codec)
    return codec


def _check_site_dbc(path: str, codec: Codec) -> None:
    """A site DBC has every frame the loop reads or sends, with the packaged DBC's signals
    in the same order and units (scaling may differ: the loop uses physical values)."""
    ref = Codec()
    for name in (*LOOP_INPUTS, *CONTROLLER_OUTPUTS):
        if name not in codec.layouts:
            raise ConfigError(f"can.dbc: {path}: no message {name}")
        got, want = codec.layouts[name].signal_names, ref.layouts[name].signal_names
        if got != want:
            raise ConfigError(
                f"can.dbc: {path}: {name} has signals {', '.join(got)}; "
                f"the loop needs {', '.join(want)}"
            )
        # scaling may differ (the loop uses physical values); the unit it converts from not
        for sig, ref_sig in zip(
            codec.layouts[name].signals, ref.layouts[name].signals, strict=True
        ):
            if sig.unit != ref_sig.unit:
                raise ConfigError(
                    f"can.dbc: {path}: {name}.{sig.name} is in {sig.unit!r}; "
                    f"the loop needs {ref_sig.unit!r}"
                )


def _check_valve_cycle(cfg: ServiceConfig, codec: Codec) -> None:
    """ValveCommand goes out every base tick: a tick longer than its DBC cycle
    (GenMsgCycleTime) would have the valve driver take the command for lost between two
    frames. Before, ``loop.rate_hz: 250`` sent it every 4 ms against the DBC's 1 ms."""
    cycle = codec.cycle_time_s("ValveCommand")
    tick = 1.0 / cfg.loop.rate_hz
    if tick > cycle * (1.0 + 1e-9):
        raise ConfigError(
            f"loop.rate_hz: {cfg.loop.rate_hz} Hz sends ValveCommand every {tick * 1e3:g} ms, "
            f"longer than its DBC cycle ({cycle * 1e3:g} ms, GenMsgCycleTime): raise the "
            "rate, or change the cycle in the DBC together with the valve driver's timeout"
        )


def _check_ccu_timeout(cfg: ServiceConfig, codec: Codec) -> None:
    """The CCU timeout spans at least 1.5 of its frame's DBC cycles, as the sensor timeouts
    do (``supervision.sensor_timeout_cycles`` ≥ 1.5): at one cycle, one CCU frame a little
    late would drop CONVENTIONAL to PARK."""
    cycle = codec.cycle_time_s("CcuCommand")
    if cfg.modes.ccu_timeout_s < 1.5 * cycle:
        raise ConfigError(
            f"modes.ccu_timeout_s: {cfg.modes.ccu_timeout_s:g} s must be at least 1.5 "
            f"CcuCommand cycles of the DBC ({1.5 * cycle:g} s)"
        )


def _check_hpu_levels(cfg: ServiceConfig, codec: Codec) -> None:
    """Every HPU warning and trip level can be reached by the signal the DBC defines: a
    high level below the signal's maximum, a low level above its minimum (a trip is
    ``value > level`` or ``value < level``). At the range's end it could never fire, and the
    fault would be switched off without a word (e.g. ``charge_trip_mpa: 0``)."""
    h = cfg.supervision.hpu
    signals = {s.name: s for s in codec.layouts["HpuStatus"].signals}
    for key, signal, value, high in (
        ("pressure_warning_mpa", "LinePressureA", h.pressure_warning_mpa, True),
        ("pressure_trip_mpa", "LinePressureA", h.pressure_trip_mpa, True),
        ("charge_warning_mpa", "ChargePressure", h.charge_warning_mpa, False),
        ("charge_trip_mpa", "ChargePressure", h.charge_trip_mpa, False),
        ("oil_temperature_warning_c", "OilTemperature", h.oil_temperature_warning_c, True),
        ("oil_temperature_trip_c", "OilTemperature", h.oil_temperature_trip_c, True),
        ("oil_level_warning_pct", "OilLevel", h.oil_level_warning_pct, False),
        ("oil_level_trip_pct", "OilLevel", h.oil_level_trip_pct, False),
    ):
        sig = signals[signal]
        end = sig.maximum if high else sig.minimum
        if (value >= end) if high else (value <= end):
            raise ConfigError(
                f"supervision.hpu.{key}: {value:g} can never be reached: HpuStatus.{signal} "
                f"{'ends' if high else 'starts'} at {end:g} (DBC); a "
                f"{'high' if high else 'low'} level must be "
                f"{'below' if high else 'above'} it"
            )


def bus_config(cfg: ServiceConfig) -> BusConfig:
    """The :class:`BusConfig` of the CAN section (the bus module's own defaults otherwise)."""
    c = cfg.can
    return BusConfig(
        interface=c.interface,
        channel=c.channel,
        bitrate=c.bitrate,
        serial_baudrate=c.serial_baudrate,
    )


def speed_limit_rad(points: list[SpeedLimitPoint], speed_kn: float) -> float:
    """The CONVENTIONAL-mode |fin| limit [rad] at ``speed_kn``: linear, held at the ends."""
    if speed_kn <= points[0].speed_kn or len(points) == 1:
        return math.radians(points[0].limit_deg)
    for a, b in itertools.pairwise(points):
        if speed_kn <= b.speed_kn:
            w = (speed_kn - a.speed_kn) / (b.speed_kn - a.speed_kn)
            return math.radians(a.limit_deg + w * (b.limit_deg - a.limit_deg))
    return math.radians(points[-1].limit_deg)


def supervision_limits(cfg: ServiceConfig, cycle_time_s: Callable[[str], float]) -> Limits:
    """Supervisor thresholds in SI; timeouts are k × the DBC cycle time of each frame."""
    s = cfg.supervision
    k = s.sensor_timeout_cycles
    h = s.hpu
    return Limits(
        fin_timeout_s=k * cycle_time_s("FinAngleSensor"),
        swash_timeout_s=k * cycle_time_s("SwashAngleSensor"),
        hpu_timeout_s=k * cycle_time_s("HpuStatus"),
        startup_grace_s=s.startup_grace_s,
        e2e_trip_consecutive=s.e2e_trip_consecutive,
        e2e_window_frames=s.e2e_window_frames,
        e2e_trip_in_window=s.e2e_trip_in_window,
        fin_range_rad=math.radians(s.fin_range_deg),
        swash_range_rad=math.radians(s.swash_range_deg),
        fin_rate_limit_rad_s=math.radians(s.fin_rate_limit_deg_s),
        fin_sample_period_s=cycle_time_s("FinAngleSensor"),
        out_of_range_consecutive=s.out_of_range_consecutive,
        over_travel_rad=math.radians(s.over_travel_deg),
        follow_up_band_rad=math.radians(s.follow_up.band_deg),
        follow_up_warning_s=s.follow_up.warning_s,
        follow_up_trip_s=s.follow_up.trip_s,
        pressure_warning_pa=h.pressure_warning_mpa * 1e6,
        pressure_trip_pa=h.pressure_trip_mpa * 1e6,
        charge_warning_pa=h.charge_warning_mpa * 1e6,
        charge_trip_pa=h.charge_trip_mpa * 1e6,
        oil_temp_warning_c=h.oil_temperature_warning_c,
        oil_temp_trip_c=h.oil_temperature_trip_c,
        oil_level_warning=h.oil_level_warning_pct / 100.0,
        oil_level_trip=h.oil_level_trip_pct / 100.0,
        solver_trip_streak=s.solver_trip_streak,
        overrun_trip_streak=s.overrun_trip_streak,
        bus_trip_s=s.bus_trip_s,
    )
