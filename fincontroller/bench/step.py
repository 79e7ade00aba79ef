"""Time the fin-loop step (TD + ESO + MPC + swashplate PD) over a recorded closed-loop step.

A closed-loop step response (0 → 40°, 18 kn, 0.02° sensor noise) is recorded once with the
offline simulator (``hil.sim``; ``--source nominal`` uses the controller's own model instead),
then replayed: every fin-loop step feeds the recorded measurements to a fresh law + PD and
times ``law.step`` + ``pd.step`` (wall clock, ``fin_step_us``; and the thread's CPU time,
``fin_step_cpu_us``, which a descheduled thread does not accumulate — on a shared machine the
difference is the scheduler, not the code). Each QP the law hands its backend is also solved by
an independent exact solver (quadprog, cold) in the paper's unreduced form (2N variables,
eq. 24), and the largest difference of η is reported.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import time

import numpy as np

from fincontroller.control.eso_mpc import build_eso_mpc, physical_params
from fincontroller.control.model import eq17_coefficients
from fincontroller.control.qp import QuadprogReference
from fincontroller.control.registry import swash_pd_from_config
from fincontroller.controller_config import load_controller_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizon", type=int, default=20, help="N_p (default 20)")
    p.add_argument("--backend", choices=("proxqp", "daqp"), default="proxqp")
    p.add_argument("--steps", type=int, default=2000, help="fin-loop steps to time")
    p.add_argument("--source", choices=("hil", "nominal"), default="hil")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller config override (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _record_hil(overrides: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from hil.sim import simulate

    r = simulate("step-0-40", "mpc", controller_overrides=overrides, noise_deg=0.02)
    tr = r.trace
    return tr["command_rad"][::5], tr["fin_meas_rad"][::5], tr["swash_meas_rad"][::5]


def _record_nominal(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    law = build_eso_mpc(cfg)
    e = eq17_coefficients(physical_params(cfg))
    x = np.zeros(3)
    sw = 0.0
    law.reset(0.0, 0.0)
    cmd, fin, swm = [], [], []
    for k in range(520):
        c = math.radians(40.0) if k >= 20 else 0.0
        cmd.append(c)
        fin.append(x[0])
        swm.append(sw)
        sp = law.step(c, x[0], sw)
        for _ in range(50):
            sw += (sp - sw) * 1e-4 / 0.010
            x = x + 1e-4 * np.array(
                [x[1], x[2], -e.a3 * x[2] - e.a2 * x[1] + e.b * sw / math.cos(x[0])]
            )
    return np.array(cmd), np.array(fin), np.array(swm)


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


def _stats(a: np.ndarray) -> dict[str, float]:
    return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": float(a.max()) if a.size else 0.0}


def main(args: argparse.Namespace) -> int:
    overrides = [f"mpc.horizon={args.horizon}", f"mpc.solver.backend={args.backend}", *args.set]
    cfg = load_controller_config(overrides=overrides)
    if args.source == "hil":
        cmd, fin, swm = _record_hil(overrides)
    else:
        cmd, fin, swm = _record_nominal(cfg)
    law = build_eso_mpc(cfg)
    pd = swash_pd_from_config(cfg)
    ref = QuadprogReference(law.mpc.H_eta, law.mpc.L_eta)  # the paper's unreduced QP
    be = law.solver.backend
    inner = be.solve
    qp_ns: list[int] = []

    def timed_solve(g, lb, ub):  # wraps the backend: time only the solver call
        t0 = time.perf_counter_ns()
        ok = inner(g, lb, ub)
        qp_ns.append(time.perf_counter_ns() - t0)
        return ok

    be.solve = timed_solve  # type: ignore[method-assign]
    step_ns = np.empty(args.steps, dtype=np.int64)
    cpu_ns = np.empty(args.steps, dtype=np.int64)
    cpu = time.thread_time_ns
    iters: list[int] = []
    solved = np.zeros(args.steps, dtype=bool)
    fallbacks = 0
    n_rec = len(cmd)
    cmd_l, fin_l, swm_l = cmd.tolist(), fin.tolist(), swm.tolist()
    mpc = law.mpc
    # The reference solves after the timed loop, on each step's QP kept in preallocated rows:
    # solving it in between would time the step after a quadprog call (its caches), and new
    # arrays each step (garbage, collections) would time the bench, not the step.
    lo0, hi0 = mpc.bounds()
    qp_g = np.empty((args.steps, mpc.g.size))
    qp_lo = np.empty((args.steps, lo0.size))
    qp_hi = np.empty((args.steps, hi0.size))
    qp_sigma = np.empty((args.steps, law.solver.eta.size))
    perf = time.perf_counter_ns
    gc.collect()
    gc.freeze()  # as the service does after start-up (realtime.gc_freeze)
    for k in range(args.steps):
        i = k % n_rec
        if i == 0:
            law.reset(fin_l[0], swm_l[0])
            pd.reset(0.0)
        c0 = cpu()
        t0 = perf()
        sp = law.step(cmd_l[i], fin_l[i], swm_l[i])
        pd.step(sp, swm_l[i])
        step_ns[k] = perf() - t0
        cpu_ns[k] = cpu() - c0
        sv = law.solver
        if not sv.skipped:
            solved[k] = True
            iters.append(sv.iterations)
            fallbacks += int(sv.last_fallback)
        lo, hi = mpc.bounds()
        qp_g[k] = mpc.g
        qp_lo[k] = lo
        qp_hi[k] = hi
        qp_sigma[k] = sv.eta
    gc.unfreeze()
    max_diff = 0.0
    for g, lo, hi, sigma in zip(qp_g, qp_lo, qp_hi, qp_sigma, strict=True):
        if ref.solve(*mpc.eta_problem_of(g, lo, hi)):
            max_diff = max(max_diff, float(np.max(np.abs(mpc.eta_of(sigma) - ref.x))))
        else:
            max_diff = math.inf
    us = step_ns / 1e3
    qp_us = np.array(qp_ns) / 1e3
    it = np.array(iters)
    out = {
        "horizon": args.horizon,
        "backend": args.backend,
        "steps": args.steps,
        "fin_step_us": _stats(us),
        "fin_step_cpu_us": _stats(cpu_ns / 1e3),
        # the same steps split by whether the QP was skipped or solved
        "fin_step_skipped_us": _stats(us[~solved]),
        "fin_step_solved_us": _stats(us[solved]),
        "qp_solve_us": _stats(qp_us),
        "qp_iterations": {
            "p50": _pct(it, 50),
            "max": int(it.max()) if it.size else 0,
        },
        "qp_skipped_fraction": 1.0 - solved.sum() / args.steps,
        "qp_fallbacks": fallbacks,
        "max_abs_diff_vs_reference": max_diff,
        "source": args.source,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for key, val in out.items():
            print(f"{key}: {val}")
    return 0
