"""Control socket: JSON lines protocol, permissions, refusals with reasons, timeouts."""

from __future__ import annotations

import json
import os
import socket
import stat
import time
from pathlib import Path

import pytest

from fincontroller.runtime.control_socket import ControlServer, Dispatcher
from fincontroller.runtime.modes import Mode

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import LiveRig, Rig
except ModuleNotFoundError:
    from loop_rig import LiveRig, Rig  # type: ignore[no-redef]


def talk(path: str, *docs: object) -> list[dict]:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(path)
    f = s.makefile("rwb")
    out = []
    for d in docs:
        f.write((d if isinstance(d, bytes) else json.dumps(d).encode()) + b"\n")
        f.flush()
        out.append(json.loads(f.readline()))
    s.close()
    return out


def wait_standby(live: LiveRig) -> None:
    t0 = time.monotonic()
    while live.rig.loop.modes.mode is not Mode.STANDBY:
        assert time.monotonic() - t0 < 10
        time.sleep(0.01)


@pytest.fixture
def live(tmp_path: Path):
    with LiveRig(str(tmp_path / "ctl.sock")) as lr:
        wait_standby(lr)
        yield lr


def test_socket_is_owner_group_only(live: LiveRig) -> None:
    mode = stat.S_IMODE(os.stat(live.path).st_mode)
    assert mode == 0o660
    assert stat.S_ISSOCK(os.stat(live.path).st_mode)


def test_status_and_many_requests_per_connection(live: LiveRig) -> None:
    a, b = talk(live.path, {"cmd": "status"}, {"cmd": "faults"})
    assert a["ok"] and a["status"]["mode"] == "STANDBY"
    for key in ("mode", "authority", "fin_angle_deg", "command_deg", "swash_deg", "faults"):
        assert key in a["status"]
    assert {"lateness_p99_us", "overruns"} <= set(a["status"]["loop"])
    assert b["ok"] and set(b["faults"]) >= {"fin_sensor_timeout", "bus"}


def test_mode_changes_and_refusals(live: LiveRig) -> None:
    (r,) = talk(live.path, {"cmd": "mode", "mode": "local"})
    assert not r["ok"] and "REMOTE" in r["error"] and r["mode"] == "STANDBY"
    (r,) = talk(live.path, {"cmd": "authority", "authority": "local"})
    assert r["ok"] and r["authority"] == "LOCAL"
    (r,) = talk(live.path, {"cmd": "setpoint", "deg": 5})
    assert not r["ok"] and "LOCAL mode" in r["error"]
    r1, r2 = talk(live.path, {"cmd": "mode", "mode": "local"}, {"cmd": "setpoint", "deg": 5})
    assert r1["ok"] and r1["mode"] == "LOCAL" and r2["ok"]
    (r,) = talk(live.path, {"cmd": "authority", "authority": "remote"})
    assert not r["ok"] and "LOCAL mode" in r["error"]
    (r,) = talk(live.path, {"cmd": "mode", "mode": "standby"})
    assert r["ok"] and r["mode"] == "STANDBY"
    (r,) = talk(live.path, {"cmd": "reset"})
    assert r["ok"] and "no latched fault" in r["reason"]


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        (b"not json", "not JSON"),
        ([1, 2], '"cmd"'),
        ({"cmd": "fly"}, "unknown command"),
        ({"cmd": "mode", "mode": "warp"}, "unknown mode"),
        ({"cmd": "authority", "authority": "bridge"}, "local or remote"),
        ({"cmd": "setpoint", "deg": "ten"}, "number of degrees"),
        ({"cmd": "setpoint", "deg": True}, "number of degrees"),
        ({"cmd": "setpoint", "deg": 10**400}, "finite number of degrees"),
    ],
)
def test_bad_requests(live: LiveRig, doc: object, needle: str) -> None:
    (r,) = talk(live.path, doc)
    assert r["ok"] is False and needle in r["error"]


def test_fault_and_reset_over_socket(live: LiveRig) -> None:
    with live.paused():
        live.rig.script.oil_temperature_c = 90.0  # above the trip level
    t0 = time.monotonic()
    while live.rig.loop.modes.mode is not Mode.FAULT:
        assert time.monotonic() - t0 < 5
        time.sleep(0.005)
    (s,) = talk(live.path, {"cmd": "status"})
    assert "oil_temperature_high" in s["status"]["faults"]
    (r,) = talk(live.path, {"cmd": "reset"})
    assert not r["ok"] and "oil_temperature_high" in r["error"]
    with live.paused():
        live.rig.script.oil_temperature_c = 40.0
        live.rig.tick(15)  # a fresh HpuStatus (10 ms cycle)
    (r,) = talk(live.path, {"cmd": "reset"})
    assert r["ok"] and r["mode"] == "STANDBY"


def test_stale_socket_replaced_and_non_socket_refused(tmp_path: Path) -> None:
    rig = Rig()
    p = tmp_path / "s.sock"
    old = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old.bind(str(p))
    old.close()  # leaves a stale socket node
    srv = ControlServer(p, rig.loop)
    srv.start()
    srv.stop()
    assert not p.exists()
    live = ControlServer(p, rig.loop)
    live.start()
    with pytest.raises(OSError, match="another fincontroller"):
        ControlServer(p, rig.loop).start()
    live.stop()
    q = tmp_path / "file"
    q.write_text("x")
    with pytest.raises(OSError, match="not a socket"):
        ControlServer(q, rig.loop).start()
    rig.close()


def test_loop_not_running_or_not_answering() -> None:
    rig = Rig()
    d = Dispatcher(rig.loop, answer_timeout_s=0.05)
    r = d.handle({"cmd": "reset"})
    assert not r["ok"] and "not running" in r["error"]
    rig.loop.running = True  # but nobody ticks it
    rig.to_standby()
    r = d.handle({"cmd": "mode", "mode": "standby"})
    assert not r["ok"] and "did not answer" in r["error"]
    r = d.handle({"cmd": "authority", "authority": "local"})
    assert not r["ok"] and "dropped" in r["error"]
    rig.tick()  # the loop runs again: the abandoned requests are not applied
    assert rig.loop.modes.authority.name == "REMOTE"
    rig.close()
