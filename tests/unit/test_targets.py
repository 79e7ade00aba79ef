"""hil.targets judges metrics with the issue's bounds and refuses bad inputs (no simulation)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil import targets
from hil.targets import missed


def test_step_targets_named_when_missed():
    good = {"settling_time_s": 0.69, "overshoot_pct": 0.5, "steady_state_error_deg": 0.05}
    assert missed("step-0-40", good) == []
    bad = {"settling_time_s": None, "overshoot_pct": 0.51, "steady_state_error_deg": 0.0728}
    assert missed("step-0-40", bad) == ["settling<=0.70s", "overshoot<=0.5%", "sse<=0.05deg"]


def test_flap_settling_is_judged_against_the_bound():
    m = {"settling_time_s": 1.40, "bound_settling_time_s": 1.264, "overshoot_pct": 0.0}
    m["max_abs_angle_deg"] = 44.0  # must stay below 44°
    assert missed("step-m43-43", m) == ["settling<=1.1*bound", "max<44deg"]
    m.update(settling_time_s=1.39, max_abs_angle_deg=43.9)
    assert missed("step-m43-43", m) == []


def test_sine_zero_speed_and_park():
    assert missed("sine-26-9s", {"amplitude_deg": 25.89, "phase_lag_deg": 0.71}) == [
        "amplitude 26±0.1deg",
        "lag<=0.7deg",
    ]
    assert missed("zero-speed", {"overshoot_pct": 0.3, "max_abs_angle_deg": 44.0}) == []
    assert missed("park", {"steady_state_error_deg": 0.02, "overshoot_pct": 0.66}) == [
        "overshoot<=0.5%"
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenarios", "foo"], "--scenarios: unknown name 'foo'"),
        (["--scenarios", "irregular"], "--scenarios: unknown name 'irregular'"),  # no targets
        (["--variants", "nominal,nope"], "--variants: unknown name 'nope'"),
        (["--set", "bogus=1"], "bogus: unknown key 'bogus'"),
        (["--set", "mpc.bogus=1"], "mpc.bogus: unknown key 'bogus' under mpc"),
        (["--set", "mpc.q_angle=0"], "mpc.q_angle: 0.0 is outside"),
        (["--noise", "0,x"], "--noise: 'x' is not a number"),
        (["--noise", "-0.1"], "--noise: '-0.1' is not a finite noise"),
        (["--noise", "nan"], "--noise: 'nan' is not a finite noise"),
        (["--noise", "2"], "--noise 2.0: sensors.fin_noise_deg: 2.0 deg is outside"),
        (["--seeds", "0,one"], "--seeds: 'one' is not an integer"),
        (["--seeds", "-1"], "--seeds: -1 is negative"),
    ],
)
def test_bad_inputs_are_refused_with_exit_2_before_any_simulation(
    monkeypatch, capsys, args, message
):
    def no_run(*_a, **_k):
        raise AssertionError("simulated despite a bad input")

    monkeypatch.setattr(targets, "run_matrix", no_run)
    with pytest.raises(SystemExit) as exc:
        targets.main(["--scenarios", "park", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err


def test_bad_input_on_the_command_line_exits_2_without_a_traceback():
    r = subprocess.run(
        [sys.executable, "-m", "hil.targets", "--scenarios", "foo"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "--scenarios: unknown name 'foo'" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_each_variant_sets_the_parameter_its_name_says() -> None:
    """The matrix's plant variants, loaded, against their names (a mutation review: a
    variant that fell back towards nominal was caught only by chance)."""
    from hil.params import load_plant_params

    nominal = load_plant_params()
    loaded = {v: load_plant_params(overrides) for v, overrides in targets.VARIANTS.items()}
    assert loaded["bulk-0.5GPa"].fluid.bulk_modulus_pa == 5e8
    assert loaded["bulk-1.0GPa"].fluid.bulk_modulus_pa == 1e9
    assert loaded["inertia-800"].fin.inertia_kg_m2 == 800
    assert loaded["inertia-1200"].fin.inertia_kg_m2 == 1200
    for v, k in (("leakage-x0.5", 0.5), ("leakage-x2", 2.0)):
        for attr in ("leakage_internal", "leakage_external"):
            got, nom = getattr(loaded[v].pump, attr), getattr(nominal.pump, attr)
            assert got == pytest.approx(k * nom), (v, attr)
    assert loaded["nominal"] == nominal
