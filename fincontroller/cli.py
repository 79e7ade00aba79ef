"""``fincontroller`` command: ``run`` (the daemon) and ``bench step|loop|can``.

Each subcommand lives in its own module and exposes ``add_arguments(parser)`` and
``main(args) -> int``; this file only wires them together.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "run": ("fincontroller.runtime.service", "run the controller service (daemon)"),
}
BENCHMARKS = {
    "step": ("fincontroller.bench.step", "time the fin-loop step (TD + ESO + MPC + PD)"),
    "loop": ("fincontroller.bench.loop", "time the real-time loop against a virtual bus"),
    "can": ("fincontroller.can.bench", "time the CAN codec (encode/decode, E2E) and bus calls"),
}


def _add(sub: argparse._SubParsersAction, name: str, module: str, help_text: str) -> None:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        return  # not built yet: the command is simply not offered
    p = sub.add_parser(name, help=help_text, description=(mod.__doc__ or "").strip() or None)
    mod.add_arguments(p)
    p.set_defaults(_main=mod.main)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fincontroller", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        _add(sub, name, module, help_text)
    bench = sub.add_parser("bench", help="benchmarks that print measured figures")
    bench_sub = bench.add_subparsers(dest="benchmark", required=True)
    for name, (module, help_text) in BENCHMARKS.items():
        _add(bench_sub, name, module, help_text)
    return parser


def main(argv: list[str] | None = None) -> int:
    from fincontroller.settings import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return int(args._main(args) or 0)
    except ConfigError as exc:  # a bad --set or --horizon of a bench: refused, nothing run
        print(f"fincontroller: configuration error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `fincontroller bench can | head`: before, a traceback
        from fincontroller.cliutil import output_closed

        return output_closed()


if __name__ == "__main__":
    sys.exit(main())
