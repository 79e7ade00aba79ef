"""Service configuration: defaults, overrides, and errors that name the dotted key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fincontroller.service_config import (
    check_host,
    controller_config,
    load_service_config,
    speed_limit_rad,
    supervision_limits,
)
from fincontroller.settings import ConfigError

REPO = Path(__file__).resolve().parents[2]
MINIMAL = "can: {interface: virtual, channel: t}\nservice: {socket: /tmp/fc-test.sock}\n"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "svc.yaml"
    p.write_text(text)
    return p


def test_minimal_file_gets_defaults(tmp_path: Path) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL))
    assert cfg.can.interface == "virtual" and cfg.can.bitrate == 1_000_000
    assert cfg.loop.rate_hz == 1000 and cfg.fin_decimation == 5
    assert cfg.supervision.startup_grace_s == 1.0
    assert cfg.controller.name == "pid1"


def test_override_of_a_defaulted_key(tmp_path: Path) -> None:
    cfg = load_service_config(
        write(tmp_path, MINIMAL),
        ["realtime.mlockall=true", "loop.fin_rate_hz=100", "can.channel=other"],
    )
    assert cfg.realtime.mlockall is True
    assert cfg.fin_decimation == 10
    assert cfg.can.channel == "other"


@pytest.mark.parametrize(
    ("text", "overrides", "needle"),
    [
        ("service: {socket: /x}\n", [], "can.interface: required key is missing"),
        ("can: {interface: virtual}\nservice: {socket: /x}\n", [], "can.channel: required"),
        ("can: {interface: virtual, channel: t}\n", [], "service.socket: required"),
        (MINIMAL, ["can.interface=udp_multicast"], "can.interface: expected one of"),
        # names the kernel would refuse only at start-up, or never (a blank channel)
        (MINIMAL, ["can.channel=''"], "can.channel: '' is blank"),
        (MINIMAL, ["can.channel=' can0'"], "can.channel: ' can0' is blank or has surrounding"),
        (
            MINIMAL,
            ["can.interface=socketcan", "can.channel=/dev/ttyUSB0"],
            "can.channel: '/dev/ttyUSB0' is not a network interface name",
        ),
        (
            MINIMAL,
            ["can.interface=socketcan", "can.channel=can_bus_of_fin_1"],  # 16 bytes
            "can.channel: 'can_bus_of_fin_1' is not a network interface name",
        ),
        (MINIMAL, ["service.socket=ctl.sock"], "service.socket: 'ctl.sock' must be an absolute"),
        (MINIMAL, ["service.socket=/" + "s" * 107], "service.socket: the path is 108 bytes"),
        (MINIMAL, ["service.socket_group=''"], "service.socket_group: '' is blank"),
        (MINIMAL, ["loop.rate_hz=fast"], "loop.rate_hz: expected an integer"),
        (MINIMAL, ["loop.rate_hz=50"], "loop.rate_hz: 50 is outside the range [100, 5000]"),
        (MINIMAL, ["loop.fin_rate_hz=300"], "loop.fin_rate_hz: 300 must divide"),
        (MINIMAL, ["realtime.sched_fifo_priority=120"], "realtime.sched_fifo_priority: 120"),
        (MINIMAL, ["supervision.startup_grace_s=-1"], "supervision.startup_grace_s"),
        (MINIMAL, ["supervision.sensor_timeout_cycles=600"], "supervision.sensor_timeout_cycles"),
        (MINIMAL, ["supervision.hpu.charge_trip_mpa=2.0"], "supervision.hpu.charge_trip_mpa"),
        (MINIMAL, ["supervision.follow_up.trip_s=0.5"], "supervision.follow_up.trip_s"),
        (MINIMAL + "x: 1\nx: 2\n", [], "line 4: key 'x' is given twice in one mapping"),
        (MINIMAL, ['service.socket="/tmp/a\\0b"'], "service.socket: '/tmp/a\\x00b' contains a NUL"),
        (MINIMAL, ["realtime.cpu_affinity=[]"], "realtime.cpu_affinity: an empty list"),
        (
            MINIMAL,
            ['service.socket_group="a\\0b"'],
            "service.socket_group: 'a\\x00b' contains a NUL",
        ),
        (
            MINIMAL,
            ["supervision.e2e_window_frames=4"],
            "supervision.e2e_trip_in_window: 5 must not exceed supervision.e2e_window_frames (4)",
        ),
        (MINIMAL, ["controller.config=/nonexistent.yaml"], "controller.config: no such file"),
        (MINIMAL, ["service.watchdog=maybe"], "service.watchdog: expected true or false"),
        (MINIMAL, ["service.nonsense=1"], "service.nonsense: unknown key"),
        (MINIMAL + "bogus: 1\n", [], "bogus: unknown key"),
        (MINIMAL, ["realtime.cpu_affinity=[-1]"], "realtime.cpu_affinity[0]"),
        (MINIMAL, ["realtime.cpu_affinity=[0, 100000000000000000000]"], "realtime.cpu_affinity[1]"),
        # a plausibility limit at or inside the over-travel limit: readings of a fin that is
        # still inside its travel would trip fin_out_of_range
        (MINIMAL, ["supervision.fin_range_deg=44"], "supervision.fin_range_deg: 44 must be above"),
        # beyond the stop the fin cannot go: the over_travel trip could never fire
        (
            MINIMAL,
            ["supervision.over_travel_deg=50", "supervision.fin_range_deg=55"],
            "supervision.over_travel_deg: 50 must be below supervision.mechanical_stop_deg (45)",
        ),
        (
            MINIMAL
            + "modes:\n  conventional_speed_limit:\n"
            + "    - {speed_kn: 10, limit_deg: 20}\n    - {speed_kn: 5, limit_deg: 10}\n",
            [],
            "modes.conventional_speed_limit[1].speed_kn: speeds must increase",
        ),
        # ZERO_SPEED at 43° up to 25 kn: 3.4 × the lift the default table rates (7 200 °·kn²)
        (
            MINIMAL,
            ["modes.zero_speed_max_kn=25"],
            "modes.zero_speed_max_kn: 25 kn at the zero-speed limit 43° loads the fin (lift ∝ "
            "v²·α) beyond the highest rating of modes.conventional_speed_limit (8° at 30 kn); "
            "at most 12.9 kn",
        ),
        # the design's stop is at ±45°: a larger one would let over_travel sit beyond it
        (
            MINIMAL,
            ["supervision.mechanical_stop_deg=60"],
            "supervision.mechanical_stop_deg: 60.0 is outside the range [1, 45]",
        ),
        (
            MINIMAL + "modes:\n  conventional_speed_limit:\n    - {speed_kn: 10, limit_deg: 50}\n",
            [],
            "modes.conventional_speed_limit[0].limit_deg: 50.0 is outside the range [0, 43]",
        ),
    ],
)
def test_errors_name_the_key(tmp_path: Path, text: str, overrides: list[str], needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_service_config(write(tmp_path, text), overrides)
    assert needle in str(err.value)


def test_a_file_that_is_not_utf8_is_named_with_its_line(tmp_path: Path) -> None:
    """A Latin-1 '°' in a comment: before, a UnicodeDecodeError traceback (exit 1)."""
    p = tmp_path / "svc.yaml"
    p.write_bytes(MINIMAL.encode() + "# limit 40 °\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"svc.yaml: line 3: not UTF-8 \(byte 0xB0\)"):
        load_service_config(p)
    ctl = tmp_path / "ctl.yaml"
    ctl.write_bytes("# 30 °\nmpc: {}\n".encode("latin-1"))
    cfg = load_service_config(write(tmp_path, MINIMAL), [f"controller.config={ctl}"])
    with pytest.raises(ConfigError, match=r"ctl.yaml: line 1: not UTF-8"):
        controller_config(cfg)


def test_keys_of_mixed_types_and_huge_numbers_are_config_errors(tmp_path: Path) -> None:
    """Before: a TypeError from sorting int and str keys, an OverflowError from float()."""
    with pytest.raises(ConfigError, match="1: unknown key"):
        load_service_config(write(tmp_path, MINIMAL + "1: a\nfoo: b\n"))
    huge = "1" + "0" * 400
    with pytest.raises(ConfigError, match="bus_trip_s: expected a finite number, got a number"):
        load_service_config(write(tmp_path, MINIMAL), [f"supervision.bus_trip_s={huge}"])
    digits = "1" + "0" * 5000  # beyond Python's int-from-text limit: before, a ValueError
    with pytest.raises(ConfigError, match=r"bus_trip_s: cannot parse value '1000.*5001 char"):
        load_service_config(write(tmp_path, MINIMAL), [f"supervision.bus_trip_s={digits}"])
    with pytest.raises(ConfigError, match="not valid YAML: Exceeds the limit"):
        load_service_config(write(tmp_path, MINIMAL + f"loop: {{rate_hz: {digits}}}\n"))
    with pytest.raises(ConfigError, match="unknown key 'x' under top level"):
        load_service_config(write(tmp_path, MINIMAL + "1: a\n"), ["x.y=1"])


def test_names_at_the_kernels_limits_are_accepted(tmp_path: Path) -> None:
    cfg = load_service_config(
        write(tmp_path, MINIMAL),
        ["can.interface=socketcan", "can.channel=can_bus_of_fin1", "service.socket=/" + "s" * 106],
    )
    assert cfg.can.channel == "can_bus_of_fin1" and len(cfg.service.socket) == 107
    serial = load_service_config(
        write(tmp_path, MINIMAL), ["can.interface=serial", "can.channel=/dev/ttyUSB0"]
    )
    assert serial.can.channel == "/dev/ttyUSB0"


def test_zero_speed_up_to_the_tables_rated_load_is_accepted(tmp_path: Path) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL), ["modes.zero_speed_max_kn=12.9"])
    assert cfg.modes.zero_speed_max_kn == 12.9
    one_point = (
        MINIMAL + "modes:\n  conventional_speed_limit:\n    - {speed_kn: 0, limit_deg: 30}\n"
    )
    with pytest.raises(ConfigError, match="no point above 0 kn rates the fin's load"):
        load_service_config(write(tmp_path, one_point))
    load_service_config(write(tmp_path, one_point), ["modes.zero_speed_max_kn=0"])


def test_a_ccu_timeout_of_one_dbc_cycle_is_refused(tmp_path: Path) -> None:
    """At 10 ms (the CcuCommand cycle) one CCU frame 2 ms late dropped CONVENTIONAL to PARK."""
    from fincontroller.service_config import can_codec

    for value, ok in (("0.01", False), ("0.014", False), ("0.015", True)):
        cfg = load_service_config(write(tmp_path, MINIMAL), [f"modes.ccu_timeout_s={value}"])
        if ok:
            can_codec(cfg)
            continue
        with pytest.raises(ConfigError, match=r"modes.ccu_timeout_s: .* at least 1.5 CcuCommand"):
            can_codec(cfg)


def test_a_base_tick_longer_than_the_valve_commands_dbc_cycle_is_refused(tmp_path: Path) -> None:
    """ValveCommand goes out every base tick. Before, ``loop.rate_hz: 250`` sent it every
    4 ms against its 1 ms DBC cycle (a valve driver timing it out by the DBC would trip);
    faster than the cycle is taken (more bus load, nothing lost)."""
    from fincontroller.service_config import can_codec

    for rate, fin, ok in (
        (250, 50, False),
        (750, 150, False),
        (1000, 200, True),
        (2000, 400, True),
    ):
        cfg = load_service_config(
            write(tmp_path, MINIMAL), [f"loop.rate_hz={rate}", f"loop.fin_rate_hz={fin}"]
        )
        if ok:
            can_codec(cfg)
            continue
        with pytest.raises(ConfigError, match=r"loop.rate_hz: .* longer than its DBC cycle \(1 ms"):
            can_codec(cfg)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        # (the warning levels moved too where the trip must stay on their side)
        (["charge_trip_mpa=0", "charge_warning_mpa=1"], "hpu.charge_trip_mpa: 0 can never"),
        (["oil_level_trip_pct=0", "oil_level_warning_pct=1"], "hpu.oil_level_trip_pct: 0 can"),
        (["oil_temperature_trip_c=150"], "hpu.oil_temperature_trip_c: 150 can never be reached"),
        (["pressure_trip_mpa=40"], "hpu.pressure_trip_mpa: 40 can never be reached"),
    ],
)
def test_an_hpu_level_at_the_end_of_its_dbc_range_is_refused(
    tmp_path: Path, overrides: list[str], needle: str
) -> None:
    """Before: accepted, and the trip could never fire (e.g. charge pressure below 0 MPa)."""
    from fincontroller.service_config import can_codec

    keys = [f"supervision.hpu.{o}" for o in overrides]
    cfg = load_service_config(write(tmp_path, MINIMAL), keys)
    with pytest.raises(ConfigError, match=needle):
        can_codec(cfg)


def test_a_partial_site_controller_file_keeps_the_packaged_tuning(tmp_path: Path) -> None:
    """Before: the site file replaced the packaged controller.yaml, so ``mpc: {horizon: 15}``
    alone loaded euler / setpoint / fin_loop / h0 1.0 / no swashplate lag (the dataclass
    defaults) instead of the tuned zoh / measured / base_tick / 1.5 / 10 ms."""
    from fincontroller.controller_config import load_controller_config

    site = tmp_path / "site.yaml"
    site.write_text("mpc: {horizon: 15, eso: {theta: 45.0}}\n")
    c, packaged = load_controller_config(site), load_controller_config()
    assert c.mpc.horizon == 15 and c.mpc.eso.theta == 45.0
    assert c.model == packaged.model and c.mpc.td == packaged.mpc.td
    assert c.mpc.eso.input == "measured" and c.mpc.eso.rate == "base_tick"
    assert c.mpc.eso.k == packaged.mpc.eso.k
    site.write_text("mpc: {horizn: 15}\n")  # a typo is still an unknown key
    with pytest.raises(ConfigError, match=r"mpc\.horizn: unknown key"):
        load_controller_config(site)


def test_controller_config_follows_loop_rates(tmp_path: Path) -> None:
    cfg = load_service_config(
        write(tmp_path, MINIMAL), ["loop.rate_hz=2000", "loop.fin_rate_hz=100"]
    )
    ccfg = controller_config(cfg)
    assert ccfg.base_tick_s == pytest.approx(0.0005)
    assert ccfg.fin_loop_period_s == pytest.approx(0.01)


def test_a_duplicated_section_is_refused_not_silently_replaced(tmp_path: Path) -> None:
    """Before: a second ``modes:`` at the end of a file replaced the first one whole (its
    speed table fell back to the defaults) and ``--check`` said valid."""
    text = MINIMAL + "modes:\n  zero_speed_max_kn: 5\nmodes:\n  initial_authority: local\n"
    with pytest.raises(ConfigError, match="key 'modes' is given twice in one mapping"):
        load_service_config(write(tmp_path, text))
    flow = "can: {interface: virtual, channel: a, channel: b}\nservice: {socket: /tmp/x.sock}\n"
    with pytest.raises(ConfigError, match="key 'channel' is given twice"):
        load_service_config(write(tmp_path, flow))


@pytest.mark.parametrize(
    ("site", "overrides", "needle"),
    [
        (
            "fin_loop_period_s: 0.01\n",
            [],
            "ctl.yaml: fin_loop_period_s: 0.01 differs from the loop",
        ),
        ("", ["base_tick_s=0.002"], "controller: overrides: base_tick_s: 0.002 differs"),
    ],
)
def test_a_controller_period_other_than_the_loops_is_refused(
    tmp_path: Path, site: str, overrides: list[str], needle: str
) -> None:
    """Before: the loop's rates replaced them without a word, so an edited period looked as
    if it had taken effect."""
    ctl = tmp_path / "ctl.yaml"
    ctl.write_text(site or "{}\n")
    text = MINIMAL + f"controller: {{config: {ctl}, overrides: {overrides!r}}}\n"
    cfg = load_service_config(write(tmp_path, text))
    with pytest.raises(ConfigError) as err:
        controller_config(cfg)
    assert needle in str(err.value)
    # the loop's own periods, written out, are accepted
    ctl.write_text("fin_loop_period_s: 0.005\nbase_tick_s: 0.001\n")
    assert (
        controller_config(
            load_service_config(write(tmp_path, MINIMAL + f"controller: {{config: {ctl}}}\n"))
        ).fin_loop_period_s
        == 0.005
    )


def test_a_site_pid_preset_can_be_selected_and_an_unknown_name_is_refused(
    tmp_path: Path,
) -> None:
    ctl = tmp_path / "ctl.yaml"
    ctl.write_text(
        "pid_presets:\n  pid3: {kp: 0.6, ki: 1.5, kd: 0.003, beta: 0.9, integral_limit: 0.2}\n"
    )
    cfg = load_service_config(
        write(tmp_path, MINIMAL + f"controller: {{name: pid3, config: {ctl}}}\n")
    )
    assert controller_config(cfg).pid_presets["pid3"].kp == 0.6
    ctl.write_text(
        "pid_presets:\n  mpc: {kp: 0.6, ki: 1.5, kd: 0.003, beta: 0.9, integral_limit: 0.2}\n"
    )
    cfg = load_service_config(
        write(tmp_path, MINIMAL + f"controller: {{name: mpc, config: {ctl}}}\n")
    )
    with pytest.raises(ConfigError, match=r"pid_presets\.mpc: 'mpc' names the MPC controller"):
        controller_config(cfg)  # before: the preset silently replaced the MPC
    cfg = load_service_config(write(tmp_path, MINIMAL), ["controller.name=lqr"])
    with pytest.raises(ConfigError, match=r"controller\.name: 'lqr' is not available"):
        controller_config(cfg)


def test_a_malformed_controller_override_is_named_under_controller(tmp_path: Path) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL + "controller: {overrides: [nonsense]}\n"))
    with pytest.raises(ConfigError, match=r"^controller: override 'nonsense'"):
        controller_config(cfg)


def test_controller_overrides_errors_are_prefixed(tmp_path: Path) -> None:
    cfg = load_service_config(
        write(tmp_path, MINIMAL + "controller: {overrides: ['swash_limit_deg=99']}\n")
    )
    with pytest.raises(ConfigError, match=r"controller: swash_limit_deg: 99"):
        controller_config(cfg)


def test_mode_limits_beyond_the_controller_fin_limit_are_refused(tmp_path: Path) -> None:
    """Else an accepted set-point beyond the law's fin_limit_deg ends in a follow_up trip."""
    text = MINIMAL + "controller: {overrides: ['fin_limit_deg=30']}\n"
    cfg = load_service_config(write(tmp_path, text))
    with pytest.raises(ConfigError, match=r"modes.local_limit_deg: 43 exceeds .* \(30\)"):
        controller_config(cfg)
    ok = ["modes.local_limit_deg=30", "modes.zero_speed_limit_deg=30"]
    controller_config(load_service_config(write(tmp_path, text), ok))  # table tops out at 30
    cfg = load_service_config(write(tmp_path, text), [*ok, "modes.zero_speed_limit_deg=31"])
    with pytest.raises(ConfigError, match=r"modes.zero_speed_limit_deg: 31"):
        controller_config(cfg)


def test_mode_limits_at_or_beyond_over_travel_are_refused(tmp_path: Path) -> None:
    """Else an accepted set-point would latch over_travel as the fin arrives."""
    with pytest.raises(ConfigError, match=r"modes.local_limit_deg: 43 must be below .* \(40\)"):
        load_service_config(
            write(tmp_path, MINIMAL),
            ["supervision.over_travel_deg=40", "modes.zero_speed_limit_deg=30"],
        )
    with pytest.raises(ConfigError, match=r"conventional_speed_limit\[0\].limit_deg: 30"):
        load_service_config(
            write(tmp_path, MINIMAL),
            [
                "supervision.over_travel_deg=30",
                "modes.local_limit_deg=29",
                "modes.zero_speed_limit_deg=29",
            ],
        )


def test_a_socket_group_missing_on_this_machine_is_refused_by_the_host_check(
    tmp_path: Path,
) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL), ["service.socket_group=no-such-group-fc"])
    with pytest.raises(ConfigError, match=r"service.socket_group: no such group on this machine"):
        check_host(cfg)
    check_host(load_service_config(write(tmp_path, MINIMAL)))  # no group: nothing to check


def test_swash_range_inside_the_controller_swash_limit_is_refused(tmp_path: Path) -> None:
    """Else the loop would drop the samples of set-points the controller may command."""
    cfg = load_service_config(write(tmp_path, MINIMAL), ["supervision.swash_range_deg=30"])
    with pytest.raises(ConfigError, match=r"supervision.swash_range_deg: 30 must be above .*30"):
        controller_config(cfg)
    controller_config(load_service_config(write(tmp_path, MINIMAL)))  # 33 > 30: accepted


def test_speed_limit_interpolates_and_holds(tmp_path: Path) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL))
    pts = cfg.modes.conventional_speed_limit
    assert math.degrees(speed_limit_rad(pts, 0.0)) == pytest.approx(30.0)
    assert math.degrees(speed_limit_rad(pts, 16.0)) == pytest.approx(26.0)
    assert math.degrees(speed_limit_rad(pts, 99.0)) == pytest.approx(8.0)


def test_limits_are_si_and_use_dbc_cycle_times(tmp_path: Path) -> None:
    cfg = load_service_config(write(tmp_path, MINIMAL))
    cycles = {"FinAngleSensor": 0.001, "SwashAngleSensor": 0.001, "HpuStatus": 0.01}
    lim = supervision_limits(cfg, cycles.__getitem__)
    assert lim.fin_timeout_s == pytest.approx(0.002) and lim.hpu_timeout_s == pytest.approx(0.02)
    assert lim.pressure_trip_pa == pytest.approx(15.5e6)
    assert lim.oil_level_warning == pytest.approx(0.30)
    assert lim.over_travel_rad == pytest.approx(math.radians(44.0))


@pytest.mark.parametrize("name", ["fincontroller.yaml", "dev.yaml"])
def test_shipped_configs_load(name: str) -> None:
    path = REPO / "deploy" / name
    if not path.exists():
        pytest.skip(f"{path} not written yet")
    cfg = load_service_config(path)
    controller_config(cfg)
