"""The HIL rig: the real daemon, the plant node and the CCU in separate processes on one bus.

Used by ``fin-hil demo`` and the HIL tests. Transports (one option for everything):

* ``serial`` — python-can's serial framing over one pseudo-terminal per node, joined by
  the hub of :mod:`hil.canhub` (works on kernels without CAN support);
* ``socketcan`` — the kernel's ``vcan0`` (where the kernel has vcan; see deploy/vcan-up.sh).

The plant node writes its ground truth (``plant.npz``) and each CCU run its command
(``ccu-<scenario>.npz``) on the shared monotonic clock; :func:`hil_metrics` turns them into
the same metrics as the offline simulator.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fincontroller.can.codec import LOOP_RECEIVES, Codec
from hil.params import load_plant_params
from hil.scenarios import Scenario, get_scenario
from hil.sim import scenario_metrics

ROOT = Path(__file__).resolve().parent.parent
DAEMON_CONFIG = ROOT / "deploy" / "hil.yaml"
TRANSPORTS = ("serial", "socketcan")
PLANT, DAEMON, CCU, LOGGER, LISTENER, INJECTOR = 0, 1, 2, 3, 4, 5
PORTS = 6
ACCEPT = {
    PLANT: ("ValveCommand", "CcuCommand"),
    DAEMON: LOOP_RECEIVES,  # what the daemon's own bus accepts (CcuHeartbeat was left out)
    CCU: ("ControllerStatus",),
    LISTENER: ("ControllerStatus", "ValveCommand", "FinAngleSensor", "SwashAngleSensor"),
}  # the logger (port 3) records everything; the injector (port 5) only sends


def vcan_available(channel: str = "vcan0") -> bool:
    return Path(f"/sys/class/net/{channel}").exists()


def _sets(items: Iterable[str]) -> list[str]:
    return [arg for s in items for arg in ("--set", s)]


def _bin(name: str) -> str:
    """A console script of this environment (the venv's bin folder, else PATH)."""
    cand = Path(sys.executable).with_name(name)
    return str(cand) if cand.exists() else name


class HilRig:
    """Start, drive and stop the processes of one HIL session."""

    def __init__(
        self,
        workdir: str | os.PathLike[str],
        *,
        transport: str = "serial",
        controller: str = "mpc",
        daemon_set: Sequence[str] = (),
        realtime: bool = True,
    ) -> None:
        if transport == "virtual":
            raise ValueError(
                "transport 'virtual' is in-process only and cannot reach the daemon's own "
                "process; use serial (ptys, any kernel) or socketcan (vcan0)"
            )
        if transport not in TRANSPORTS:
            raise ValueError(f"transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
        if transport == "socketcan" and not vcan_available():
            raise RuntimeError("socketcan: no vcan0 here (kernel without vcan); use serial")
        self.workdir = Path(workdir).resolve()  # the daemon's socket path must be absolute
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.transport = transport
        self.controller = controller
        self.daemon_set = list(daemon_set)
        # SCHED_FIFO for the rig's processes where permitted (root); each process takes its
        # priority itself after its set-up (``--fifo``, hil/rtprio.py): a start-up under chrt
        # ran the interpreter's imports at real-time priority (docs/hil.md)
        self.realtime = realtime and os.geteuid() == 0
        self.socket = str(self.workdir / "fin.sock")
        self.hub: subprocess.Popen[bytes] | None = None
        self.plant: subprocess.Popen[bytes] | None = None
        self.daemon: subprocess.Popen[bytes] | None = None
        self.logger: subprocess.Popen[bytes] | None = None
        self._logs: list[Any] = []

    # -- bus
    def channel(self, node: int) -> str:
        if self.transport == "socketcan":
            return "vcan0"
        return str(self.workdir / "bus" / f"port{node}")

    def can_set(self, node: int) -> list[str]:
        return [f"can.interface={self.transport}", f"can.channel={self.channel(node)}"]

    def start_bus(self, ports: int = PORTS, wait_s: float = 5.0) -> None:
        """The serial hub in a process of its own, at the highest real-time priority: a node
        whose pty the hub does not drain blocks in its write (measured: plant stalls of
        ~200 ms with the hub below the daemon)."""
        if self.transport != "serial":
            return
        argv = [sys.executable, "-m", "hil.canhub", "--ports", str(ports),
                "--dir", str(self.workdir / "bus")]  # fmt: skip
        # The acceptance filters a CAN controller (or socketcan's can_filters) would apply.
        for port, names in ACCEPT.items():
            ids = ",".join(hex(i) for i in Codec().frame_ids(names))
            argv += ["--filter", f"{port}={ids}"]
        self.hub = self._spawn("hub", argv, fifo=50)
        deadline = time.monotonic() + wait_s
        while not all(Path(self.channel(i)).exists() for i in range(ports)):
            if time.monotonic() > deadline or self.hub.poll() is not None:
                raise RuntimeError(f"CAN hub did not start: {self.tail('hub')}")
            time.sleep(0.02)

    def _spawn(self, name: str, argv: list[str], fifo: int | None) -> subprocess.Popen[bytes]:
        """Start a node; ``fifo``: the SCHED_FIFO priority it takes after its set-up."""
        if fifo and self.realtime:
            argv = [*argv, "--fifo", str(fifo)]
        log = open(self.workdir / f"{name}.log", "ab")  # noqa: SIM115 - closed in close()
        self._logs.append(log)
        return subprocess.Popen(argv, stdout=log, stderr=log, stdin=subprocess.DEVNULL)

    # -- plant
    def start_plant(self, faults: Iterable[str] = (), extra: Iterable[str] = ()) -> None:
        argv = [_bin("fin-hil"), "plant", *_sets(self.can_set(PLANT))]
        argv += ["--set", f"node.trace={self.workdir / 'plant.npz'}"]
        argv += ["--set", "node.valve_timeout_s=0.2"]  # the VM's stalls, see deploy/hil.yaml
        for s in extra:
            argv += ["--set", s]
        for f in faults:
            argv += ["--fault", f]
        self.plant = self._spawn("plant", argv, fifo=45)

    def stop_plant(self, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> int | None:
        if self.plant is None:
            return None
        self.plant.send_signal(sig)
        rc = self.plant.wait(timeout_s)  # on a timeout the handle stays: close() kills it
        self.plant = None
        return rc

    # -- daemon
    def daemon_argv(self) -> list[str]:
        argv = [_bin("fincontroller"), "run", "--config", str(DAEMON_CONFIG)]
        sets = [
            *self.can_set(DAEMON),
            f"service.socket={self.socket}",
            f"controller.name={self.controller}",
        ]
        if not self.realtime:
            sets.append("realtime.sched_fifo_priority=null")
        for s in [*sets, *self.daemon_set]:
            argv += ["--set", s]
        return argv

    def start_daemon(self, wait_s: float = 15.0) -> None:
        self.daemon = self._spawn("daemon", self.daemon_argv(), fifo=None)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if self.daemon.poll() is not None:
                raise RuntimeError(
                    f"daemon exited with {self.daemon.returncode}: {self.tail('daemon')}"
                )
            rc, _ = self.finctl("status", "--json")
            if rc == 0:
                return
            time.sleep(0.1)
        raise RuntimeError(f"daemon did not answer on {self.socket}: {self.tail('daemon')}")

    def stop_daemon(self, sig: int = signal.SIGTERM, timeout_s: float = 5.0) -> tuple[int, float]:
        assert self.daemon is not None
        t0 = time.monotonic()
        self.daemon.send_signal(sig)
        rc = self.daemon.wait(timeout_s)
        self.daemon = None
        return rc, time.monotonic() - t0

    def finctl(self, *args: str, timeout_s: float = 5.0) -> tuple[int, Any]:
        """Run ``finctl --socket … ARGS``; parsed JSON when ``--json`` is among the args."""
        r = subprocess.run(
            [_bin("finctl"), "--socket", self.socket, *args],
            capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip
        out: Any = r.stdout if r.returncode == 0 else (r.stdout + r.stderr)
        if r.returncode == 0 and "--json" in args:
            out = json.loads(r.stdout)
        return r.returncode, out

    def status(self) -> dict[str, Any]:
        rc, out = self.finctl("status", "--json")
        if rc != 0:
            raise RuntimeError(f"finctl status failed: {out}")
        return out

    def wait_for(self, pred: Any, timeout_s: float, poll_s: float = 0.05) -> dict[str, Any]:
        """Poll status until ``pred(status)``; returns the status that satisfied it."""
        deadline = time.monotonic() + timeout_s
        last: dict[str, Any] = {}
        while time.monotonic() < deadline:
            with contextlib.suppress(RuntimeError, subprocess.TimeoutExpired):
                last = self.status()
                if pred(last):
                    return last
            time.sleep(poll_s)
        raise TimeoutError(f"condition not met within {timeout_s} s; last status: {last}")

    # -- CCU
    def run_ccu(
        self,
        scenario: str,
        lead_in_s: float = 2.0,
        timeout_s: float | None = None,
        show_progress: bool = False,
    ) -> Path:
        sc = get_scenario(scenario)
        trace = self.workdir / f"ccu-{scenario}.npz"
        argv = [_bin("fin-hil"), "ccu", "--scenario", scenario, "--lead-in", str(lead_in_s),
                "--trace", str(trace), *_sets(self.can_set(CCU))]  # fmt: skip
        if self.realtime:  # taken after its set-up (hil/rtprio.py), as _spawn's nodes do
            argv += ["--fifo", "30"]
        limit = timeout_s or (sc.duration_s + lead_in_s + 30.0)
        r = subprocess.run(
            argv, stdout=subprocess.PIPE, stderr=None if show_progress else subprocess.PIPE,
            text=True, timeout=limit,
        )  # fmt: skip
        if r.returncode != 0:
            raise RuntimeError(f"fin-hil ccu {scenario} failed: {(r.stderr or '')[-2000:]}")
        return trace

    # -- CAN log
    def start_logger(self, path: str | os.PathLike[str]) -> None:
        """Record the bus (python-can format chosen by the suffix: .asc, .blf, …)."""
        argv = [sys.executable, "-m", "hil.canlog", str(path), *_sets(self.can_set(LOGGER))]
        self.logger = self._spawn("canlog", argv, fifo=20)

    def stop_logger(self) -> None:
        if self.logger is not None:
            self.logger.send_signal(signal.SIGINT)
            self.logger.wait(5.0)
            self.logger = None

    # -- life cycle
    def tail(self, name: str, n: int = 2000) -> str:
        p = self.workdir / f"{name}.log"
        return p.read_text(errors="replace")[-n:] if p.exists() else ""

    def close(self) -> None:
        for proc in (self.daemon, self.plant, self.logger, self.hub):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
        self.daemon = self.plant = self.logger = self.hub = None
        for log in self._logs:
            log.close()
        self._logs.clear()

    def __enter__(self) -> HilRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_plant_trace(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def hil_metrics(
    sc: Scenario | str, ccu_trace: str | os.PathLike[str], plant: dict[str, np.ndarray]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Metrics of one CCU run from the plant's ground truth, on the plant's own time axis.

    The plant node's time stands still while its process is stalled (hil/node.py), so the
    CCU's wall-clock schedule is mapped onto plant time: a stall of the simulator does not
    count against the controller, a stall of the controller (the plant runs on) does.
    """
    sc = get_scenario(sc) if isinstance(sc, str) else sc
    with np.load(ccu_trace) as z:
        c_wall, c_sched, c_cmd = z["t_mono"], z["t_s"], z["command_rad"]
    t_wall, t_sim = plant["t_mono"], plant["t_sim"]
    w = (t_wall >= c_wall[0] - 0.05) & (t_wall <= c_wall[-1] + 0.05)
    if w.sum() < 0.5 * 1000 * (c_wall[-1] - c_wall[0]):
        raise RuntimeError(f"{sc.name}: the plant trace does not cover the CCU run")

    def sim_at(tw: Any) -> Any:  # wall clock → plant time, relative to the run's start
        return np.interp(tw, t_wall[w], t_sim[w]) - np.interp(c_wall[0], t_wall[w], t_sim[w])

    c_at = sim_at(c_wall)  # when each command reached the plant's timeline
    t = np.arange(0.0, float(c_at[-1]), 0.001)
    t_rel = t_sim[w] - np.interp(c_wall[0], t_wall[w], t_sim[w])
    fin = np.interp(t, t_rel, plant["fin_rad"][w])
    swash = np.interp(t, t_rel, plant["swash_rad"][w])
    idx = np.clip(np.searchsorted(c_at, t, side="right") - 1, 0, len(c_cmd) - 1)
    tr = {"t_s": t, "fin_rad": fin, "command_rad": c_cmd[idx], "swash_rad": swash}
    # the scenario's step times, as the plant saw them
    steps = tuple(
        dataclasses.replace(st, t_s=float(np.interp(st.t_s, c_sched, c_at))) for st in sc.steps
    )
    shifted = dataclasses.replace(sc, steps=steps)
    extremes = {
        "max_abs_fin_rad": float(np.max(np.abs(plant["fin_rad"][w]))),
        "max_abs_swash_rad": float(np.max(np.abs(plant["swash_rad"][w]))),
        "max_pressure_pa": float(np.max(np.maximum(plant["p_a_pa"][w], plant["p_b_pa"][w]))),
        "stop_contact_s": 0.001
        * float(np.count_nonzero(np.abs(plant["fin_rad"][w]) > math.radians(45.0))),
    }
    m = scenario_metrics(shifted, tr, load_plant_params(), extremes)
    # the longest time the plant node itself did not run (its time stood still meanwhile)
    m["plant_stall_max_ms"] = round(1e3 * float(np.max(np.diff(t_wall[w]))), 1)
    return m, tr
