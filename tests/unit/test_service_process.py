"""``fincontroller run`` as a real process: config errors, READY/WATCHDOG, SIGTERM behaviour."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from fincontroller.can.codec import Codec
from fincontroller.can.ptypair import SocatPtyPair, socat_available

REPO = Path(__file__).resolve().parents[2]


def write_config(tmp: Path, interface: str = "virtual", channel: str = "proc") -> Path:
    p = tmp / "svc.yaml"
    p.write_text(
        f"can: {{interface: {interface}, channel: '{channel}'}}\n"
        f"service: {{socket: '{tmp / 'ctl.sock'}', log_format: json}}\n"
    )
    return p


class NotifyListener:
    def __init__(self, tmp: Path) -> None:
        self.path = str(tmp / "notify.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.messages: list[str] = []

    def wait_for(self, needle: str, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(needle in m for m in self.messages):
                return True
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except TimeoutError:
                break
        return any(needle in m for m in self.messages)

    def close(self) -> None:
        self.sock.close()


def start(config: Path, notify: NotifyListener, *extra: str, **env: str) -> subprocess.Popen:
    full_env = {**os.environ, "NOTIFY_SOCKET": notify.path, "PYTHONUNBUFFERED": "1", **env}
    return subprocess.Popen(
        [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(config), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=full_env,
        cwd=REPO,
    )


@contextlib.contextmanager
def stopped_at_exit(proc: subprocess.Popen, notify: NotifyListener) -> Iterator[None]:
    """Whatever the block does, the daemon is killed if still running and the listener
    closed when it ends."""
    try:
        yield
    finally:
        if proc.poll() is None:
            proc.kill()
        notify.close()


def signal_and_wait(proc: subprocess.Popen, signum: int) -> tuple[int, float]:
    """Send ``signum``; the exit code and the seconds the process took to exit (≤ 5)."""
    t0 = time.monotonic()
    proc.send_signal(signum)
    code = proc.wait(timeout=5)
    return code, time.monotonic() - t0


def json_lines(text: str) -> list[dict]:
    out = []
    for line in text.splitlines():
        with contextlib.suppress(ValueError):
            out.append(json.loads(line))
    return out


def test_config_error_exits_non_zero_before_touching_anything(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    cmd = [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg)]
    r = subprocess.run(
        [*cmd, "--set", "loop.rate_hz=7"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 2
    assert "loop.rate_hz: 7 is outside the range [100, 5000]" in r.stderr
    assert not (tmp_path / "ctl.sock").exists()
    ok = subprocess.run(
        [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg), "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert ok.returncode == 0 and "valid" in ok.stdout


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("mpc.eso.k=[-4.0, 6.0, 4.0, 1.0]", "controller: mpc.eso: ESO gains give a non-Hurwitz"),
        ("mpc.eso.k=[4.0, 6.0, 4.0]", "controller: mpc.eso: k needs four gains"),
    ],
)
def test_values_the_control_core_refuses_are_config_errors(
    tmp_path: Path, override: str, needle: str
) -> None:
    """In range field by field, refused by the core: --check says so, start-up exits 2."""
    cfg = write_config(tmp_path)
    cmd = [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg)]
    sets = ["--set", "controller.name=mpc", "--set", f"controller.overrides=['{override}']"]
    for extra in (["--check"], []):
        r = subprocess.run(
            [*cmd, *sets, *extra], capture_output=True, text=True, cwd=REPO, timeout=60
        )
        assert r.returncode == 2, (extra, r.returncode, r.stdout, r.stderr)
        assert needle in r.stderr
        assert not (tmp_path / "ctl.sock").exists()


@pytest.mark.parametrize(
    ("dbc_text", "needle"),
    [
        ("garbage\n", "Invalid syntax"),
        (None, "no message CcuCommand"),  # the packaged DBC without CcuCommand
        # the loop converts the fin angle from degrees: radians would be 57x off
        ("rad", "FinAngleSensor.FinAngle is in 'rad'; the loop needs 'deg'"),
    ],
)
def test_a_bad_dbc_is_a_config_error_naming_can_dbc(
    tmp_path: Path, dbc_text: str | None, needle: str
) -> None:
    from fincontroller.can.codec import DBC_PATH

    if dbc_text == "rad":
        fin = ' SG_ FinAngle : 16|16@1- (0.002,0) [-60|60] "deg" LCU'
        text = DBC_PATH.read_text()
        assert fin in text
        dbc_text = text.replace(fin, ' SG_ FinAngle : 16|16@1- (0.0001,0) [-1|1] "rad" LCU')
    if dbc_text is None:
        lines = DBC_PATH.read_text().splitlines()
        start = next(i for i, ln in enumerate(lines) if ln.startswith("BO_ 64 CcuCommand"))
        end = next(i for i in range(start + 1, len(lines)) if not lines[i].strip())
        other = re.compile(r"\b(BO_|SG_|VAL_) 64 ")  # comments, attributes, value tables
        dbc_text = "\n".join(
            ln for i, ln in enumerate(lines) if not start <= i < end and not other.search(ln)
        )
    dbc = tmp_path / "bad.dbc"
    dbc.write_text(dbc_text)
    cfg = write_config(tmp_path)
    cmd = [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg)]
    for extra in (["--check"], []):
        r = subprocess.run(
            [*cmd, "--set", f"can.dbc={dbc}", *extra],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=60,
        )
        assert r.returncode == 2, (extra, r.returncode, r.stdout, r.stderr)
        assert "configuration error: can.dbc:" in r.stderr and needle in r.stderr
        assert not (tmp_path / "ctl.sock").exists()


def _refused_at_start_warned_by_check(
    tmp_path: Path, setting: str, needle: str, env: dict[str, str] | None = None
) -> list[str]:
    """``run --set SETTING`` exits 2 with ``configuration error: NEEDLE``; ``--check`` exits 0
    with ``warning: NEEDLE``; neither leaves a socket. Returns the run command."""
    cfg = write_config(tmp_path)
    cmd = [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg)]
    for extra, rc, prefix in (([], 2, "configuration error"), (["--check"], 0, "warning")):
        r = subprocess.run(
            [*cmd, "--set", setting, *extra],
            capture_output=True,
            text=True,
            cwd=REPO,
            env=env,
            timeout=60,
        )
        assert r.returncode == rc, (extra, r.returncode, r.stdout, r.stderr)
        assert f"fincontroller: {prefix}: {needle}" in r.stderr
        assert "Traceback" not in r.stderr
        assert not (tmp_path / "ctl.sock").exists()
    return cmd


def test_a_socket_group_that_does_not_exist_refuses_the_start(tmp_path: Path) -> None:
    """Before: the run died with a KeyError traceback after opening the bus, leaving the
    socket file behind. A --check elsewhere (a target's configuration on a workstation or
    in CI) warns instead, so that the rest of the configuration can still be checked."""
    _refused_at_start_warned_by_check(
        tmp_path,
        "service.socket_group=no-such-group-fc",
        "service.socket_group: no such group on this machine: 'no-such-group-fc'",
    )


def test_a_disabled_watchdog_under_a_manager_that_asks_for_one_refuses_the_start(
    tmp_path: Path,
) -> None:
    """Before: the daemon started, never fed the manager's watchdog and was killed by
    SIGABRT every WatchdogSec (no neutral-valve shutdown), then the unit stayed failed."""
    env = {**os.environ, "WATCHDOG_USEC": "2000000"}
    cmd = _refused_at_start_warned_by_check(
        tmp_path,
        "service.watchdog=false",
        "service.watchdog is false, but the service manager asks for a watchdog",
        env,
    )
    # meant for another process (WATCHDOG_PID): not this daemon's concern
    r = subprocess.run(
        [*cmd, "--set", "service.watchdog=false", "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**env, "WATCHDOG_PID": "1"},
        timeout=60,
    )
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_neutral_final_status_exit_0_within_1s(tmp_path: Path, signum: int) -> None:
    notify = NotifyListener(tmp_path)
    proc = start(write_config(tmp_path), notify, WATCHDOG_USEC="100000")
    with stopped_at_exit(proc, notify):
        assert notify.wait_for("READY=1", 30), (notify.messages, proc.poll())
        assert (tmp_path / "ctl.sock").exists()
        assert notify.wait_for("WATCHDOG=1", 2)
        assert notify.wait_for("STATUS=mode=", 3)
        code, elapsed = signal_and_wait(proc, signum)
        assert notify.wait_for("STOPPING=1", 1.0)
    out, err = proc.communicate()
    assert code == 0, err.decode()
    assert elapsed < 1.0, elapsed
    lines = json_lines(out.decode())
    events = [ln["event"] for ln in lines]
    assert "ready" in events and events[-1] == "final_status"
    stopped = next(ln for ln in lines if ln["event"] == "loop_stopped")
    assert stopped["valve_current_a"] == 0.0 and stopped["valve_enable"] == 0
    final = lines[-1]
    assert final["valve_ma"] == 0.0 and "loop" in final
    assert not (tmp_path / "ctl.sock").exists()  # socket removed on the way out


def test_sigterm_exits_while_the_service_manager_reads_nothing(tmp_path: Path) -> None:
    """A manager that stops reading its notify socket: the queue fills within a second of
    WATCHDOG=1 every 50 ms; the daemon must drop what it cannot send and still stop (a
    blocking send hung it: SIGTERM was never acted on)."""
    notify = NotifyListener(tmp_path)
    proc = start(write_config(tmp_path), notify, WATCHDOG_USEC="100000")
    with stopped_at_exit(proc, notify):
        assert notify.wait_for("READY=1", 30), (notify.messages, proc.poll())
        time.sleep(1.5)  # nothing read: 30 watchdogs against a queue of 10
        code, elapsed = signal_and_wait(proc, signal.SIGTERM)
    out, err = proc.communicate()
    assert code == 0, err.decode()
    assert elapsed < 1.0, elapsed
    assert json_lines(out.decode())[-1]["event"] == "final_status"


def _finctl(sock: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "fincontroller.finctl", "--socket", str(sock), *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=30)


@pytest.mark.parametrize("reader_gone", ["at_start", "while_running"])
def test_a_log_output_that_breaks_costs_lines_not_the_daemon(
    tmp_path: Path, reader_gone: str
) -> None:
    """stdout a pipe whose reader goes away (journald stream closed, ``| head`` ended):
    the daemon keeps controlling, counts the lost lines in ``log_dropped`` and still stops
    on SIGTERM with exit 0. Before, the first failed write killed the log thread (or the
    main thread, at start-up: the loop died without its neutral valve frames) and SIGTERM
    ended in a BrokenPipeError traceback, exit 1."""
    notify = NotifyListener(tmp_path)
    r, w = os.pipe()
    env = {**os.environ, "NOTIFY_SOCKET": notify.path, "PYTHONUNBUFFERED": "1"}
    cmd = [
        sys.executable,
        "-m",
        "fincontroller.cli",
        "run",
        "--config",
        str(write_config(tmp_path)),
    ]
    proc = subprocess.Popen(cmd, stdout=w, stderr=subprocess.PIPE, env=env, cwd=REPO)
    os.close(w)
    sock = tmp_path / "ctl.sock"
    with stopped_at_exit(proc, notify):
        if reader_gone == "at_start":
            os.close(r)
        assert notify.wait_for("READY=1", 30), (notify.messages, proc.poll())
        if reader_gone == "while_running":
            os.close(r)
        for authority in ("local", "remote", "local"):  # events for the log thread
            assert _finctl(sock, "authority", authority).returncode == 0
        time.sleep(0.3)  # the log thread drains every 50 ms
        status = json.loads(_finctl(sock, "status", "--json").stdout)
        assert proc.poll() is None and status["log_dropped"] >= 3, status["log_dropped"]
        code, elapsed = signal_and_wait(proc, signal.SIGTERM)
    err = proc.communicate()[1].decode()
    assert code == 0 and elapsed < 1.0, (code, elapsed, err)
    assert "Traceback" not in err, err
    assert not sock.exists()


def test_sigterm_exits_while_nobody_reads_stdout(tmp_path: Path) -> None:
    """stdout a pipe nobody reads (a stalled journald stream), filled by the log: the log
    thread blocks in a write. Before, the main thread then blocked too, writing
    ``final_status`` itself, and the daemon hung until systemd's SIGKILL; now it gives the
    output up (the lines count as lost) and exits 0."""
    import fcntl

    notify = NotifyListener(tmp_path)
    r, w = os.pipe()
    fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: one page, filled by a few dozen lines
    env = {**os.environ, "NOTIFY_SOCKET": notify.path, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "fincontroller.cli", "run", "--config"]
    proc = subprocess.Popen(
        [*cmd, str(write_config(tmp_path))], stdout=w, stderr=subprocess.PIPE, env=env, cwd=REPO
    )
    os.close(w)
    try:
        with stopped_at_exit(proc, notify):
            assert notify.wait_for("READY=1", 30), (notify.messages, proc.poll())
            with socket.socket(socket.AF_UNIX) as s:  # 60 logged requests: > 4 KiB of lines
                s.connect(str(tmp_path / "ctl.sock"))
                f = s.makefile("rwb")
                for _ in range(60):
                    f.write(b'{"cmd": "authority", "authority": "local"}\n')
                    f.flush()
                    f.readline()
            time.sleep(0.3)  # the log thread is now stuck in a write
            code, elapsed = signal_and_wait(proc, signal.SIGTERM)
        assert code == 0 and elapsed < 1.5, (code, elapsed)
    finally:
        os.close(r)
    assert "Traceback" not in proc.communicate()[1].decode()


@pytest.mark.skipif(not socat_available(), reason="socat not installed")
def test_sigterm_over_serial_pty_last_frames_on_the_wire(tmp_path: Path) -> None:
    """Across processes: the last valve command on the wire is neutral, then STOPPING."""
    codec = Codec()
    with SocatPtyPair() as pair:
        notify = NotifyListener(tmp_path)
        # the MPC (the production law; the configuration's default is pid1)
        proc = start(
            write_config(tmp_path, "serial", pair.a), notify, "--set", "controller.name=mpc"
        )
        bus = can.Bus(interface="serial", channel=pair.b, baudrate=921_600, timeout=0.01)
        try:
            assert notify.wait_for("READY=1", 30), proc.poll()
            seen: list[tuple[str, dict]] = []
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end:
                msg = bus.recv(timeout=0.01)
                if msg is not None:
                    seen.append(codec.decode(msg))
            assert any(n == "ValveCommand" for n, _ in seen)
            proc.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            tail: list[tuple[str, dict]] = []
            while proc.poll() is None and time.monotonic() - t0 < 3:
                msg = bus.recv(timeout=0.01)
                if msg is not None:
                    tail.append(codec.decode(msg))
            while (msg := bus.recv(timeout=0.05)) is not None:
                tail.append(codec.decode(msg))
            code = proc.wait(timeout=5)
            elapsed = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
            bus.shutdown()
            notify.close()
    assert code == 0 and elapsed < 1.0
    # the MPC's solver is freed before the interpreter's teardown (before: proxsuite's
    # bindings printed "nanobind: leaked …" warnings at every stop; the gc was frozen)
    assert proc.stderr is not None
    assert "nanobind" not in proc.stderr.read().decode()
    valves = [s for n, s in tail if n == "ValveCommand"]
    assert valves and valves[-1]["ValveEnable"] == 0 and valves[-1]["ValveCurrent"] == 0.0
    beats = [s for n, s in tail if n == "ControllerHeartbeat"]
    assert beats and beats[-1]["NodeState"] == 4  # STOPPING


def test_unusable_socket_path_exits_1_with_a_logged_reason(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    bad = f"service.socket={tmp_path / 'missing-dir' / 'ctl.sock'}"
    r = subprocess.run(
        [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg), "--set", bad],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert r.returncode == 1
    (line,) = [ln for ln in json_lines(r.stdout) if ln["event"] == "startup_failed"]
    assert line["stage"] == "socket" and "missing-dir" in line["socket"]
    # the reason names the directory (before: "[Errno 2] No such file or directory")
    assert "missing-dir: no such directory for the control socket" in line["error"]


def test_a_crash_before_the_first_tick_still_sends_the_valve_neutral() -> None:
    """In-process: the loop thread dies in warm-up (a law that raises): neutral frames go out.

    Before, only a crash inside run() reached shutdown(); a crash in warm-up or the real-time
    settings sent nothing, leaving whatever a previous instance had commanded.
    """
    import structlog

    from fincontroller.control.base import FinLoopTelemetry
    from fincontroller.control.fin import FinServo
    from fincontroller.control.registry import swash_pd_from_config
    from fincontroller.runtime.service import Service
    from fincontroller.service_config import controller_config

    try:
        from tests.unit.loop_rig import Rig
    except ModuleNotFoundError:
        from loop_rig import Rig  # type: ignore[no-redef]

    class Exploding:
        name = "exploding"

        def __init__(self, ts_s: float) -> None:
            self.ts_s = ts_s
            self.telemetry = FinLoopTelemetry()

        def reset(
            self, fin_angle_rad: float, swash_angle_rad: float, fin_rate_rad_s: float = 0.0
        ) -> None:
            pass

        def skip(self, command_rad: float) -> None:
            pass

        def step(self, command_rad: float, fin_angle_rad: float, swash_angle_rad: float) -> float:
            raise RuntimeError("first use exploded")

    base = Rig()
    ccfg = controller_config(base.cfg)
    base.close()
    servo = FinServo(Exploding(ccfg.fin_loop_period_s), swash_pd_from_config(ccfg))
    rig = Rig(["realtime.gc_freeze=false"], servo=servo)  # no gc.freeze() in pytest's process
    svc = Service(rig.cfg, ccfg, structlog.get_logger("test"))
    svc.loop = rig.loop
    svc._rt_main()
    assert isinstance(svc.loop_error, RuntimeError) and svc.stop.is_set()
    rig.flush()
    assert rig.valve and all(v == (0, 0.0) for v in rig.valve)
    events: list[str] = []
    rig.loop.log.drain(lambda e, f: events.append(e))
    assert "loop_crashed" in events and "loop_stopped" in events
    rig.close()


def test_watchdog_is_fed_only_while_the_loop_ticks(tmp_path: Path) -> None:
    """In-process: the service's supervision thread stops WATCHDOG=1 when the loop stalls."""
    import threading
    from types import SimpleNamespace

    import structlog

    from fincontroller.runtime.modes import Mode
    from fincontroller.runtime.service import Service
    from fincontroller.service_config import load_service_config

    cfg = load_service_config(write_config(tmp_path))
    status = {"mode": "STANDBY", "authority": "REMOTE", "fin_angle_deg": 0.0, "faults": []}
    status["loop"] = {"lateness_p99_us": 1.0, "overruns": 0}
    loop = SimpleNamespace(
        ticks=0,
        overruns_in_row=0,
        stopping=False,
        modes=SimpleNamespace(mode=Mode.STANDBY),
        status=lambda: status,
    )
    fed: list[float] = []
    notifier = SimpleNamespace(
        watchdog_interval_s=0.05,
        ready=lambda _s="": True,
        status=lambda _s: True,
        watchdog=lambda: fed.append(time.monotonic()),
    )
    phases: dict[str, float] = {}

    def ticker() -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.4:  # healthy: ticks advance
            loop.ticks += 1
            time.sleep(0.001)
        phases["stall"] = time.monotonic()
        time.sleep(0.4)  # stalled: no ticks
        phases["overrun"] = time.monotonic()
        loop.overruns_in_row = cfg.supervision.overrun_trip_streak  # ticking but overrunning
        t1 = time.monotonic()
        while time.monotonic() - t1 < 0.4:
            loop.ticks += 1
            time.sleep(0.001)
        phases["end"] = time.monotonic()

    rt = threading.Thread(target=ticker)
    svc = Service(cfg, None, structlog.get_logger("test"))
    rt.start()
    assert svc._supervise(rt, loop, notifier) == 0
    grace = 2 * notifier.watchdog_interval_s
    healthy = [t for t in fed if t < phases["stall"]]
    after_stall = [t for t in fed if phases["stall"] + grace < t]
    assert len(healthy) >= 4
    assert after_stall == []


def test_status_line_survives_a_status_that_raises() -> None:
    """The supervising thread builds sd_notify STATUS from loop.status(); if that raises the
    line says so instead of ending the supervision (watchdog, stop handling) with it."""
    from fincontroller.runtime.service import Service

    class BrokenLoop:
        def status(self) -> dict:
            raise RuntimeError("status board: no consistent read")

    line = Service._status_line(BrokenLoop())
    assert line == "status unavailable: RuntimeError: status board: no consistent read"


def test_required_realtime_settings_not_applied_refuse_the_start(tmp_path: Path) -> None:
    """``realtime.required``: a requested setting that cannot be applied (here affinity to a
    CPU this machine does not have) ends the start with exit 1 and the reason, the valve
    never enabled. Before, the loop ran without it and logged a warning only (which stays
    the behaviour with ``required`` false)."""
    cfg = write_config(tmp_path)
    cpu = f"realtime.cpu_affinity=[{os.cpu_count()}]"  # one past the last CPU
    r = subprocess.run(
        [sys.executable, "-m", "fincontroller.cli", "run", "--config", str(cfg),
         "--set", cpu, "--set", "realtime.required=true"],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    lines = json_lines(r.stdout)
    (crash,) = [ln for ln in lines if ln["event"] == "loop_crashed"]
    assert "realtime.required: not applied: cpu_affinity" in crash["error"]
    assert crash["level"] == "warning"  # a dead loop thread is no news (it was info)
    assert not [ln for ln in lines if ln["event"] == "ready"]
    (final,) = [ln for ln in lines if ln["event"] == "final_status"]
    assert final["valve_ma"] == 0.0


def _main_with_a_sigterm_in(tmp_path: Path, module: str, name: str) -> subprocess.CompletedProcess:
    """``service.main`` in a child process, ``module.name`` wrapped to send the process a
    SIGTERM (systemctl stop, now) before it runs."""
    cfg = write_config(tmp_path)
    script = (
        "import argparse, importlib, os, signal, sys\n"
        "from fincontroller.runtime import service\n"
        f"mod = importlib.import_module({module!r})\n"
        f"real = getattr(mod, {name!r})\n"
        "def wrapped(*a, **k):\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    return real(*a, **k)\n"
        f"setattr(mod, {name!r}, wrapped)\n"
        f"args = argparse.Namespace(config={str(cfg)!r}, overrides=[], check=False)\n"
        "sys.exit(service.main(args))\n"
    )
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=60
    )


def test_a_sigterm_while_starting_ends_the_start_cleanly(tmp_path: Path) -> None:
    """A SIGTERM that comes while the configuration is still being read (systemd stopping a
    unit that is just starting) ends the start with exit 0 and a line saying so, before the
    bus or the socket is opened. Before, the signal killed the process (exit -15)."""
    r = _main_with_a_sigterm_in(tmp_path, "fincontroller.service_config", "load_service_config")
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert "fincontroller: stopped during start-up (SIGTERM)" in r.stderr
    assert not (tmp_path / "ctl.sock").exists()  # nothing was opened


def test_a_sigterm_just_before_the_loop_starts_stops_it_at_its_first_tick(tmp_path: Path) -> None:
    """A SIGTERM after the configuration was accepted but before the service installed its
    own handler (building the bus, the socket): the loop is started and stopped at its
    first tick, the valve neutral, exit 0. Before, the signal killed the process."""
    r = _main_with_a_sigterm_in(tmp_path, "fincontroller.runtime.service", "configure_logging")
    assert r.returncode == 0, (r.returncode, r.stderr)
    events = [ln["event"] for ln in json_lines(r.stdout)]
    assert "loop_stopped" in events and events[-1] == "final_status", events
