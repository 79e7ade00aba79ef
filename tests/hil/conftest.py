"""HIL fixtures: the rig of hil/rig.py (real daemon, plant node, hub) and a bus listener.

Transport: ``serial`` ptys through the hub by default; ``FIN_HIL_TRANSPORT=socketcan`` uses
``vcan0`` where the kernel has it. Reproduce a single case with, e.g.::

    .venv/bin/pytest -m hil tests/hil/test_hil.py::test_step_with_mpc_over_can -s
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import Codec, E2EError
from fincontroller.faults import mask_to_faults
from hil.rig import LISTENER, HilRig, vcan_available
from hil.stalls import Stall, read_stalls

TRANSPORT = os.environ.get("FIN_HIL_TRANSPORT", "serial")

#: A stall of the rig's own plant node or CAN hub at least this long voids a HIL test's run:
#: the sensor frames stopped for half the HIL sensor timeout (deploy/hil.yaml: 200 ms) in one
#: piece, which with this VM's other delays reaches the timeout — the daemon's trip is then
#: the right answer. A test that fails after such a stall runs again, up to RIG_RERUNS times;
#: a failure without one fails at once. Stalls of the daemon itself never void a run.
RIG_STALL_MS = 100.0
RIG_RERUNS = 2


class _Attempt:
    """What the rerun condition needs to know about the running attempt of a HIL test."""

    def __init__(self) -> None:
        self.nodeid = ""
        self.start = math.inf  # no attempt running: no stall counts
        self.failed_at = math.inf  # when the attempt's first failing report was made
        self.dirs: list[Path] = []  # its rig folders (function-scoped: tmp_path)
        self.pending: str | None = None  # its summary line, kept if it is rerun


_attempt = _Attempt()
_shared_dirs: list[Path] = []  # folders of module-scoped rigs that are up
_voided: list[str] = []  # one line per rerun, for the terminal summary


def rig_stalled(error: BaseException | None = None) -> bool:
    """The rerun condition (pytest-rerunfailures): did a rig process of the failed attempt
    report a stall ≥ RIG_STALL_MS (hil/stalls.py) that began during the attempt and before
    its failure?"""
    if error is None:
        return False
    a = _attempt
    dirs = [*a.dirs, *_shared_dirs]
    logs = [p for d in dirs for name in ("plant.log", "hub.log") for p in Path(d).rglob(name)]
    stalls: list[Stall] = [
        st
        for st in read_stalls(logs, a.start, RIG_STALL_MS)
        if a.start <= st.end_mono - 1e-3 * st.ms <= a.failed_at
    ]
    if stalls:
        worst = max(stalls, key=lambda st: st.ms)
        failure = " ".join(f"{type(error).__name__}: {error}".split())[:200]
        a.pending = (
            f"{a.nodeid}: {len(stalls)} rig stall(s) ≥ {RIG_STALL_MS:.0f} ms, longest "
            f"{worst.who} {worst.ms:.0f} ms; the failure: {failure}"
        )
    return bool(stalls)


#: the HIL tests' marker: rerun only a failure that follows a rig stall
rerun_if_rig_stalled = pytest.mark.flaky(reruns=RIG_RERUNS, condition=rig_stalled)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """A new attempt: before any of its fixtures, module-scoped ones included."""
    global _attempt
    _attempt = _Attempt()
    _attempt.nodeid = item.nodeid
    _attempt.start = time.monotonic()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    report = yield
    if report.failed and _attempt.failed_at == math.inf:
        _attempt.failed_at = time.monotonic()
    return report


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.outcome == "rerun" and _attempt.pending is not None:
        _voided.append(_attempt.pending)  # listed only for attempts that were rerun
        _attempt.pending = None


@pytest.fixture(autouse=True)
def _rig_attempt(tmp_path: Path) -> Iterator[None]:
    _attempt.dirs.append(tmp_path)
    yield


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _voided:
        terminalreporter.section("HIL runs voided by a stall of the rig (then rerun)")
        for line in _voided:
            terminalreporter.write_line(line)


def _skip_reason() -> str | None:
    if TRANSPORT == "socketcan" and not vcan_available():
        return "FIN_HIL_TRANSPORT=socketcan but there is no vcan0 (kernel without vcan)"
    return None


class Listener:
    """Reads the bus on its own port: controller status, valve commands, sensor frames."""

    def __init__(self, rig: HilRig) -> None:
        cfg = BusConfig(interface=rig.transport, channel=rig.channel(LISTENER))
        self.bus = ManagedBus(cfg)
        self.codec = Codec()
        self.decoder = self.codec.decoder(
            ("ControllerStatus", "ValveCommand", "FinAngleSensor", "SwashAngleSensor")
        )
        self.lock = threading.Lock()
        self.status: list[tuple[float, dict[str, float]]] = []
        self.valve: list[tuple[float, float, float]] = []  # t, enable, mA
        self.swash: list[tuple[float, float]] = []
        self.fin: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            frames = self.bus.drain(2000)
            now = time.monotonic()
            with self.lock:
                for msg in frames:
                    try:
                        d = self.decoder.decode(msg)
                    except E2EError:
                        continue
                    if d is None:
                        continue
                    name, sig = d
                    if name == "ControllerStatus":
                        self.status.append((now, sig))
                    elif name == "ValveCommand":
                        self.valve.append((now, sig["ValveEnable"], sig["ValveCurrent"]))
                    elif name == "SwashAngleSensor":
                        self.swash.append((now, sig["SwashAngle"]))
                    else:
                        self.fin.append((now, sig["FinAngle"]))
            if not self.bus.healthy:
                self.bus.reconnect(now)
            time.sleep(0.002)

    def status_faults_since(self, t0: float) -> set[str]:
        with self.lock:
            out: set[str] = set()
            for t, sig in self.status:
                if t >= t0:
                    out |= set(mask_to_faults(int(sig["ActiveFaults"])))
            return out

    def first_neutral_after(self, t0: float) -> float | None:
        """Time of the first neutral valve command after ``t0`` that stays neutral."""
        with self.lock:
            cmds = [(t, en, ma) for t, en, ma in self.valve if t >= t0]
        first = None
        for t, en, ma in cmds:
            neutral = en == 0 and ma == 0.0  # the daemon's neutral: disabled and 0 mA
            if neutral and first is None:
                first = t
            elif not neutral:
                first = None
        return first

    def swash_range_since(self, t0: float) -> float:
        with self.lock:
            vals = [v for t, v in self.swash if t >= t0]
        return (max(vals) - min(vals)) if vals else math.nan

    def fin_range_since(self, t0: float) -> float:
        with self.lock:
            vals = [v for t, v in self.fin if t >= t0]
        return (max(vals) - min(vals)) if vals else math.nan

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.close()


class Session:
    """A running rig with helpers for the tests."""

    def __init__(self, rig: HilRig, listener: Listener) -> None:
        self.rig = rig
        self.listener = listener
        self.fault_file = rig.workdir / "faults.json"

    def inject(self, *specs: str) -> float:
        """Replace the plant's injected faults now; returns the monotonic time of the request."""
        self.fault_file.write_text(json.dumps(list(specs)))
        assert self.rig.plant is not None
        t = time.monotonic()
        self.rig.plant.send_signal(signal.SIGUSR1)
        return t

    def local_setpoint(self, deg: float) -> None:
        rig = self.rig
        for args in (("authority", "local"), ("mode", "local"), ("setpoint", str(deg))):
            rc, out = rig.finctl(*args)
            assert rc == 0, f"finctl {' '.join(args)}: {out}"

    def fin_deg(self) -> float:
        return float(self.rig.status()["fin_angle_deg"])

    def reset_to_standby(self, timeout_s: float = 5.0) -> None:
        """Reset until the daemon accepts it (the cause must be gone) and is in STANDBY."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.rig.status()
            if st["mode"] == "STANDBY" and not st["faults"]:
                return
            self.rig.finctl(
                "reset" if st["mode"] == "FAULT" else "mode",
                *(() if st["mode"] == "FAULT" else ("standby",)),
            )
            time.sleep(0.1)
        raise AssertionError(f"reset not accepted: {self.rig.status()}")


def start_session(
    workdir: Path, controller: str = "pid1", plant_faults: tuple[str, ...] = ()
) -> Session:
    rig = HilRig(workdir, transport=TRANSPORT, controller=controller)
    try:
        rig.start_bus()
        rig.start_plant(plant_faults, extra=[f"node.fault_file={workdir / 'faults.json'}"])
        time.sleep(0.3)
        rig.start_daemon()
        rig.wait_for(lambda s: s["mode"] == "STANDBY", 5.0)
        return Session(rig, Listener(rig))
    except BaseException:
        rig.close()  # no processes left behind by a start that failed
        raise


@contextlib.contextmanager
def running_session(workdir: Path) -> Iterator[Session]:
    """A started rig with its listener, closed on the way out."""
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    s = start_session(workdir)
    try:
        yield s
    finally:
        s.listener.close()
        s.rig.close()


@pytest.fixture
def session(tmp_path: Path) -> Iterator[Session]:
    with running_session(tmp_path) as s:
        yield s


@pytest.fixture(scope="module")
def shared_session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    folder = tmp_path_factory.mktemp("hil")
    _shared_dirs.append(folder)
    try:
        with running_session(folder) as s:
            yield s
    finally:
        _shared_dirs.remove(folder)
