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
    ],
)
def test_controller_config_errors_name_the_key(override, message):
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
