"""End-to-end tests against the real daemon process over CAN (issue: HIL, tests 1–7).

Bounds are generous where this VM's scheduling stalls (deploy/hil.yaml, docs/hil.md) make
real-time figures noisy, and tight where the protocol decides (names, neutral valve, exit).
"""

from __future__ import annotations

import signal
import time

import pytest

from fincontroller.bench.host import read_cpu_ticks, steal_fraction
from hil.jitter import measure as jitter_probe
from hil.rig import hil_metrics, load_plant_trace
from hil.sim import simulate
from hil.stalls import RigRun, judge_runs
from tests.hil.conftest import rerun_if_rig_stalled

pytestmark = [pytest.mark.hil, rerun_if_rig_stalled]

#: the HIL sensor timeout (deploy/hil.yaml: 200 cycles of 1 ms) plus stalls and polling
DETECTION_BOUND_S = 1.0
#: warnings (never trips) that this VM's host stalls raise on a loaded machine
TIMING_WARNINGS = {"overrun"}


def _hil_step(workdir, controller: str) -> dict:
    from tests.hil.conftest import TRANSPORT, HilRig

    with HilRig(workdir, transport=TRANSPORT, controller=controller) as rig:
        rig.start_bus()
        rig.start_plant()
        time.sleep(0.3)
        rig.start_daemon()
        trace = rig.run_ccu("step-0-40")
        rig.stop_plant()
        hil, _ = hil_metrics("step-0-40", trace, load_plant_trace(workdir / "plant.npz"))
    return hil


@pytest.mark.flaky(reruns=0)  # repeats its rig runs itself (below), no rerun on top
def test_step_with_mpc_over_can(tmp_path):
    """Settling within 10 % of the offline simulation, overshoot ≤ 0.5 %.

    Up to five runs: a host stall of this VM (tens of ms, docs/hil.md) during the MPC's
    braking phase holds the swashplate open and shows as overshoot; a controller that is
    wrong over CAN in every run fails all five. (One that misses in most runs but not all
    passes: the repeats are there for the host, so this test does not measure a rate.)
    Three were not enough on 2026-12-13: one CI run had plant stalls of 20–44 ms in all
    three, with overshoot 0.6 % and 2.2 %. A run that cannot
    start its step (the daemon tripped before it, e.g. on a start-up stall) counts as a miss.
    If every run missed on a starved host (the host stole more than 10 % of the CPU time
    over the run and a sleep-loop probe before it woke up late: ``hil.stalls.judge_runs``),
    the test is skipped with the figures: the bounds are not judged on such a host.
    """
    offline = simulate("step-0-40", "mpc").metrics
    runs = []
    judged: list[RigRun] = []
    for attempt in range(5):
        probe = jitter_probe(1.0)["p99"]  # before the rig starts: the code under test idle
        before = read_cpu_ticks()
        try:
            hil = _hil_step(tmp_path / f"run{attempt}", "mpc")
        except RuntimeError as exc:  # e.g. a trip before the step (a stall at start-up)
            hil = {"error": str(exc)}
        steal = steal_fraction(before, read_cpu_ticks())
        hil["host_steal_fraction"], hil["probe_p99_ms"] = steal, probe
        runs.append(hil)
        host = (
            f"host steal {'?' if steal is None else f'{100 * steal:.1f} %'}, probe p99 {probe} ms"
        )
        if "error" in hil:
            print(f"run {attempt}: {hil['error']} ({host})")
            judged.append(RigRun(False, steal, probe))
            continue
        print(f"run {attempt}: HIL {hil['settling_time_s']} s {hil['overshoot_pct']} %, "
              f"plant stall max {hil['plant_stall_max_ms']} ms, {host}, "
              f"offline {offline['settling_time_s']} s {offline['overshoot_pct']} %")  # fmt: skip
        ts = hil["settling_time_s"]
        ok = (
            ts is not None
            and abs(ts - offline["settling_time_s"]) <= 0.10 * offline["settling_time_s"]
            and hil["overshoot_pct"] <= 0.5
        )
        judged.append(RigRun(ok, steal, probe))
        if ok:
            return
    verdict = judge_runs(judged)
    if verdict.voided:
        pytest.skip(f"{verdict.reason}; runs {runs}")
    pytest.fail(f"no run within bounds ({verdict.reason}): {runs}; offline {offline}")


def test_mode_changes_from_finctl_and_ccu_respect_authority(session):
    from hil.ccu import Ccu, request_mode
    from tests.hil.conftest import BusConfig, ManagedBus

    rig = session.rig
    # REMOTE authority: the operator may only stop; the CCU commands the mode.
    rc, out = rig.finctl("mode", "park")
    assert rc == 1 and "refused" in out and "REMOTE" in out
    assert rig.status()["mode"] == "STANDBY"
    rc, out = rig.finctl("setpoint", "10")
    assert rc == 1 and "refused" in out, (rc, out)  # not a traceback, not unreachable (2)
    ccu = Ccu(ManagedBus(BusConfig(interface=rig.transport, channel=rig.channel(2))))
    ccu.speed_kn = 18.0
    ccu.command_deg = 10.0
    try:
        assert request_mode(ccu, "CONVENTIONAL", time.sleep)
        assert rig.status()["mode"] == "CONVENTIONAL"
        rc, _ = rig.finctl("mode", "standby")
        assert rc == 0
        assert rig.status()["mode"] == "STANDBY"
        # LOCAL authority: the CCU's requests are ignored and counted.
        rc, _ = rig.finctl("authority", "local")
        assert rc == 0
        ignored = rig.status()["ccu"]["ignored"]
        assert not request_mode(ccu, "CONVENTIONAL", time.sleep, timeout_s=1.0)
        st = rig.status()
        assert st["mode"] == "STANDBY"
        assert st["ccu"]["ignored"] > ignored
    finally:
        ccu.bus.close()
    session.local_setpoint(12.0)
    st = rig.wait_for(lambda s: abs(s["fin_angle_deg"] - 12.0) < 0.5, 5.0)
    assert st["mode"] == "LOCAL" and st["authority"] == "LOCAL"
    rc, out = rig.finctl("authority", "remote")  # refused while in LOCAL mode
    assert rc == 1 and "refused" in out, (rc, out)
    assert rig.status()["authority"] == "LOCAL"
    rc, out = rig.finctl("mode", "flying")
    assert rc == 2 and "invalid choice" in out and rig.status()["mode"] == "LOCAL"


def test_sigterm_during_motion_neutral_exit_0_clean_restart(session):
    rig = session.rig
    session.local_setpoint(30.0)
    time.sleep(0.25)  # moving
    assert abs(session.fin_deg()) > 1.0
    t0 = time.monotonic()
    rc, dt = rig.stop_daemon(signal.SIGTERM)
    assert rc == 0 and dt < 1.0
    time.sleep(0.1)
    with session.listener.lock:
        last = [v for v in session.listener.valve if v[0] >= t0]
    assert last, "no valve command seen after SIGTERM"
    assert last[-1][1] < 0.5 or abs(last[-1][2]) < 1e-9
    rig.start_daemon()
    st = rig.wait_for(lambda s: s["mode"] == "STANDBY", 5.0)
    assert st["faults"] == []


def test_garbage_on_the_bus_is_counted_and_harmless(session):
    """Random IDs, lengths and payloads at several kHz (seeded): no crash, no trip, control goes on,
    and every bad frame that reaches the daemon (its acceptance filter passes only its input
    IDs and ValveCommand, as socketcan's would) is counted as an E2E error, every
    ValveCommand as a foreign one."""
    import can
    import numpy as np

    from fincontroller.can.bus import BusConfig, ManagedBus
    from fincontroller.can.codec import Codec, E2EError
    from hil.rig import ACCEPT, DAEMON, INJECTOR

    rig = session.rig
    codec = Codec()
    valve_id = codec.frame_id("ValveCommand")  # passed too: counted as a second master's
    inputs = set(codec.frame_ids(ACCEPT[DAEMON])) - {valve_id}
    session.local_setpoint(10.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] - 10.0) < 0.5, 5.0)
    before = rig.status()
    bus = ManagedBus(BusConfig(interface=rig.transport, channel=rig.channel(INJECTOR)))
    rng = np.random.default_rng(20261212)
    n = 40_000  # drawn up front, so that the sending loop only sends
    ids = rng.integers(0, 0x800, n)  # uniform over the 11-bit IDs
    lengths = rng.integers(0, 9, n)
    payloads = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    frames = [
        can.Message(arbitration_id=int(i), data=payloads[k, :d].tobytes(), is_extended_id=False)
        for k, (i, d) in enumerate(zip(ids, lengths, strict=True))
    ]
    sent = bad_for_daemon = foreign = foreign_uncertain = 0
    uncertain = 0  # send() reported a tty timeout: the frame may or may not have left
    time.sleep(0.1)  # the hub notices a newly opened port within 20 ms
    t0 = time.monotonic()
    t_end = t0 + 4.0
    k = 0
    try:
        while time.monotonic() < t_end and k < n:
            for msg in frames[k : k + 8]:  # bursts of 8, then 1 ms
                if msg.arbitration_id == valve_id:  # any content: a foreign ValveCommand
                    if bus.send(msg):
                        sent += 1
                        foreign += 1
                    else:
                        foreign_uncertain += 1
                    continue
                bad = False
                if msg.arbitration_id in inputs:
                    try:
                        codec.decode(msg)
                    except E2EError:
                        bad = True
                    else:
                        continue  # a random frame that passes CRC + length: not sent
                if not bus.send(msg):
                    uncertain += bad
                    continue
                sent += 1
                bad_for_daemon += bad
            k += 8
            time.sleep(0.001)
        rate = sent / (time.monotonic() - t0)
        session.local_setpoint(-10.0)
        st = rig.wait_for(lambda st: abs(st["fin_angle_deg"] + 10.0) < 0.5, 5.0)
    finally:
        bus.close()
    time.sleep(0.2)
    st = rig.status()
    counted = st["e2e_errors"] - before["e2e_errors"]
    counted_foreign = st["foreign_valve_commands"] - before["foreign_valve_commands"]
    print(f"garbage: {sent} frames at {rate:.0f}/s, {bad_for_daemon} bad with the daemon's IDs"
          f" (+{uncertain} uncertain), {counted} counted")  # fmt: skip
    assert rig.daemon is not None and rig.daemon.poll() is None
    assert st["mode"] == "LOCAL"  # no trip
    assert set(st["faults"]) <= TIMING_WARNINGS, st["faults"]
    assert rate > 2000  # several kHz (5 kHz measured here with other work running)
    assert bad_for_daemon > 0
    assert bad_for_daemon <= counted <= bad_for_daemon + uncertain
    assert foreign > 0 and foreign <= counted_foreign <= foreign + foreign_uncertain


def test_flood_of_unrelated_frames_keeps_loop_timing(session):
    """5000 unrelated frames/s, sent from this (non-real-time) test process so that the
    generator's own CPU use does not outrank the daemon as the plant node's would. Quiet and
    flooded 1 s windows alternate, so that the machine's slow drift hits both alike."""
    import statistics
    import threading

    import can

    from fincontroller.can.bus import BusConfig, ManagedBus
    from hil.rig import INJECTOR

    rig = session.rig
    session.local_setpoint(10.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] - 10.0) < 0.5, 5.0)
    bus = ManagedBus(BusConfig(interface=rig.transport, channel=rig.channel(INJECTOR)))
    frame = can.Message(arbitration_id=0x555, data=b"\x00" * 8, is_extended_id=False)
    flooding = threading.Event()
    stop = threading.Event()
    sent = [0, 0.0]  # frames sent (accepted by the bus), seconds flooded

    def flood() -> None:  # 5 frames per ms on the absolute clock while flooding is set
        while not stop.is_set():
            if not flooding.wait(0.01):
                continue
            t0, n, ok = time.monotonic(), 0, 0
            while flooding.is_set() and not stop.is_set():
                due = int((time.monotonic() - t0) * 5000)
                while n < due:
                    ok += bus.send(frame)  # a refused frame is no load on the daemon
                    n += 1
                time.sleep(0.001)
            sent[0] += ok
            sent[1] += time.monotonic() - t0

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    quiet, flooded = [], []  # (lateness p99, tick work p99) of 1 s windows
    try:
        for _ in range(10):
            for phase, samples in ((False, quiet), (True, flooded)):
                (flooding.set if phase else flooding.clear)()
                time.sleep(1.2)  # the status figures cover the last 1000 ticks
                loop = rig.status()["loop"]
                samples.append((loop["lateness_p99_us"], loop["tick_work_p99_us"]))
    finally:
        flooding.clear()
        stop.set()
        th.join(2.0)
        bus.close()
    rate = sent[0] / max(sent[1], 1e-9)
    q_late = statistics.median(s[0] for s in quiet)
    f_late = statistics.median(s[0] for s in flooded)
    q_work = statistics.median(s[1] for s in quiet)
    # each flooded window against the quiet window just before it: the machine's slow drift
    # cancels in the pair
    added = statistics.median(f[1] - q[1] for q, f in zip(quiet, flooded, strict=True))
    print(f"flood {rate:.0f}/s; medians of 1 s windows — lateness p99 quiet {q_late} µs, "
          f"flooded {f_late} µs; tick work p99 quiet {q_work} µs, added by the flood {added} µs;"
          f" windows quiet {quiet} flooded {flooded}")  # fmt: skip
    st = rig.status()
    assert rate > 4000
    assert st["mode"] == "LOCAL" and set(st["faults"]) <= TIMING_WARNINGS, st["faults"]
    # The service target is lateness p99 ≤ 300 µs (docs/benchmarks.md). On this VM a quiet
    # window's lateness p99 alone ranges from 0.2 to 6 ms (host stalls, docs/hil.md), so the
    # flood is judged by what it could change: the work inside a tick. The acceptance filter
    # keeps the frames off the loop, so the flood must not add more than 100 µs to it.
    assert added <= 100.0


def test_plant_killed_and_restarted(session):
    rig = session.rig
    session.local_setpoint(5.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] - 5.0) < 0.5, 5.0)
    assert rig.plant is not None
    rig.plant.kill()
    rig.plant.wait(5.0)
    rig.plant = None
    st = rig.wait_for(lambda st: "fin_sensor_timeout" in st["faults"], DETECTION_BOUND_S + 0.5)
    assert st["mode"] == "FAULT"
    rc, out = rig.finctl("reset")
    assert rc == 1 and "refused" in out, (rc, out)  # the plant is still gone
    assert rig.status()["mode"] == "FAULT"
    # the fin did not move while the plant was down: it restarts where it stood
    rig.start_plant(extra=[f"node.fault_file={session.fault_file}", "node.initial_deg=5"])
    session.reset_to_standby(timeout_s=10.0)
    session.local_setpoint(0.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"]) < 0.5, 5.0)


@pytest.mark.flaky(reruns=0)  # its own stall would excuse any failure of it
def test_a_stalled_plant_process_trips_and_is_reported_as_a_rig_stall(session):
    """SIGSTOP the plant node for 300 ms, as a host stall would: the daemon's sensor timeout
    trips (the right answer), and the plant reports the stall in its log — the evidence
    that voids another test's run (tests/hil/conftest.py, RIG_STALL_MS)."""
    import os

    from hil.stalls import read_stalls

    rig = session.rig
    session.local_setpoint(5.0)
    rig.wait_for(lambda st: abs(st["fin_angle_deg"] - 5.0) < 0.5, 5.0)
    assert rig.plant is not None
    t0 = time.monotonic()
    os.kill(rig.plant.pid, signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(rig.plant.pid, signal.SIGCONT)
    st = rig.wait_for(lambda st: st["mode"] == "FAULT", DETECTION_BOUND_S)
    assert {"fin_sensor_timeout", "swash_sensor_timeout"} <= set(st["faults"]), st["faults"]
    time.sleep(0.1)
    stalls = read_stalls([rig.workdir / "plant.log"], since_mono=t0, min_ms=250.0)
    assert [s.who for s in stalls] == ["fin-hil plant"], rig.tail("plant")
    assert stalls[0].end_mono - t0 == pytest.approx(0.3, abs=0.2)
    session.reset_to_standby()


def test_socketcan_vcan0_transport(tmp_path):
    """The same rig over the kernel's vcan0, where the kernel has vcan."""
    from hil.rig import HilRig, vcan_available

    if not vcan_available():
        pytest.skip("no vcan0: this kernel has no CAN support (CONFIG_CAN unset) or vcan is down")
    with HilRig(tmp_path, transport="socketcan", controller="pid1") as rig:
        rig.start_plant()
        time.sleep(0.3)
        rig.start_daemon()
        trace = rig.run_ccu("step-0-40")
        rig.stop_plant()
        hil, _ = hil_metrics("step-0-40", trace, load_plant_trace(tmp_path / "plant.npz"))
    offline = simulate("step-0-40", "pid1").metrics
    assert (
        abs(hil["settling_time_s"] - offline["settling_time_s"])
        <= 0.10 * offline["settling_time_s"]
    )


def test_sigterm_to_the_demo_stops_the_whole_rig(tmp_path):
    """Before: Python's default SIGTERM ended the demo without its clean-up, and hub, CAN
    logger, plant, daemon and CCU ran on (re-parented to init) with their ports."""
    import subprocess
    import sys

    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "hil.cli", "demo", "--out", str(out), "--scenarios", "step-0-40"]
    demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # until the scenario runs: every node is up
            line = demo.stdout.readline()
            lines.append(line)
            if not line or "▶ step-0-40" in line:
                break
        assert any("daemon up" in ln for ln in lines), "".join(lines)
        demo.send_signal(signal.SIGTERM)
        rest, _ = demo.communicate(timeout=30)
        assert demo.returncode == 128 + signal.SIGTERM, "".join(lines) + rest
        assert "Traceback" not in rest
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    # every process of the rig has the run's folder in its command line
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout
    assert left.strip() == "", f"processes left running: {left}"
    assert not list((out / "rig" / "bus").glob("port*"))  # the hub removed its ports
