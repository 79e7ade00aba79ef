"""``fin-hil demo``: plant, daemon and CCU over CAN in real time, then HIL vs offline vs paper.

Starts the HIL rig of :mod:`hil.rig` over the default transport of a machine without CAN
hardware (``serial`` ptys through the hub), runs the paper's two steps, the 9 s sine and
zero-speed flapping in real time with live progress, records the bus as ``.asc``, and
prints each result from the real daemon over CAN beside the offline simulation of the same
controller and the paper's figures. Figures: ``DIR/<scenario>.png``.

    fin-hil demo [--controller NAME] [--transport serial|socketcan] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from fincontroller.cliutil import exit_on_sigterm
from fincontroller.control.registry import available_controllers
from fincontroller.controller_config import load_controller_config
from hil.rig import TRANSPORTS, HilRig, hil_metrics, load_plant_trace
from hil.scenarios import get_scenario
from hil.sim import simulate
from hil.table2 import PAPER_SINE, PAPER_STEPS

DEMO_SCENARIOS = ("step-0-40", "step-m43-43", "sine-26-9s", "zero-speed")
ROWS = {
    "step": (
        ("settling_time_s", "settling time ±2 %", "s", 3),
        ("overshoot_pct", "overshoot", "%", 2),
        ("peak_deg", "peak", "°", 2),
    ),
    "sine": (("amplitude_deg", "amplitude", "°", 2), ("phase_lag_deg", "phase lag", "°", 2)),
    "flapping": (
        ("settling_time_s", "worst settling", "s", 3),
        ("overshoot_pct", "worst overshoot", "%", 2),
        ("max_abs_angle_deg", "max |angle|", "°", 2),
    ),
}


def paper_value(controller: str, scenario: str, key: str) -> float | None:
    if scenario == "sine-26-9s":
        p = PAPER_SINE.get(controller)
        return None if p is None else {"amplitude_deg": p[0], "phase_lag_deg": p[1]}.get(key)
    if scenario == "zero-speed":
        scenario = "step-m43-43"  # the paper treats the flap as this step
    p = PAPER_STEPS.get((controller, scenario), {}).get("sim")
    if p is None:
        return None
    return {"settling_time_s": p[0], "overshoot_pct": p[1]}.get(key)


def _fmt(v: Any, nd: int) -> str:
    return "—" if v is None else f"{v:.{nd}f}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", default=None, help="default: mpc if configured, else pid1")
    p.add_argument("--transport", default="serial", choices=TRANSPORTS)
    p.add_argument("--out", default="out/demo", help="folder for figures, logs and traces")
    p.add_argument("--scenarios", nargs="+", default=list(DEMO_SCENARIOS))
    p.add_argument("--json", action="store_true", help="also print the results as JSON")


def main(args: argparse.Namespace) -> int:
    cfg = load_controller_config()
    available = available_controllers(cfg)
    controller = args.controller or ("mpc" if "mpc" in available else "pid1")
    # refuse bad names before anything is started (ValueError: fin-hil's error, exit 2)
    if controller not in available:
        raise ValueError(
            f"--controller: unknown {controller!r} (available: {', '.join(available)})"
        )
    for name in args.scenarios:
        get_scenario(name)
    # A SIGTERM (a CI job cancelled, systemd, kill) runs the rig's clean-up like Ctrl-C does:
    # without it Python exits at once and leaves hub, plant, daemon and CCU running.
    exit_on_sigterm()
    try:
        return _demo(args, controller)
    except KeyboardInterrupt:
        print("\nfin-hil demo: interrupted; the rig is stopped", file=sys.stderr)
        return 130
    except (RuntimeError, TimeoutError, subprocess.TimeoutExpired, OSError) as exc:
        # a node died or hung, the bus went away
        print(f"\nfin-hil demo: error: {exc}; the rig is stopped", file=sys.stderr)
        return 1


def _demo(args: argparse.Namespace, controller: str) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"fin-hil demo: controller {controller}, transport {args.transport}, output {out}/")
    print("starting the CAN bus, the plant node and the controller daemon …", flush=True)
    results: dict[str, dict[str, Any]] = {}
    with HilRig(out / "rig", transport=args.transport, controller=controller) as rig:
        rig.start_bus()
        rig.start_logger(out / "bus.asc")
        rig.start_plant()
        time.sleep(0.5)
        rig.start_daemon()
        st = rig.status()
        print(f"daemon up: mode {st['mode']}, authority {st['authority']}, faults {st['faults']}")
        traces = {}
        ended_in_fault = []  # scenarios whose last attempt ended in FAULT
        for name in args.scenarios:
            print(f"\n▶ {name}", flush=True)
            traces[name] = _run_with_reset(rig, name)
            st = rig.status()
            if st["mode"] == "FAULT":
                ended_in_fault.append(f"{name} ({', '.join(st['faults'])})")
            late, worst = (
                st["loop"].get("lateness_p99_us"),
                st["loop"].get("lateness_max_since_start_us"),
            )
            print(f"  done: mode {st['mode']}, faults {st['faults'] or 'none'}, "
                  f"loop lateness p99 {late} µs (last 1000 ticks), "
                  f"max {worst} µs since the daemon started", flush=True)  # fmt: skip
        plant_rc = rig.stop_plant()
        rc, dt = rig.stop_daemon()
        rig.stop_logger()
        print(f"\ndaemon stopped with exit code {rc} in {dt:.2f} s; CAN log {out / 'bus.asc'}")
    # the demo's own exit status reports a process that did not end cleanly (after the
    # figures, which are still worth having)
    failed = []
    if ended_in_fault:
        failed.append(f"the controller ended in FAULT in {'; '.join(ended_in_fault)}")
    if rc != 0:
        failed.append(f"the daemon exited with {rc} (0 expected on SIGTERM)")
    if plant_rc not in (0, None):
        failed.append(f"the plant node exited with {plant_rc}")
    plant = load_plant_trace(out / "rig" / "plant.npz")

    from hil.plots import plot_comparison

    print(f"\nResults — controller {controller}: HIL over CAN (real daemon) | offline sim | paper")
    for name in args.scenarios:
        hil, hil_tr = hil_metrics(name, traces[name], plant)
        off = simulate(name, controller)
        results[name] = {"hil": hil, "offline": off.metrics}
        kind = off.scenario.kind
        print(f"\n{name}: {off.scenario.description}")
        print(f"  {'':<20} {'HIL':>9} {'offline':>9} {'paper':>9}")
        for key, label, unit, nd in ROWS[kind if kind in ROWS else "step"]:
            if kind in ROWS and hil.get(key) is None:  # e.g. a step that never settled
                # (a kind without rows of its own, e.g. irregular, shows the step rows empty)
                failed.append(f"{name}: no {label} from the HIL run")
            pv = paper_value(controller, name, key)
            print(f"  {label + ' [' + unit + ']':<20} {_fmt(hil.get(key), nd):>9} "
                  f"{_fmt(off.metrics.get(key), nd):>9} {_fmt(pv, nd):>9}")  # fmt: skip
        print(f"  longest plant-node stall on this host: {hil['plant_stall_max_ms']} ms")
        _plot_hil(off, hil_tr, controller, out / f"{name}.png", plot_comparison)
    print(f"\nfigures: {', '.join(str(out / f'{n}.png') for n in args.scenarios)}")
    if args.json:
        print(json.dumps(results))
    if failed:
        print(f"fin-hil demo: {'; '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _run_with_reset(rig: HilRig, name: str, attempts: int = 2) -> Path:
    """Run one scenario; after a trip during it (on this VM: a host stall of the rig or the
    daemon, docs/hil.md) or a failed run, say so, reset from the operator side and run it
    once more. The last attempt's trace is kept whatever it shows."""
    for attempt in range(attempts):
        st = rig.status()
        if st["mode"] == "FAULT":
            print(f"  the controller is in FAULT ({', '.join(st['faults'])}): finctl reset")
            rig.wait_for(lambda s: rig.finctl("reset")[0] == 0 or s["mode"] != "FAULT", 5.0)
        last = attempt == attempts - 1
        try:
            trace = rig.run_ccu(name, show_progress=True)
        except RuntimeError as exc:
            if last:
                raise
            st = rig.status()
            print(f"\n  run failed ({exc}); faults {st['faults']}; repeating", flush=True)
            continue
        st = rig.status()
        if st["mode"] != "FAULT" or last:
            return trace
        print(f"\n  tripped during the run ({', '.join(st['faults'])}); repeating", flush=True)
    raise AssertionError("unreachable")


def _plot_hil(off: Any, hil_tr: dict[str, Any], controller: str, path: Path, plot: Any) -> None:
    """The offline run and the HIL run of one scenario in one paper-style figure."""
    import numpy as np

    from hil.sim import SimResult

    n = min(len(off.trace["t_s"]), len(hil_tr["t_s"]))
    off_trace = {k: np.asarray(v)[:n] for k, v in off.trace.items()}
    hil_trace = dict(off_trace)
    hil_trace["fin_rad"] = hil_tr["fin_rad"][:n]
    hil_trace["swash_rad"] = hil_tr["swash_rad"][:n]
    hil_trace["reference_rad"] = hil_trace["command_rad"]
    hil_res = SimResult({"controller": f"{controller} HIL"}, hil_trace, off.scenario, off.plant)
    off_res = SimResult({**off.metrics, "controller": f"{controller} offline"}, off_trace,
                        off.scenario, off.plant)  # fmt: skip
    plot([off_res, hil_res], path, title=f"{off.scenario.description} — HIL vs offline")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="fin-hil demo", description=__doc__)
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
