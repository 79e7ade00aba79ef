"""Bad configuration → a clear message naming the key, and nothing starts."""

import json
import subprocess
import sys

import pytest

from fincontroller.controller_config import load_controller_config
from fincontroller.settings import ConfigError, load_yaml, parse_override
from hil.params import load_plant_params


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("fluid.bulk_modulus_pa=2e9", "fluid.bulk_modulus_pa: 2000000000.0 Pa is outside"),
        ("fluid.bulk_modulus_px=1", "fluid.bulk_modulus_px: unknown key 'bulk_modulus_px'"),
        ("nothing.at_all=1", "nothing.at_all: unknown key 'nothing'"),
        ("fin.inertia_kg_m2=heavy", "fin.inertia_kg_m2: expected a finite number"),
        ("fin.inertia_kg_m2=-5", "fin.inertia_kg_m2: -5 kg*m^2 is outside"),
        ("pump=3", "pump: not a parameter"),
        ("pump.speed_rpm", "expected KEY=VALUE"),
        ("cylinder.rod_diameter_m=0.095", "cylinder.rod_diameter_m: must be smaller"),
        # the plant steps and samples in whole base ticks (before: failed at the first step
        # without naming the key, or a 0.4 ms delay was rounded to 0 silently)
        ("integration.step_s=3e-5", "integration.step_s: 3e-05 s does not divide the 1 ms base"),
        ("integration.step_s=7e-5", "integration.step_s: 7e-05 s does not divide the 1 ms base"),
        (
            "sensors.fin_delay_s=0.0004",
            "sensors.fin_delay_s: 0.0004 s is not a whole number of 1 ms base ticks",
        ),
        (
            "sensors.fin_delay_s=0.0015",
            "sensors.fin_delay_s: 0.0015 s is not a whole number of 1 ms base ticks",
        ),
        (
            "sensors.swash_delay_s=0.0025",
            "sensors.swash_delay_s: 0.0025 s is not a whole number of 1 ms base ticks",
        ),
    ],
)
def test_plant_override_errors_name_the_key(override, message):
    with pytest.raises(ConfigError) as exc:
        load_plant_params([override])
    assert message in str(exc.value)


def test_documented_plant_keys_are_accepted():
    p = load_plant_params(
        [
            "fluid.bulk_modulus_pa=5e8",
            "fin.inertia_kg_m2=1200",
            "pump.speed_rpm=1200",
            "pump.displacement_m3_per_rev=1.0e-4",
            "pump.leakage_internal=1e-11",
            "pump.leakage_external=1e-11",
            "ship.speed_kn=0",
        ]
    )
    assert p.fluid.bulk_modulus_pa == 5e8
    assert p.ship.speed_kn == 0.0


def test_every_plant_parameter_has_unit_and_source():
    p = load_plant_params()
    for key, rec in p.records.items():
        assert rec["unit"], key
        assert len(str(rec["source"])) > 3, key
        assert rec["min"] <= rec["value"] <= rec["max"], key


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("swash_pd.kp_a_per_rad=-1", "swash_pd.kp_a_per_rad: -1.0 is outside"),
        ("pid_presets.pid1.kq=1", "pid_presets.pid1.kq: unknown key"),
        ("fin_loop_period_s=fast", "fin_loop_period_s: expected a number"),
        ("swash_pd=1", "swash_pd: is a group"),
        ("mpc.td.approach_rate_deg_s=0", "mpc.td.approach_rate_deg_s: 0.0 is outside"),
        ("mpc.td.approach_hold_back_deg=-0.5", "mpc.td.approach_hold_back_deg: -0.5 is outside"),
        # no angle weight: no stabilising terminal weight (the Riccati radius is 1 to rounding)
        ("mpc.q_angle=0", "mpc.q_angle: 0.0 is outside"),
        # the fin loop must be a whole number of base ticks (0 or 2.5 of them here)
        ("base_tick_s=0.01", "base_tick_s: 0.01 s does not divide fin_loop_period_s 0.005 s"),
        ("base_tick_s=0.002", "base_tick_s: 0.002 s does not divide fin_loop_period_s 0.005 s"),
        # eq. 22's linear zone has both poles at 1 − Ts/h0: ringing below h0 = Ts, a lasting
        # oscillation at h0 = Ts/2 (accepted before)
        ("mpc.td.h0_ts=0.5", "mpc.td.h0_ts: 0.5 is outside the range [1, 50]"),
        # beyond full displacement the MPC's linear pump model plans on flow there is not
        ("swash_limit_deg=40", "swash_limit_deg: 40 must not exceed model.swash_full_deg (30)"),
        ("swash_pd.kp_a_per_rad=0", "swash_pd.kp_a_per_rad: 0.0 is outside the range (0, 10]"),
        ("pid_presets.pid1.kp=0", None),
        (
            "pid_presets.pid1={kp: 0, ki: 0, kd: 0, beta: 0.9, integral_limit: 0.2}",
            "pid_presets.pid1: kp, ki and kd are all 0",
        ),
    ],
)
def test_controller_config_errors_name_the_key(override, message):
    if message is None:  # accepted (the neighbour of a refused value)
        load_controller_config(overrides=[override])
        return
    with pytest.raises(ConfigError) as exc:
        load_controller_config(overrides=[override])
    assert message in str(exc.value)


def test_yaml_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_yaml(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_yaml(lst)
    with pytest.raises(ConfigError, match="cannot read"):
        load_yaml(tmp_path / "missing.yaml")
    assert parse_override("a.b=1e9") == ("a.b", 1e9)
    # '<<' merges (anchored mappings merged elsewhere) are no duplicates
    merged = tmp_path / "merged.yaml"
    merged.write_text(
        "a: {b: &b {<<: {x: 0}, x: 1}}\nd: {<<: *b}\ns: [&q {y: 1}, {<<: *q, y: 2}]\n"
    )
    assert load_yaml(merged) == {"a": {"b": {"x": 1}}, "d": {"x": 1}, "s": [{"y": 1}, {"y": 2}]}
    twice = tmp_path / "twice.yaml"
    twice.write_text("top:\n  k: 1\n  'k': 2\n")
    with pytest.raises(ConfigError, match="line 3: key 'k' is given twice in one mapping"):
        load_yaml(twice)
    with pytest.raises(ConfigError, match="fin_loop_period_s: expected a finite number, got nan"):
        load_controller_config(overrides=["fin_loop_period_s=.nan"])


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_refuses_bad_plant_key_with_message_and_exit_2():
    r = run_cli("sim", "step-0-40", "--controller", "pid1", "--plant-set", "fluid.bulk=1")
    assert r.returncode == 2
    assert "fluid.bulk: unknown key" in r.stderr
    assert r.stdout == ""


def test_cli_unknown_scenario_and_controller():
    r = run_cli("sim", "step-9-9", "--controller", "pid1")
    assert r.returncode == 2 and "unknown scenario" in r.stderr
    r = run_cli("sim", "step-0-40", "--controller", "lqr")
    assert r.returncode == 2 and "unknown controller" in r.stderr


def test_cli_sim_json_has_exactly_the_documented_keys():
    r = run_cli("sim", "park", "--controller", "pid1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert list(out) == [
        "scenario", "controller", "settling_time_s", "settling_time_5pct_s", "overshoot_pct",
        "peak_deg", "steady_state_error_deg", "amplitude_deg", "phase_lag_deg",
        "max_abs_angle_deg", "max_abs_swash_deg", "max_pressure_mpa", "limit_contact_s",
        "iae_deg_s", "bound_settling_time_s", "wall_s",
    ]  # fmt: skip
    assert out["amplitude_deg"] is None and out["settling_time_s"] is not None


def test_cli_bound_json():
    r = run_cli("bound", "--from", "0", "--to", "40", "--json")
    assert r.returncode == 0
    out = json.loads(r.stdout)
    assert set(out) == {"from_deg", "to_deg", "bound_settling_time_s"}
    assert 0.6 < out["bound_settling_time_s"] < 0.64


# --- plant step and sensor delays must fit the base tick; bound angles; ship speed --------


def test_plant_step_and_delays_that_fit_the_tick_are_accepted():
    p = load_plant_params(
        ["integration.step_s=2.5e-5", "sensors.fin_delay_s=0.003", "sensors.swash_delay_s=0"]
    )
    assert p.integration.step_s == 2.5e-5 and p.sensors.fin_delay_s == 0.003
    # the offline simulation checks against the controller's own base tick
    with pytest.raises(ConfigError, match=r"sensors\.fin_delay_s: .* 0\.5 ms base ticks"):
        load_plant_params(["sensors.fin_delay_s=0.00075"], tick_s=0.0005)


def test_cli_sim_refuses_a_step_that_does_not_fit_the_tick():
    r = run_cli("sim", "park", "--controller", "pid1", "--plant-set", "integration.step_s=3e-5")
    assert r.returncode == 2
    assert "integration.step_s: 3e-05 s does not divide the 1 ms base tick" in r.stderr
    assert r.stdout == ""


def test_plant_node_refuses_a_step_or_delay_before_the_bus(tmp_path):
    from hil.node import load_node_config

    for override, key in (
        ("integration.step_s=3e-5", "integration.step_s"),
        ("sensors.fin_delay_s=0.0004", "sensors.fin_delay_s"),
    ):
        cfg = tmp_path / "node.yaml"
        cfg.write_text(f"plant: ['{override}']\n")
        with pytest.raises(ConfigError, match=rf"{key}: .*1 ms base tick"):
            load_node_config(cfg)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--from", "0", "--to", "180"), "--to: 180° is beyond the mechanical stop at ±45°"),
        (("--from", "0", "--to", "90"), "--to: 90° is beyond the mechanical stop at ±45°"),
        (("--from", "-46", "--to", "0"), "--from: -46° is beyond the mechanical stop at ±45°"),
        (("--from", "nan", "--to", "10"), "--from: expected a finite angle in degrees, got nan"),
        (("--from", "0", "--to", "inf"), "--to: expected a finite angle in degrees, got inf"),
        (
            ("--from", "0", "--to", "40", "--plant-set", "rocker.stop_deg=35"),
            "--to: 40° is beyond the mechanical stop at ±35°",
        ),
    ],
)
def test_cli_bound_refuses_impossible_angles(args, message):
    r = run_cli("bound", *args, "--json")
    assert r.returncode == 2
    assert message in r.stderr
    assert r.stdout == ""


def test_cli_bound_accepts_the_stop_itself():
    r = run_cli("bound", "--from", "-45", "--to", "45", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["bound_settling_time_s"] > 1.28


class _PlantBuiltError(Exception):
    pass


@pytest.mark.parametrize(
    ("overrides", "speed_kn"),
    [
        ((), 18.0),  # the scenario's speed
        (("ship.speed_kn=5",), 5.0),
        ((" ship.speed_kn=0",), 0.0),  # the key is parsed (stripped), not matched as text
        (("ship.speed_kn =3",), 3.0),
    ],
)
def test_sim_ship_speed_override_is_detected_by_its_parsed_key(monkeypatch, overrides, speed_kn):
    import hil.sim

    seen = {}

    def fake_plant(params, speed_kn):  # stop before simulating anything
        seen["speed_kn"] = speed_kn
        raise _PlantBuiltError

    monkeypatch.setattr(hil.sim, "FinEhssPlant", fake_plant)
    with pytest.raises(_PlantBuiltError):
        hil.sim.simulate("step-0-40", "pid1", plant_overrides=overrides)
    assert seen["speed_kn"] == speed_kn
