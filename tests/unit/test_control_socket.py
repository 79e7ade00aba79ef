"""Control socket: JSON lines protocol, permissions, refusals with reasons, timeouts."""

from __future__ import annotations

import contextlib
import io
import json
import os
import socket
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from fincontroller.runtime import control_socket
from fincontroller.runtime.control_socket import MAX_LINE, ControlServer, Dispatcher
from fincontroller.runtime.loop import Request
from fincontroller.runtime.modes import Authority, Mode, ModeMachine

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
        ({"cmd": "mode", "mode": 5}, "unknown mode"),  # a number: answered, not a dead link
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


def test_a_start_refused_after_bind_leaves_no_socket_behind(tmp_path: Path, monkeypatch) -> None:
    """Before: a failed chown (EPERM: the group not the daemon's) left the bound socket file
    and its open descriptor behind."""
    import grp
    import os

    from fincontroller.runtime import control_socket

    def refused(*_a: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(control_socket.os, "chown", refused)
    rig = Rig()
    p = tmp_path / "s.sock"
    group = grp.getgrgid(os.getgid()).gr_name
    with pytest.raises(PermissionError):
        ControlServer(p, rig.loop, group).start()
    assert not p.exists()
    monkeypatch.undo()
    srv = ControlServer(p, rig.loop, group)  # and the next start is clean
    srv.start()
    srv.stop()
    rig.close()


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


class Conn:
    """One raw connection: send bytes in arbitrary pieces, read answers line by line."""

    def __init__(self, path: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(5)
        self.sock.connect(path)
        self.f = self.sock.makefile("rb")

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def answer(self) -> dict:
        line = self.f.readline()
        assert line, "the server closed the connection without an answer"
        return json.loads(line)

    def close(self) -> None:
        self.f.close()
        self.sock.close()


@pytest.fixture
def idle_server(tmp_path: Path):
    """A ControlServer in front of a Rig that nobody ticks (status/faults/bad input only)."""
    rig = Rig()
    srv = ControlServer(tmp_path / "idle.sock", rig.loop)
    srv.start()
    yield rig, str(srv.path)
    srv.stop()
    rig.close()


def test_overlong_line_gets_exactly_one_answer(idle_server) -> None:
    _, path = idle_server
    status = json.dumps({"cmd": "status"}).encode()
    c = Conn(path)
    # the whole over-long line and the next request in one write
    c.send(b"x" * (3 * MAX_LINE) + b"\n" + status + b"\n")
    r = c.answer()
    assert not r["ok"] and f"longer than {MAX_LINE}" in r["error"]
    r = c.answer()
    assert r["ok"] and "status" in r, r
    # the over-long line arriving in pieces: its rest (in later reads) is still discarded
    c.send(b"[" * (MAX_LINE + 10))
    r = c.answer()  # answered as soon as the limit is passed
    assert not r["ok"] and f"longer than {MAX_LINE}" in r["error"]
    c.send(b"[" * (2 * MAX_LINE))
    c.send(b"]" * 100 + b"\n" + status + b"\n")
    r = c.answer()
    assert r["ok"] and "status" in r, r
    # just too long, ending in its newline: nothing more to discard, the next line counts
    c.send(b" " * MAX_LINE + b"\n" + status + b"\n")
    r = c.answer()
    assert not r["ok"] and f"longer than {MAX_LINE}" in r["error"]
    r = c.answer()
    assert r["ok"] and "status" in r, r
    # the longest accepted line (newline included)
    c.send(status.ljust(MAX_LINE - 1) + b"\n")
    r = c.answer()
    assert r["ok"] and "status" in r, r
    c.close()


def test_deeply_nested_json_is_answered_and_connection_kept(idle_server) -> None:
    _, path = idle_server
    c = Conn(path)
    c.send(b"[" * 3000 + b"\n")
    r = c.answer()
    assert not r["ok"] and "not JSON" in r["error"] and "nested" in r["error"]
    c.send(b"[" * 2000 + b"]" * 2000 + b"\n")  # well-formed, but too deep
    r = c.answer()
    assert not r["ok"] and "nested" in r["error"]
    c.send(json.dumps({"cmd": "status"}).encode() + b"\n")
    assert c.answer()["ok"]
    c.close()


def test_status_board_read_failure_is_answered_and_connection_kept(idle_server) -> None:
    rig, path = idle_server
    rig.loop.board.seq = 1  # as if the loop were stuck mid-write: no consistent read
    c = Conn(path)
    for cmd in ("status", "faults"):
        c.send(json.dumps({"cmd": cmd}).encode() + b"\n")
        r = c.answer()
        assert not r["ok"] and "no consistent read" in r["error"], r
    rig.loop.board.seq = 0
    c.send(json.dumps({"cmd": "status"}).encode() + b"\n")
    assert c.answer()["ok"]
    c.close()


class _HookedDone(threading.Event):
    """``req.done`` whose n-th ``wait`` first calls ``hook(n)``; a bool result from the hook
    is returned instead of waiting (``False``: the asker's wait timed out)."""

    def __init__(self, hook: Callable[[int], bool | None]) -> None:
        super().__init__()
        self.hook = hook
        self.calls = 0

    def wait(self, timeout: float | None = None) -> bool:
        self.calls += 1
        out = self.hook(self.calls)
        return super().wait(timeout) if out is None else out


def _hook_requests(monkeypatch: pytest.MonkeyPatch, hook: Callable[[int], bool | None]) -> None:
    class HookedRequest(Request):
        def __init__(self, kind: str, value: object = None) -> None:
            super().__init__(kind, value)
            self.done = _HookedDone(hook)

    monkeypatch.setattr(control_socket, "Request", HookedRequest)


def _race(monkeypatch: pytest.MonkeyPatch, later_wait: Callable[[threading.Event], bool | None]):
    """The asker's first wait runs out exactly while the loop is applying the request (past
    its cancel check, before its answer); ``later_wait(release)`` steers later waits, and
    ``release`` lets the loop go on. Returns the answer and the rig after everything ran."""
    rig = Rig()
    rig.loop.running = True
    rig.to_standby()
    submitted, taken, release = threading.Event(), threading.Event(), threading.Event()
    real = ModeMachine.request_authority

    def slow_apply(self: ModeMachine, authority: Authority, source: object) -> object:
        taken.set()  # the loop holds the request now
        assert release.wait(5)
        return real(self, authority, source)

    def hook(n: int) -> bool | None:
        if n == 1:
            submitted.set()
            assert taken.wait(5)
            return False  # the asker's time-out fires now
        return later_wait(release)

    monkeypatch.setattr(ModeMachine, "request_authority", slow_apply)
    _hook_requests(monkeypatch, hook)
    d = Dispatcher(rig.loop, answer_timeout_s=1.0)
    out: dict[str, dict] = {}
    asker = threading.Thread(
        target=lambda: out.update(r=d.handle({"cmd": "authority", "authority": "local"}))
    )
    asker.start()
    assert submitted.wait(5)
    ticker = threading.Thread(target=rig.tick)
    ticker.start()
    asker.join(5)
    release.set()  # (for the old code, which answered without waiting for the loop)
    ticker.join(5)
    assert not asker.is_alive() and not ticker.is_alive()
    return out["r"], rig


def test_request_taken_by_loop_at_timeout_gets_the_real_answer(monkeypatch) -> None:
    def later_wait(release: threading.Event) -> None:
        release.set()  # the loop finishes applying while the asker waits for the answer
        return None

    r, rig = _race(monkeypatch, later_wait)
    applied = rig.loop.modes.authority is Authority.LOCAL
    if "dropped" in r.get("error", ""):
        assert not applied, "reported dropped to the operator, but applied"
    assert applied and r["ok"] and r["authority"] == "LOCAL", r
    rig.close()


def test_request_taken_by_loop_but_not_answered_is_not_reported_dropped(monkeypatch) -> None:
    r, rig = _race(monkeypatch, lambda release: False)  # the second wait runs out too
    assert not r["ok"] and "dropped" not in r["error"] and "may still be applied" in r["error"]
    assert rig.loop.modes.authority is Authority.LOCAL  # as the operator was warned
    rig.close()


def test_dropped_request_is_withdrawn_and_never_applied(monkeypatch) -> None:
    rig = Rig()
    rig.loop.running = True  # but nobody ticks it
    rig.to_standby()
    _hook_requests(monkeypatch, lambda n: False)  # every wait times out at once
    r = Dispatcher(rig.loop).handle({"cmd": "authority", "authority": "local"})
    assert not r["ok"] and "dropped" in r["error"]
    assert not rig.loop.requests  # withdrawn from the queue, not left behind for the loop
    rig.tick()
    assert rig.loop.modes.authority is Authority.REMOTE
    rig.close()


def test_a_busy_live_socket_is_not_taken_for_stale(tmp_path: Path, monkeypatch) -> None:
    """Before: the probe's connect failed with EAGAIN on a live daemon whose listen queue
    was full, the socket was taken for stale, and a second daemon replaced it; the first
    one's stop then unlinked the second one's socket."""
    rig = Rig()
    p = tmp_path / "s.sock"
    live = ControlServer(p, rig.loop)
    live.start()
    try:

        def busy(self: socket.socket, address: object) -> None:
            raise BlockingIOError(11, "Resource temporarily unavailable")

        with monkeypatch.context() as m:
            m.setattr(socket.socket, "connect", busy)
            assert control_socket._someone_listens(p)
        with pytest.raises(OSError, match="another fincontroller"):
            ControlServer(p, rig.loop).start()
        # a socket that is not the one this server bound is left alone by its stop()
        ino = p.lstat().st_ino
        p.unlink()
        other = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        other.bind(str(p))
        live.stop()
        assert p.exists() and p.lstat().st_ino != ino
        other.close()
    finally:
        live.stop()
        rig.close()


def test_a_second_start_while_the_first_is_between_bind_and_listen_is_refused(
    tmp_path: Path, monkeypatch
) -> None:
    """Before: a daemon that had bound its socket but not yet listened looked stale (the
    probe's connect is refused), so a second one starting in that window removed the first
    one's socket and bound its own: two controllers ran. Now the first holds the socket's
    lock from before the bind; the lock goes with it."""
    rig = Rig()
    p = tmp_path / "s.sock"
    bound, go_on = threading.Event(), threading.Event()
    activate = control_socket._Server.server_activate

    def slow_activate(self: control_socket._Server) -> None:
        if threading.current_thread().name == "first":
            bound.set()
            go_on.wait(5)
        activate(self)

    monkeypatch.setattr(control_socket._Server, "server_activate", slow_activate)
    first = ControlServer(p, rig.loop)
    starter = threading.Thread(target=first.start, name="first")
    starter.start()
    try:
        assert bound.wait(5)
        ino = p.lstat().st_ino  # bound, not listening: a probe would find it refused
        with pytest.raises(OSError, match="another fincontroller is starting or serving"):
            ControlServer(p, rig.loop).start()
        assert p.lstat().st_ino == ino  # the first one's socket is still there
        go_on.set()
        starter.join(5)
        assert talk(str(p), {"cmd": "status"})[0]["ok"]
    finally:
        go_on.set()
        starter.join(5)
        first.stop()
    again = ControlServer(p, rig.loop)  # the lock went with the first one's stop
    again.start()
    again.stop()
    rig.close()


def test_connections_beyond_the_limit_are_refused_and_idle_ones_time_out(
    idle_server, monkeypatch
) -> None:
    """Before: one thread per connection, unbounded and never timed out (100 idle ones
    locked 1.5 GB under mlockall; 4 busy ones raised the loop's lateness p99 to 2.4 ms).
    Beyond ``MAX_CONNECTIONS`` a few overflow connections get one request each; past
    those a connection is refused as busy."""
    _, path = idle_server
    monkeypatch.setattr(control_socket._Handler, "timeout", 0.3)
    monkeypatch.setattr(control_socket, "OVERFLOW_TIMEOUT_S", 0.3)
    conns = [Conn(path) for _ in range(control_socket.MAX_CONNECTIONS)]
    for c in conns:  # each one served (and counted) before the next opens
        c.send(json.dumps({"cmd": "status"}).encode() + b"\n")
        assert c.answer()["ok"]
    overflow = [Conn(path) for _ in range(control_socket.OVERFLOW_CONNECTIONS)]
    time.sleep(0.05)  # each admitted in its slot
    extra = Conn(path)
    assert extra.answer() == {"ok": False, "busy": True, "error": "too many connections"}
    extra.close()
    overflow[0].send(json.dumps({"cmd": "status"}).encode() + b"\n")
    status = overflow[0].answer()["status"]
    assert status["control_socket"]["refused_connections"] == 1
    assert status["control_socket"]["connections"] == 20
    assert overflow[0].sock.recv(1) == b""  # one request, then closed
    time.sleep(0.6)  # idle beyond the (test's) timeouts: the server closes them all
    for c in conns + overflow:
        assert c.sock.recv(1) == b""  # closed by the server
        c.close()
    again = Conn(path)  # and there is room again
    again.send(json.dumps({"cmd": "status"}).encode() + b"\n")
    assert again.answer()["status"]["control_socket"]["connections"] == 1
    again.close()


def test_sixteen_idle_connections_do_not_lock_the_operator_out(idle_server) -> None:
    """``MAX_CONNECTIONS`` clients holding their connections (idle, or ``finctl watch``):
    an operator's request is still served, in an overflow slot. Before, it was answered
    "too many connections" for up to the 60 s idle limit (a watch: for good)."""
    _, path = idle_server
    conns = [Conn(path) for _ in range(control_socket.MAX_CONNECTIONS)]
    for c in conns:
        c.send(json.dumps({"cmd": "status"}).encode() + b"\n")
        assert c.answer()["ok"]
    from fincontroller import finctl

    out, err = io.StringIO(), io.StringIO()
    rc = finctl.run(finctl.build_parser().parse_args(["--socket", path, "status", "--json"]),
                    out, err)  # fmt: skip
    assert rc == 0, err.getvalue()
    assert json.loads(out.getvalue())["control_socket"]["overflow_served"] == 1
    for c in conns:
        c.close()


def test_a_client_dripping_bytes_is_closed_at_the_idle_deadline(idle_server, monkeypatch) -> None:
    """The idle limit counts from the last answer. Before, it was a per-read timeout: a
    byte every 0.2 s (never a whole request) kept a connection for good, and
    MAX_CONNECTIONS such clients answered every operator with "too many connections"."""
    _, path = idle_server
    monkeypatch.setattr(control_socket._Handler, "timeout", 0.3)
    conns = [Conn(path) for _ in range(control_socket.MAX_CONNECTIONS)]
    t0 = time.monotonic()
    answers = []
    while time.monotonic() - t0 < 3.0 and not any(a.get("ok") for a in answers):
        for c in conns:  # a byte every 0.1 s, inside the (test's) 0.3 s limit
            with contextlib.suppress(OSError):
                c.sock.send(b" ")
        time.sleep(0.1)
        if time.monotonic() - t0 > 0.6:  # two idle limits on: an operator tries to get in
            operator = Conn(path)
            operator.send(json.dumps({"cmd": "status"}).encode() + b"\n")
            answers.append(operator.answer())
            operator.close()
    assert answers and answers[-1]["ok"], answers  # old code: "too many connections" for 3 s
    for c in conns:
        # closed by the server: EOF, or a reset if it closed with our bytes unread
        with contextlib.suppress(ConnectionResetError):
            assert c.sock.recv(1) == b""
        c.close()


def test_a_request_resets_the_idle_deadline(idle_server, monkeypatch) -> None:
    _, path = idle_server
    monkeypatch.setattr(control_socket._Handler, "timeout", 0.3)
    c = Conn(path)
    for _ in range(5):  # 1 s in all, a request every 0.2 s: never idle for 0.3 s
        c.send(json.dumps({"cmd": "status"}).encode() + b"\n")
        assert c.answer()["ok"]
        time.sleep(0.2)
    c.close()


def test_finctl_watch_outlives_the_idle_timeout(idle_server, monkeypatch, capsys) -> None:
    """Before: watch kept one connection; once the server closed it as idle (60 s), the next
    refresh failed with a broken pipe (exit 2). A read-only request now reconnects once."""
    from fincontroller import finctl

    _, path = idle_server
    monkeypatch.setattr(control_socket._Handler, "timeout", 0.3)  # stands for the 60 s
    rc = finctl.main(["--socket", path, "watch", "--interval", "0.5", "--count", "2"])
    assert rc == 0, capsys.readouterr().err


def test_a_request_whose_client_hung_up_is_not_applied(live: LiveRig) -> None:
    """The socket thread reaches a ``mode park`` late (here: delayed 0.3 s), after its
    client gave up and closed: it is not applied, and counted. Before, finctl reported
    "did not answer" (exit 2) and the mode changed later all the same."""
    # under LOCAL authority, so that the PARK would be accepted if it were applied
    assert talk(live.path, {"cmd": "authority", "authority": "local"})[0]["ok"]
    disp = live.server.dispatcher
    handle = disp.handle

    def late(doc, client_gone=None):
        time.sleep(0.3)  # the process starved: the client times out and leaves meanwhile
        return handle(doc, client_gone)

    disp.handle = late  # type: ignore[method-assign]
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(live.path)
    s.sendall(json.dumps({"cmd": "mode", "mode": "park"}).encode() + b"\n")
    s.close()
    time.sleep(0.6)
    assert live.rig.loop.modes.mode is Mode.STANDBY
    disp.handle = handle  # type: ignore[method-assign]
    (st,) = talk(live.path, {"cmd": "status"})
    assert st["status"]["control_socket"]["abandoned_requests"] == 1
    # a client that only shut down its sending side still waits: served and applied
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(live.path)
    s.sendall(json.dumps({"cmd": "mode", "mode": "park"}).encode() + b"\n")
    s.shutdown(socket.SHUT_WR)
    assert json.loads(s.makefile("rb").readline())["ok"]
    s.close()
    assert live.rig.loop.modes.mode is Mode.PARK


def test_the_answer_shows_the_mode_the_request_left_not_a_later_one() -> None:
    """The answer's mode and authority are those right after the loop applied the request.
    Before, they were read when the socket thread got round to it: an accepted setpoint
    printed "ok: mode FAULT" after a trip in between."""

    class Modes:
        mode, authority = Mode.FAULT, Authority.REMOTE  # what the loop is in by now

    class Loop:
        running, stopping, modes = True, False, Modes()

        def submit(self, req: Request) -> Request:
            from fincontroller.runtime.modes import Decision

            req.answer(Decision(True), Mode.LOCAL, Authority.LOCAL)
            return req

    out = Dispatcher(Loop()).handle({"cmd": "setpoint", "deg": 10})  # type: ignore[arg-type]
    assert out["ok"] and (out["mode"], out["authority"]) == ("LOCAL", "LOCAL")
