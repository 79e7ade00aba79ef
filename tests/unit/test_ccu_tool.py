"""The HIL CCU tool (``fin-hil ccu``): clear exits without a controller, on a signal, and
its frames on their DBC cycle before the scenario starts."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from hil.ccu import Cadence

REPO = Path(__file__).resolve().parents[2]
CMD = [sys.executable, "-m", "hil.cli", "ccu", "--scenario", "step-0-40"]


def test_no_controller_is_exit_1_with_a_message_not_a_traceback() -> None:
    """Before: a RuntimeError traceback (exit 1) after a fixed 10 s."""
    t0 = time.monotonic()
    r = subprocess.run(
        [*CMD, "--ready-timeout", "0.3"], capture_output=True, text=True, cwd=REPO, timeout=60
    )
    assert r.returncode == 1, r.stderr
    assert "never reached STANDBY within 0.3 s" in r.stderr and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 30.0


def test_sigint_while_waiting_for_the_controller_exits_130_at_once() -> None:
    """Before: the wait ended, but the mode requests went on for ~3 s and ended in a
    RuntimeError traceback (exit 1)."""
    proc = subprocess.Popen(CMD, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        time.sleep(2.0)  # imports done, waiting for STANDBY
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.communicate()[1].decode()
    assert code == 130 and elapsed < 1.0, (code, elapsed, err)
    assert "interrupted" in err and "Traceback" not in err


def test_the_cadence_keeps_the_period_on_average_whatever_each_cycle_costs() -> None:
    """Before: sleep(period) after each cycle: 10.4 ms instead of 10 ms per CCU frame."""
    cadence = Cadence(0.01)
    t0 = time.monotonic()
    for _ in range(50):
        time.sleep(0.003)  # the cycle's own work
        cadence.wait()
    mean = (time.monotonic() - t0) / 50
    assert 0.0099 < mean < 0.0125, mean  # a plain sleep would give ≥ 0.013 (generous: a stall)


def test_a_ccu_whose_bus_is_down_says_so_when_the_controller_never_answers() -> None:
    """Before: a CCU on a port that does not exist said only that the controller never
    reached STANDBY (status UNKNOWN), as if the controller were at fault."""
    import pytest

    from fincontroller.can.bus import BusConfig, ManagedBus
    from hil.ccu import Ccu, ControllerNotReadyError, run_scenario
    from hil.scenarios import get_scenario

    bus = ManagedBus(BusConfig(interface="serial", channel="/nonexistent/ccu-port"))
    try:
        with pytest.raises(ControllerNotReadyError, match="the CCU's own bus is down"):
            run_scenario(Ccu(bus), get_scenario("step-0-40"), ready_timeout_s=0.1)
    finally:
        bus.close()


def test_after_a_stall_of_its_own_the_ccu_sends_the_newest_command_not_a_burst() -> None:
    """Before: the playback loop sent every command whose deadline a 100 ms stall had
    passed, ten in 0.02 ms, up to 90 ms old. Now only the newest; the skipped samples are
    recorded as in force for no time (their time is the newest's send time)."""
    import numpy as np

    from hil.ccu import run_scenario
    from hil.scenarios import get_scenario

    class StallingCcu:
        period_s = 0.01

        def __init__(self) -> None:
            self.mode_request, self.command_deg, self.speed_kn = "NO_REQUEST", 0.0, 0.0
            self.sends: list[tuple[float, float]] = []

        @property
        def status_mode(self) -> str:
            return "STANDBY" if self.mode_request == "NO_REQUEST" else self.mode_request

        def cycle(self) -> None:
            self.sends.append((time.monotonic(), self.command_deg))
            if len(self.sends) == 60:
                time.sleep(0.1)  # this process stalls for 100 ms

    ccu = StallingCcu()
    trace = run_scenario(ccu, get_scenario("step-0-40"), lead_in_s=0.0)
    t = np.array([s[0] for s in ccu.sends])
    gaps = np.diff(t[40:])  # the playback (after the mode request's cycles)
    assert gaps.max() > 0.09  # the stall
    # no burst after it (before: 9 frames within 0.02 ms); a late wake-up can put one frame
    # close to the next deadline, so a few short gaps are allowed
    assert np.count_nonzero(gaps < 0.001) <= 3
    assert np.all(np.diff(trace["t_mono"]) >= 0) and len(trace["t_mono"]) == 260
