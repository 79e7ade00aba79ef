"""Issue 3's target matrix for the MPC: scenarios × plant variants × sensor noise × seeds.

    python -m hil.targets [--set mpc.KEY=VALUE]… [--scenarios a,b] [--variants a,b]
                          [--noise 0,0.02] [--seeds 0] [--quiet]

Prints one line per case (``XX`` where a target is missed, with which) and the count of
missed cases. The plant variants span the sourced parameter ranges of ``hil/plant.yaml``
(bulk modulus 0.5–1.0 GPa, fin inertia ±20 %, pump leakage ×0.5–2). ``tests/sim`` asserts the
same targets for seed 0 with noise, and for ``step-0-40`` also without noise.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence

from fincontroller.control.registry import build_fin_servo
from fincontroller.controller_config import load_controller_config
from fincontroller.settings import ConfigError
from hil.params import load_plant_params
from hil.sim import run_plant_overrides, simulate

_PUMP = load_plant_params().pump  # the nominal leakages of hil/plant.yaml, scaled below
VARIANTS: dict[str, tuple[str, ...]] = {
    "nominal": (),
    "bulk-0.5GPa": ("fluid.bulk_modulus_pa=5e8",),
    "bulk-1.0GPa": ("fluid.bulk_modulus_pa=1e9",),
    "inertia-800": ("fin.inertia_kg_m2=800",),
    "inertia-1200": ("fin.inertia_kg_m2=1200",),
    "leakage-x0.5": (
        f"pump.leakage_internal={0.5 * _PUMP.leakage_internal}",
        f"pump.leakage_external={0.5 * _PUMP.leakage_external}",
    ),
    "leakage-x2": (
        f"pump.leakage_internal={2.0 * _PUMP.leakage_internal}",
        f"pump.leakage_external={2.0 * _PUMP.leakage_external}",
    ),
}


def _settled(m: dict, limit_s: float) -> bool:
    return m["settling_time_s"] is not None and m["settling_time_s"] <= limit_s


#: scenario → the issue's targets, each a (name, test on the metrics) pair
TARGETS: dict[str, tuple[tuple[str, Callable[[dict], bool]], ...]] = {
    "step-0-40": (
        ("settling<=0.70s", lambda m: _settled(m, 0.70)),
        ("overshoot<=0.5%", lambda m: m["overshoot_pct"] <= 0.5),
        ("sse<=0.05deg", lambda m: m["steady_state_error_deg"] <= 0.05),
    ),
    "step-m43-43": (
        ("settling<=1.1*bound", lambda m: _settled(m, 1.10 * m["bound_settling_time_s"])),
        ("overshoot<=0.5%", lambda m: m["overshoot_pct"] <= 0.5),
        ("max<44deg", lambda m: m["max_abs_angle_deg"] < 44.0),
    ),
    "sine-26-9s": (
        ("amplitude 26±0.1deg", lambda m: abs(m["amplitude_deg"] - 26.0) <= 0.1),
        ("lag<=0.7deg", lambda m: m["phase_lag_deg"] <= 0.7),
    ),
    "zero-speed": (
        ("overshoot<=0.5%", lambda m: m["overshoot_pct"] <= 0.5),
        ("max<=44deg", lambda m: m["max_abs_angle_deg"] <= 44.0),
    ),
    "park": (
        ("error<=0.1deg", lambda m: m["steady_state_error_deg"] <= 0.1),
        ("overshoot<=0.5%", lambda m: m["overshoot_pct"] <= 0.5),
    ),
}


def missed(scenario: str, metrics: dict) -> list[str]:
    """Names of the targets of ``scenario`` that ``metrics`` misses."""
    return [name for name, ok in TARGETS[scenario] if not ok(metrics)]


def run_matrix(
    overrides: Sequence[str] = (),
    scenarios: Sequence[str] = tuple(TARGETS),
    variants: Sequence[str] = tuple(VARIANTS),
    noises: Sequence[float | None] = (None, 0.02),
    seeds: Sequence[int] = (0,),
    report: Callable[[str], None] | None = print,
) -> list[tuple[str, str, float | None, int, list[str]]]:
    """Every case of the matrix as (scenario, variant, noise, seed, missed targets)."""
    out = []
    for sc in scenarios:
        for v in variants:
            for nz in noises:
                for seed in seeds if nz else (0,):  # without noise the seed changes nothing
                    m = simulate(
                        sc,
                        "mpc",
                        plant_overrides=VARIANTS[v],
                        controller_overrides=overrides,
                        noise_deg=nz,
                        seed=seed,
                    ).metrics
                    miss = missed(sc, m)
                    out.append((sc, v, nz, seed, miss))
                    if report:
                        flag = "XX" if miss else "  "
                        report(f"{flag} {sc:12s} {v:13s} noise={nz} seed={seed} {' '.join(miss)}")
    return out


def _items(option: str, text: str, known: Sequence[str]) -> list[str]:
    """The comma-separated names of ``option``, each one of ``known``."""
    names = [x.strip() for x in text.split(",")]
    for name in names:
        if name not in known:
            raise ValueError(f"{option}: unknown name {name!r} (available: {', '.join(known)})")
    return names


def _floats(text: str) -> list[float | None]:
    """``--noise``: sensor noise σ [deg] per case, finite and ≥ 0; 0 = none (None)."""
    out: list[float | None] = []
    for x in text.split(","):
        try:
            v = float(x)
        except ValueError:
            raise ValueError(f"--noise: {x.strip()!r} is not a number (degrees)") from None
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"--noise: {x.strip()!r} is not a finite noise σ ≥ 0 (degrees)")
        out.append(None if v == 0.0 else v)
    return out


def _seeds(text: str) -> list[int]:
    """``--seeds``: non-negative integer seeds."""
    out = []
    for x in text.split(","):
        try:
            v = int(x)
        except ValueError:
            raise ValueError(f"--seeds: {x.strip()!r} is not an integer") from None
        if v < 0:
            raise ValueError(f"--seeds: {v} is negative (seeds are ≥ 0)")
        out.append(v)
    return out


def _check_inputs(
    overrides: Sequence[str], variants: Sequence[str], noises: Sequence[float | None]
) -> None:
    """Refuse bad controller overrides and plant cases before the first simulation."""
    build_fin_servo("mpc", load_controller_config(overrides=overrides))
    for v in variants:
        for nz in noises:
            try:  # the overrides simulate() builds for the case
                load_plant_params(run_plant_overrides(VARIANTS[v], nz))
            except ConfigError as exc:
                raise ConfigError(f"variant {v!r} with --noise {nz}: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.targets", description=__doc__)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--scenarios", default=",".join(TARGETS))
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--noise", default="0,0.02", help="sensor noise [deg], 0 = none")
    p.add_argument("--seeds", default="0")
    p.add_argument("--quiet", action="store_true", help="print only the missed cases")
    a = p.parse_args(argv)
    try:  # refuse any bad input with a message and exit 2 before simulating anything
        scenarios = _items("--scenarios", a.scenarios, tuple(TARGETS))
        variants = _items("--variants", a.variants, tuple(VARIANTS))
        noises = _floats(a.noise)
        seeds = _seeds(a.seeds)
        _check_inputs(a.set, variants, noises)
    except (ConfigError, ValueError) as exc:
        p.error(str(exc))
    cases = run_matrix(
        a.set,
        scenarios,
        variants,
        noises,
        seeds,
        report=None if a.quiet else print,
    )
    bad = [c for c in cases if c[4]]
    if a.quiet:
        for sc, v, nz, seed, miss in bad:
            print(f"XX {sc:12s} {v:13s} noise={nz} seed={seed} {' '.join(miss)}")
    print(f"missed {len(bad)} of {len(cases)} cases")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
