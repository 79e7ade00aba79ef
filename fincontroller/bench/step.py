"""Time the fin-loop step (TD + ESO + MPC + swashplate PD) over a recorded closed-loop step.

A closed-loop step response (0 → 40°, 18 kn, 0.02° sensor noise) is recorded once with the
offline simulator (``hil.sim``; ``--source nominal`` uses the controller's own model instead),
then replayed twice, each time through a fresh law + PD fed the recorded measurements. The
timed pass times ``law.step`` + ``pd.step`` and nothing else (wall clock, ``fin_step_us``; and
the thread's CPU time, ``fin_step_cpu_us``, which a descheduled thread does not accumulate — on
a shared machine the difference is the scheduler, not the code). With the ESO at the base tick
(``mpc.eso.rate: base_tick``) the ticks between fin steps are replayed through ``law.observe``,
each call timed alone (``observe_us``: the per-tick work outside the fin step). The checked
pass replays the same steps with the backend's solver call timed (``qp_solve_us``) and every
step's QP kept: each is solved again by an independent exact solver (quadprog, cold) in the
paper's unreduced form (2N variables, eq. 24), and the largest difference of η is reported; so
is the largest difference between the two passes' set-points (0 when the backend is
deterministic), which ties the checked answers to the timed steps.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time

import numpy as np

from fincontroller.cliutil import positive_int
from fincontroller.control.config import ControllerConfig
from fincontroller.control.eso_mpc import build_eso_mpc, physical_params
from fincontroller.control.model import eq17_coefficients
from fincontroller.control.mpc import CondensedMpc
from fincontroller.control.qp import QuadprogReference
from fincontroller.control.registry import swash_pd_from_config
from fincontroller.controller_config import load_controller_config
from fincontroller.runtime.loop import RealClock


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizon", type=int, default=20, help="N_p (default 20)")
    p.add_argument("--backend", choices=("proxqp", "daqp"), default="proxqp")
    p.add_argument(
        "--steps", type=positive_int, default=2000, help="fin-loop steps to time (default 2000)"
    )
    p.add_argument("--source", choices=("hil", "nominal"), default="hil")
    p.add_argument(
        "--paced",
        action="store_true",
        help="before every base tick sleep to its deadline on a 1 kHz grid as the service's "
        "clock does (the sleep is not timed): the step as it costs between idle periods, "
        "caches and branch predictors cold, instead of back to back",
    )
    p.add_argument(
        "--cold",
        action="store_true",
        help="before every fin step read 64 MiB (not timed), more than every cache level: the "
        "step on cold caches, whatever else the host runs (a bound to plan with)",
    )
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
    return tr["command_rad"], tr["fin_meas_rad"], tr["swash_meas_rad"]


def _record_nominal(cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    law = build_eso_mpc(cfg)
    e = eq17_coefficients(physical_params(cfg))
    x = np.zeros(3)
    sw = 0.0
    law.reset(0.0, 0.0)
    cmd, fin, swm = [], [], []
    ticks = round(cfg.fin_loop_period_s / cfg.base_tick_s)
    per_tick = round(cfg.base_tick_s / 1e-4)
    for k in range(520):
        c = math.radians(40.0) if k >= 20 else 0.0
        for j in range(ticks):
            cmd.append(c)
            fin.append(x[0])
            swm.append(sw)
            if j == 0:
                sp = law.step(c, x[0], sw)
            else:
                law.observe(x[0], sw)
            for _ in range(per_tick):
                sw += (sp - sw) * 1e-4 / 0.010
                x = x + 1e-4 * np.array(
                    [x[1], x[2], -e.a3 * x[2] - e.a2 * x[1] + e.b * sw / math.cos(x[0])]
                )
    return np.array(cmd), np.array(fin), np.array(swm)


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if a.size else None


def _stats(a: np.ndarray) -> dict[str, float | None]:
    """p50, p99, max of ``a``; None for each when nothing was measured (e.g. no QP solved)."""
    return {"p50": _pct(a, 50), "p99": _pct(a, 99), "max": float(a.max()) if a.size else None}


#: command, fin and swashplate samples of every base tick (the fin steps are every
#: ``decimation``-th; the law observes the ticks in between when its ESO runs at the tick)
Recording = tuple[list[float], list[float], list[float]]


def _fin_steps(rec: Recording, decimation: int) -> int:
    return len(rec[0]) // decimation


#: fin steps replayed untimed before the timed pass (the service warms its law up too:
#: ControlLoop.warm_up), so that the first, cold call is not the reported max
WARM_UP_STEPS = 50
#: what ``--cold`` reads before each fin step: twice this VM's 32 MiB L3 (lscpu)
EVICT_BYTES = 64 << 20


def _timed_pass(
    cfg: ControllerConfig, rec: Recording, steps: int, paced: bool = False, cold: bool = False
) -> dict[str, np.ndarray]:
    """Replay ``steps`` fin steps through a fresh law + PD, timing ``law.step`` + ``pd.step``.

    Nothing else runs between the two clock reads: the solver call is not wrapped and no
    QP is copied here (the checked pass does both). Back to back (the default) the step
    runs with warm caches; ``paced``, every base tick first sleeps to its deadline on the
    base-tick grid as the service's clock does, which is how the step runs in the service
    (idle between ticks) — the figures are then several times larger (docs/benchmarks.md);
    ``cold``, every fin step follows a read of 64 MiB, which evicts the step's code and data
    from every cache level (the cost the paced step approaches when the host evicts them).
    """
    law = build_eso_mpc(cfg)
    pd = swash_pd_from_config(cfg)
    _warm_up(law, pd, rec, cfg)
    sv = law.solver
    cmd_l, fin_l, swm_l = rec
    dec = round(cfg.fin_loop_period_s / cfg.base_tick_s)
    n_rec = _fin_steps(rec, dec)
    observing = law.observer_substeps > 1
    observe = law.observe
    observe_ns = np.empty((steps, dec - 1) if observing else (0, 0), dtype=np.int64)
    step_ns = np.empty(steps, dtype=np.int64)
    cpu_ns = np.empty(steps, dtype=np.int64)
    setpoint = np.empty(steps)
    solved = np.zeros(steps, dtype=bool)
    iters = np.zeros(steps, dtype=np.int64)
    fallback = np.zeros(steps, dtype=bool)
    perf = time.perf_counter_ns
    cpu = time.thread_time_ns
    tick_ns = round(cfg.base_tick_s * 1e9)
    clock = RealClock()
    sleep_until = clock.sleep_until
    deadline = time.monotonic_ns() + tick_ns
    evict = np.ones(EVICT_BYTES // 8) if cold else None
    gc.collect()
    gc.freeze()  # as the service does after start-up (realtime.gc_freeze)
    for k in range(steps):
        i = (k % n_rec) * dec
        if i == 0:
            law.reset(fin_l[0], swm_l[0])
            pd.reset(0.0)
        if paced:
            sleep_until(deadline)
            deadline += tick_ns
        elif evict is not None:
            evict.sum()
        c0 = cpu()
        t0 = perf()
        sp = law.step(cmd_l[i], fin_l[i], swm_l[i])
        pd.step(sp, swm_l[i])
        step_ns[k] = perf() - t0
        cpu_ns[k] = cpu() - c0
        if observing:  # the ticks up to the next fin step: each observation timed alone
            row = observe_ns[k]
            for j in range(1, dec):
                if paced:
                    sleep_until(deadline)
                    deadline += tick_ns
                t0 = perf()
                observe(fin_l[i + j], swm_l[i + j])
                row[j - 1] = perf() - t0
        setpoint[k] = sp
        solved[k] = not sv.skipped
        iters[k] = sv.iterations
        fallback[k] = sv.last_fallback
    gc.unfreeze()
    return {
        "step_ns": step_ns,
        "observe_ns": observe_ns.ravel(),
        "cpu_ns": cpu_ns,
        "setpoint": setpoint,
        "solved": solved,
        "iters": iters[solved],
        "fallbacks": fallback,
    }


def _warm_up(law, pd, rec: Recording, cfg: ControllerConfig) -> None:
    """Run the first ``WARM_UP_STEPS`` fin steps of the recording untimed (then the timed
    pass resets the law at its first step, as on every lap of the recording)."""
    cmd_l, fin_l, swm_l = rec
    dec = round(cfg.fin_loop_period_s / cfg.base_tick_s)
    law.reset(fin_l[0], swm_l[0])
    pd.reset(0.0)
    for k in range(min(WARM_UP_STEPS, _fin_steps(rec, dec))):
        i = k * dec
        pd.step(law.step(cmd_l[i], fin_l[i], swm_l[i]), swm_l[i])
        if law.observer_substeps > 1:
            for j in range(1, dec):
                law.observe(fin_l[i + j], swm_l[i + j])


def _checked_pass(
    cfg: ControllerConfig, rec: Recording, steps: int
) -> tuple[CondensedMpc, dict[str, np.ndarray]]:
    """The same replay through another fresh law + PD, the solver call timed, every QP kept.

    The reference solves after the loop, on each step's QP kept in preallocated rows: solving
    it in between would time the step after a quadprog call (its caches), and new arrays each
    step (garbage, collections) would time the bench, not the step.
    """
    law = build_eso_mpc(cfg)
    pd = swash_pd_from_config(cfg)
    sv = law.solver
    mpc = law.mpc
    be = sv.backend
    inner = be.solve
    qp_ns: list[int] = []

    def timed_solve(g, lb, ub):  # wraps the backend: time only the solver call
        t0 = time.perf_counter_ns()
        ok = inner(g, lb, ub)
        qp_ns.append(time.perf_counter_ns() - t0)
        return ok

    be.solve = timed_solve  # type: ignore[method-assign]
    cmd_l, fin_l, swm_l = rec
    dec = round(cfg.fin_loop_period_s / cfg.base_tick_s)
    n_rec = _fin_steps(rec, dec)
    observing = law.observer_substeps > 1
    lo0, hi0 = mpc.bounds()
    qp_g = np.empty((steps, mpc.g.size))
    qp_lo = np.empty((steps, lo0.size))
    qp_hi = np.empty((steps, hi0.size))
    qp_sigma = np.empty((steps, sv.eta.size))
    setpoint = np.empty(steps)
    gc.collect()
    gc.freeze()
    for k in range(steps):
        i = (k % n_rec) * dec
        if i == 0:
            law.reset(fin_l[0], swm_l[0])
            pd.reset(0.0)
        sp = law.step(cmd_l[i], fin_l[i], swm_l[i])
        pd.step(sp, swm_l[i])
        setpoint[k] = sp
        lo, hi = mpc.bounds()
        qp_g[k] = mpc.g
        qp_lo[k] = lo
        qp_hi[k] = hi
        qp_sigma[k] = sv.eta
        if observing:
            for j in range(1, dec):
                law.observe(fin_l[i + j], swm_l[i + j])
    gc.unfreeze()
    return mpc, {
        "qp_ns": np.array(qp_ns),
        "g": qp_g,
        "lo": qp_lo,
        "hi": qp_hi,
        "sigma": qp_sigma,
        "setpoint": setpoint,
    }


def main(args: argparse.Namespace) -> int:
    overrides = [f"mpc.horizon={args.horizon}", f"mpc.solver.backend={args.backend}", *args.set]
    cfg = load_controller_config(overrides=overrides)
    if args.source == "hil":
        cmd, fin, swm = _record_hil(overrides)
    else:
        cmd, fin, swm = _record_nominal(cfg)
    rec = (cmd.tolist(), fin.tolist(), swm.tolist())
    if args.paced and args.cold:
        print("fincontroller bench step: --paced and --cold are alternatives", file=sys.stderr)
        return 2
    timed = _timed_pass(cfg, rec, args.steps, args.paced, args.cold)
    mpc, checked = _checked_pass(cfg, rec, args.steps)
    ref = QuadprogReference(mpc.H_eta, mpc.L_eta)  # the paper's unreduced QP
    max_diff = 0.0
    for g, lo, hi, sigma in zip(
        checked["g"], checked["lo"], checked["hi"], checked["sigma"], strict=True
    ):
        if ref.solve(*mpc.eta_problem_of(g, lo, hi)):
            max_diff = max(max_diff, float(np.max(np.abs(mpc.eta_of(sigma) - ref.x))))
        else:
            max_diff = math.inf
    # the checked pass must have run the same steps as the timed one (the same set-points)
    replay_diff = float(np.max(np.abs(timed["setpoint"] - checked["setpoint"])))
    step_ns, cpu_ns, solved = timed["step_ns"], timed["cpu_ns"], timed["solved"]
    qp_ns = checked["qp_ns"]
    it = timed["iters"]
    fallbacks = int(timed["fallbacks"].sum())
    us = step_ns / 1e3
    qp_us = qp_ns / 1e3
    mc = cfg.mpc
    assert mc is not None  # load_controller_config builds the default mpc section
    out = {
        # what ran (a --set of mpc.horizon or mpc.solver.backend wins over the flags)
        "horizon": mc.horizon,
        "backend": mc.solver.backend,
        "steps": args.steps,
        "paced": bool(args.paced),
        "cold": bool(args.cold),
        "fin_step_us": _stats(us),
        "fin_step_cpu_us": _stats(cpu_ns / 1e3),
        # one ESO sub-step on a base tick between fin steps (mpc.eso.rate: base_tick)
        "observe_us": _stats(timed["observe_ns"] / 1e3) if timed["observe_ns"].size else None,
        # the same steps split by whether the QP was skipped or solved
        "fin_step_skipped_us": _stats(us[~solved]),
        "fin_step_solved_us": _stats(us[solved]),
        "qp_solve_us": _stats(qp_us),
        "qp_iterations": {
            "p50": _pct(it, 50),
            "max": int(it.max()) if it.size else None,
        },
        "qp_skipped_fraction": 1.0 - solved.sum() / args.steps,
        "qp_fallbacks": fallbacks,
        "max_abs_diff_vs_reference": max_diff,
        "setpoint_diff_timed_vs_checked": replay_diff,
        "source": args.source,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for key, val in out.items():
            print(f"{key}: {val}")
    return 0
