"""``fin-hil``: the plant simulator's command line.

fin-hil sim SCENARIO --controller NAME [--plant-set K=V]… [--noise-deg S] [--seed N]
                [--json] [--plot PNG]
fin-hil table2 [--json] [--plot-dir DIR]
fin-hil bound --from DEG --to DEG [--plant-set K=V]… [--json]
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from fincontroller.cliutil import output_closed
from fincontroller.settings import ConfigError

# Subcommands implemented in their own modules (add_arguments/main), offered when present.
EXTRA_COMMANDS = {
    "plant": ("hil.node", "run the plant as a real-time CAN node"),
    "ccu": ("hil.ccu", "run the central control unit for a scenario"),
    "demo": ("hil.demo", "plant + daemon + CCU over CAN, paper's tests in real time"),
}


def _cmd_sim(args: argparse.Namespace) -> int:
    from hil.sim import simulate

    res = simulate(
        args.scenario,
        args.controller,
        plant_overrides=args.plant_set,
        controller_overrides=args.controller_set,
        noise_deg=args.noise_deg,
        seed=args.seed,
    )
    if args.plot:
        from hil.plots import plot_run

        plot_run(res, args.plot)
    if args.json:
        print(json.dumps(res.metrics))
    else:
        for k, v in res.metrics.items():
            print(f"{k:>24}: {v}")
    return 0


def _cmd_bound(args: argparse.Namespace) -> int:
    from hil.bound import bound_settling_time_s, check_step_angles
    from hil.params import load_plant_params

    params = load_plant_params(args.plant_set)
    # Refuse impossible angles before computing anything (exit 2 via main).
    check_step_angles(params, **{"--from": args.from_deg, "--to": args.to_deg})
    b = bound_settling_time_s(params, args.from_deg, args.to_deg)
    out = {"from_deg": args.from_deg, "to_deg": args.to_deg, "bound_settling_time_s": round(b, 4)}
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"time-optimal ±2 % settling {args.from_deg:g}° → {args.to_deg:g}°: {b:.3f} s "
            f"(full pump flow {params.pump_max_flow_m3_s * 1e3:.3f} l/s, "
            f"swashplate stroke {params.swash_stroke_time_s * 1e3:.0f} ms)"
        )
    return 0


def _cmd_table2(args: argparse.Namespace) -> int:
    from hil.table2 import run_table2

    return run_table2(json_out=args.json, plot_dir=args.plot_dir)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fin-hil", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sim", help="offline lock-step simulation of one scenario")
    p.add_argument(
        "scenario", help="step-0-40, step-m43-43, sine-26-9s, irregular, zero-speed, park"
    )
    p.add_argument("--controller", required=True, help="pid1, pid2 or mpc")
    p.add_argument(
        "--plant-set",
        action="append",
        default=[],
        metavar="K=V",
        help="override a plant parameter, e.g. fluid.bulk_modulus_pa=5e8",
    )
    p.add_argument(
        "--controller-set",
        action="append",
        default=[],
        metavar="K=V",
        help="override a controller setting, e.g. pid_presets.pid1.kp=0.6",
    )
    p.add_argument("--noise-deg", type=float, default=None, help="sensor noise σ [deg]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="PNG", help="write a paper-style figure")
    p.set_defaults(_run=_cmd_sim)

    p = sub.add_parser("table2", help="the paper's Table 2 and sine figures beside ours")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot-dir", default="out/table2", metavar="DIR")
    p.set_defaults(_run=_cmd_table2)

    p = sub.add_parser("bound", help="time-optimal settling bound from the plant parameters")
    p.add_argument("--from", dest="from_deg", type=float, required=True, metavar="DEG")
    p.add_argument("--to", dest="to_deg", type=float, required=True, metavar="DEG")
    p.add_argument("--plant-set", action="append", default=[], metavar="K=V")
    p.add_argument("--json", action="store_true")
    p.set_defaults(_run=_cmd_bound)

    for name, (module, help_text) in EXTRA_COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or "").strip() or None)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (ConfigError, ValueError) as exc:
        print(f"fin-hil: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `fin-hil sim … --json | head -c 100`: before, a traceback
        return output_closed()


if __name__ == "__main__":
    sys.exit(main())
