"""The control socket's overflow slots (beyond ``MAX_CONNECTIONS``): each serves one
request and is then closed, and is closed after ``OVERFLOW_TIMEOUT_S`` if none comes, so that
a few more clients cannot hold them; a normal slot given back is a normal slot again."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest

from fincontroller.runtime import control_socket
from fincontroller.runtime.control_socket import ControlServer

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]

STATUS = json.dumps({"cmd": "status"}).encode() + b"\n"


@pytest.fixture
def server(tmp_path: Path):
    rig = Rig()
    srv = ControlServer(tmp_path / "ovf.sock", rig.loop)
    srv.start()
    yield str(srv.path)
    srv.stop()
    rig.close()


def _conn(path: str) -> tuple[socket.socket, object]:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(path)
    return s, s.makefile("rb")


def _held(path: str) -> list[tuple[socket.socket, object]]:
    """MAX_CONNECTIONS connections, each served once (so admitted in a normal slot)."""
    held = [_conn(path) for _ in range(control_socket.MAX_CONNECTIONS)]
    for s, f in held:
        s.sendall(STATUS)
        assert json.loads(f.readline())["ok"]
    return held


def _close(conns) -> None:
    for s, f in conns:
        f.close()
        s.close()


def test_an_overflow_slot_answers_one_request_only(server: str) -> None:
    """Two requests sent at once on an overflow connection: the first is answered, then
    the connection is closed (the second gets no answer)."""
    held = _held(server)
    s, f = _conn(server)
    s.sendall(STATUS + STATUS)
    first = json.loads(f.readline())
    assert first["ok"] and first["status"]["control_socket"]["overflow_served"] == 1
    assert f.readline() == b""  # closed, the second request unanswered
    _close([(s, f), *held])


def test_an_idle_overflow_slot_is_closed_after_the_overflow_timeout(server: str) -> None:
    """An overflow connection that sends nothing is closed after ``OVERFLOW_TIMEOUT_S``
    (2 s), not after the 60 s idle limit of a normal one."""
    assert control_socket.OVERFLOW_TIMEOUT_S == 2.0 < control_socket.IDLE_TIMEOUT_S
    held = _held(server)
    s, f = _conn(server)
    t0 = time.monotonic()
    s.settimeout(4.0)
    assert s.recv(1) == b""  # closed by the server (a TimeoutError here: still open)
    assert 1.5 < time.monotonic() - t0 < 4.0
    _close([(s, f), *held])


def test_normal_slots_given_back_are_normal_slots_again(server: str) -> None:
    """More than MAX_CONNECTIONS connections one after the other (each closed before the
    next): every one is served in a normal slot, none in an overflow one."""
    for _ in range(control_socket.MAX_CONNECTIONS + 3):
        s, f = _conn(server)
        s.sendall(STATUS)
        assert json.loads(f.readline())["ok"]
        _close([(s, f)])
        time.sleep(0.02)  # the server's handler leaves its slot
    time.sleep(0.1)
    s, f = _conn(server)
    for _ in range(2):  # a normal slot: more than one request
        s.sendall(STATUS)
        status = json.loads(f.readline())["status"]
    assert status["control_socket"]["overflow_served"] == 0
    assert status["control_socket"]["connections"] == 1
    _close([(s, f)])
