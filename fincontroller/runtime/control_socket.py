"""Operator control socket: newline-delimited JSON over a Unix stream socket (``finctl``).

Runs in non-real-time threads. A request is one JSON object per line, the answer one JSON
object per line; a connection may carry any number of requests::

    {"cmd": "status"}                     -> {"ok": true, "status": {...}}
    {"cmd": "faults"}                     -> {"ok": true, "faults": {...}, "now_s": ...}
    {"cmd": "mode", "mode": "park"}       -> {"ok": true|false, "reason": "...", "mode": "PARK"}
    {"cmd": "authority", "authority": "local"}
    {"cmd": "setpoint", "deg": 12.5}
    {"cmd": "reset"}

Commands that change state are queued to the loop (:meth:`ControlLoop.submit`) and answered
once the loop has applied them at a tick boundary. ``ok`` false always comes with ``error``.
The socket file is created with mode 0660 (owner and group only), optionally chgrp'ed.
"""

from __future__ import annotations

import contextlib
import fcntl
import grp
import json
import math
import os
import select
import socket
import socketserver
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fincontroller.runtime.loop import ControlLoop, Request
from fincontroller.runtime.modes import Authority, parse_mode

SOCKET_MODE = 0o660
ANSWER_TIMEOUT_S = 1.0
MAX_LINE = 4096
#: connections served at once (then OVERFLOW_CONNECTIONS more, one request each). Each is a
#: thread (its stack locked and resident under mlockall: ~8 MB), and the GIL they take is
#: the real-time loop's (measured once, docs/operator.md: 100 idle connections locked
#: 1.5 GB under mlockall, 4 busy ones raised the loop's lateness p99 from 12 µs to 2.4 ms).
MAX_CONNECTIONS = 16
#: beyond them, this many more connections are each served one request within
#: ``OVERFLOW_TIMEOUT_S`` and closed, so that sixteen idle or watching clients cannot lock
#: the operator out of ``finctl mode standby`` (before, the seventeenth was refused)
OVERFLOW_CONNECTIONS = 4
OVERFLOW_TIMEOUT_S = 2.0
#: a connection that sends no complete request for this long is closed (finctl watch asks
#: every --interval, 0.5 s by default)
IDLE_TIMEOUT_S = 60.0
#: requests on one connection are answered at most this often; status polling by an
#: operator is far slower, a client looping on the socket is slowed down
MIN_REQUEST_INTERVAL_S = 0.02
#: connections the kernel queues before they are accepted (socketserver's default is 5: a
#: few polling clients made finctl's connect fail with EAGAIN)
LISTEN_BACKLOG = 64


class Dispatcher:
    """Turns one request object into one answer object (no I/O; testable alone)."""

    def __init__(self, loop: ControlLoop, answer_timeout_s: float = ANSWER_TIMEOUT_S) -> None:
        self.loop = loop
        self.answer_timeout_s = answer_timeout_s
        #: the socket's own counters for the status document (set by the server)
        self.socket_stats: Callable[[], dict[str, int]] | None = None
        #: state-changing requests not applied because their client had gone (it gave up
        #: waiting: applying them later would change what the operator was told failed)
        self.abandoned = 0
        self._lock = threading.Lock()

    def handle(self, doc: Any, client_gone: Callable[[], bool] | None = None) -> dict[str, Any]:
        """The answer to ``doc``. ``client_gone``: asked right before a state-changing
        request goes to the loop; True drops it (counted in ``abandoned``)."""
        if not isinstance(doc, dict) or not isinstance(doc.get("cmd"), str):
            return _err('a request is a JSON object with a "cmd" string')
        cmd = doc["cmd"]
        try:
            if cmd == "status":
                status = self.loop.status()
                if self.socket_stats is not None:
                    status["control_socket"] = self.socket_stats() | {
                        "abandoned_requests": self.abandoned
                    }
                return {"ok": True, "status": status}
            if cmd == "faults":
                return {"ok": True, **self.loop.faults_detail()}
            if cmd == "mode":
                return self._submit(
                    Request("mode", parse_mode(str(doc.get("mode", "")))), client_gone
                )
            if cmd == "authority":
                text = str(doc.get("authority", "")).strip().upper()
                if text not in Authority.__members__:
                    return _err(f"authority must be local or remote, got {doc.get('authority')!r}")
                return self._submit(Request("authority", Authority[text]), client_gone)
            if cmd == "setpoint":
                deg = doc.get("deg")
                if isinstance(deg, bool) or not isinstance(deg, (int, float)):
                    return _err(f"setpoint needs a number of degrees, got {deg!r}")
                try:
                    finite = math.isfinite(deg)
                except OverflowError:  # an integer too large for a float
                    finite = False
                if not finite:
                    return _err("setpoint must be a finite number of degrees")
                return self._submit(Request("setpoint", math.radians(deg)), client_gone)
            if cmd == "reset":
                return self._submit(Request("reset"), client_gone)
        except ValueError as exc:
            return _err(str(exc))
        except RuntimeError as exc:  # StatusBoard.read: no consistent copy (loop stuck mid-write)
            return _err(f"{cmd}: the loop state could not be read ({exc}); try again")
        return _err(f"unknown command {cmd!r} (status, faults, mode, authority, setpoint, reset)")

    def _submit(
        self, req: Request, client_gone: Callable[[], bool] | None = None
    ) -> dict[str, Any]:
        loop = self.loop
        if loop.stopping or not loop.running:
            return _err("the controller loop is not running (starting or stopping)")
        if client_gone is not None and client_gone():
            with self._lock:
                self.abandoned += 1
            return _err("the client hung up before its request was applied (not applied)")
        loop.submit(req)
        if not req.done.wait(self.answer_timeout_s):
            # Too slow: withdraw it, unless the loop has taken it already (then it is being
            # applied, and the real answer follows). The loop never waits for us.
            if loop.withdraw(req):
                return _err(
                    f"the controller loop did not answer within {self.answer_timeout_s:g} s "
                    "(request dropped)"
                )
            if not req.done.wait(self.answer_timeout_s):
                out = _err(
                    "the controller loop took the request but did not answer within "
                    f"{2 * self.answer_timeout_s:g} s: it may still be applied "
                    "(see finctl status)"
                )
                out["outcome_unknown"] = True
                return out
        mode, authority = req.mode, req.authority
        out: dict[str, Any] = {
            "ok": req.accepted,
            "reason": req.reason,
            "mode": mode.name if mode is not None else loop.modes.mode.name,
            "authority": authority.name if authority is not None else loop.modes.authority.name,
        }
        if not req.accepted:
            out["error"] = f"refused: {req.reason}"
        return out


def _err(text: str) -> dict[str, Any]:
    return {"ok": False, "error": text}


class _Handler(socketserver.StreamRequestHandler):
    server: _Server
    timeout = IDLE_TIMEOUT_S  # applied to the connection by StreamRequestHandler.setup

    def handle(self) -> None:
        slot = self.server.admit()
        if slot is None:
            with contextlib.suppress(OSError):
                self.wfile.write(b'{"ok":false,"busy":true,"error":"too many connections"}\n')
                self.wfile.flush()
            return
        try:
            if slot == "overflow":  # one request, soon, then closed
                self._serve(timeout_s=OVERFLOW_TIMEOUT_S, max_requests=1)
            else:
                self._serve()
        finally:
            self.server.leave(slot)

    def _client_gone(self) -> bool:
        """The client closed its end (POLLHUP: both directions; a client that only shut
        down its sending side still waits for the answer)."""
        p = select.poll()
        p.register(self.connection, select.POLLHUP)
        return any(ev & select.POLLHUP for _, ev in p.poll(0))

    def _serve(self, timeout_s: float | None = None, max_requests: int = 0) -> None:
        """Answer each line until EOF, an error, or ``timeout`` s without a complete request
        (``timeout_s`` instead if given; at most ``max_requests`` answers if > 0).

        The idle limit is a deadline from the last answer, not a per-read timeout: a
        client dripping a byte now and then (never a whole request) is closed too, so
        ``MAX_CONNECTIONS`` such clients cannot lock the operators out for good.
        """
        conn = self.connection
        buf = bytearray()
        skipping = False  # discarding the rest of an over-long line (already answered)
        last = 0.0
        timeout = self.timeout if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        answered = 0
        while True:
            nl = buf.find(b"\n")
            if skipping:
                if nl < 0:
                    buf.clear()
                else:
                    del buf[: nl + 1]
                    skipping = False
                    continue
            elif nl >= 0 or len(buf) > MAX_LINE:
                end = nl + 1 if 0 <= nl < MAX_LINE + 1 else MAX_LINE + 1
                line = bytes(buf[:end])
                del buf[:end]
                answer = self._answer(line)
                skipping = len(line) > MAX_LINE and not line.endswith(b"\n")
                try:
                    self.wfile.write((json.dumps(answer, separators=(",", ":")) + "\n").encode())
                    self.wfile.flush()
                except OSError:
                    return
                answered += 1
                if answered == max_requests:
                    return
                now = time.monotonic()
                if now - last < MIN_REQUEST_INTERVAL_S:
                    time.sleep(MIN_REQUEST_INTERVAL_S - (now - last))
                last = time.monotonic()
                deadline = last + timeout
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            try:
                conn.settimeout(remaining)
                chunk = conn.recv(MAX_LINE + 1)
            except OSError:  # the idle deadline (TimeoutError), or the client gone
                return
            if not chunk:
                return
            buf += chunk

    def _answer(self, line: bytes) -> dict[str, Any]:
        if len(line) > MAX_LINE:
            return _err(f"request longer than {MAX_LINE} bytes")  # one answer per line
        try:
            doc = json.loads(line)
        except ValueError as exc:
            return _err(f"not JSON: {exc}")
        except RecursionError:
            return _err("not JSON: nested too deeply")
        return self.server.dispatcher.handle(doc, self._client_gone)


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True
    allow_reuse_address = False
    request_queue_size = LISTEN_BACKLOG

    def __init__(self, path: str, dispatcher: Dispatcher) -> None:
        self.dispatcher = dispatcher
        self._lock = threading.Lock()
        self.connections = 0
        self.overflow_connections = 0  # open now, beyond MAX_CONNECTIONS
        self.overflow_served = 0  # connections served in an overflow slot, since start
        self.refused_connections = 0
        dispatcher.socket_stats = self.stats
        super().__init__(path, _Handler, bind_and_activate=False)

    def admit(self) -> str | None:
        """A slot for a new connection: ``"normal"``, ``"overflow"`` (one request), or
        None (refused, counted)."""
        with self._lock:
            if self.connections < MAX_CONNECTIONS:
                self.connections += 1
                return "normal"
            if self.overflow_connections < OVERFLOW_CONNECTIONS:
                self.overflow_connections += 1
                self.overflow_served += 1
                return "overflow"
            self.refused_connections += 1
            return None

    def leave(self, slot: str) -> None:
        with self._lock:
            if slot == "overflow":
                self.overflow_connections -= 1
            else:
                self.connections -= 1

    def stats(self) -> dict[str, int]:
        with self._lock:
            return {
                "connections": self.connections + self.overflow_connections,
                "overflow_served": self.overflow_served,
                "refused_connections": self.refused_connections,
            }


def _lock_socket_path(path: Path) -> int:
    """Take ``<socket>.lock`` (flock, exclusive) for this daemon's lifetime; its descriptor.

    The probe below cannot tell a daemon that has bound its socket but not yet listened
    from a stale socket: a second daemon starting in that window removed the first one's
    socket and both ran. The lock closes the window (it is released with the process, so a
    crashed daemon leaves nothing that blocks the next start)."""
    lock_path = path.with_name(path.name + ".lock")
    try:  # read-only is enough for flock; owner-only, so nobody else can take the lock
        fd = os.open(lock_path, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        raise OSError(f"{lock_path}: cannot open the socket's lock file: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OSError(
            f"{path}: another fincontroller is starting or serving this socket "
            f"(it holds {lock_path})"
        ) from None
    except BaseException:
        os.close(fd)
        raise
    return fd


def _someone_listens(path: Path) -> bool:
    """Whether a process serves the socket at ``path``. Only a refused connection (or a
    vanished file) means a stale socket: a busy server whose backlog is full answers EAGAIN,
    and was taken for stale (a second daemon then replaced the live one's socket)."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    probe.settimeout(0.5)
    try:
        probe.connect(str(path))
    except (BlockingIOError, TimeoutError):
        return True  # EAGAIN, a time-out: someone is there, only busy
    except PermissionError as exc:
        raise OSError(f"{path}: cannot tell whether it is in use: {exc}") from None
    except OSError:
        return False  # refused, gone: a stale socket
    finally:
        probe.close()
    return True


class ControlServer:
    """The socket server in a background thread; :meth:`start` binds (0660), :meth:`stop`."""

    def __init__(self, path: str | Path, loop: ControlLoop, group: str | None = None) -> None:
        self.path = Path(path)
        self.group = group
        self.dispatcher = Dispatcher(loop)
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self._lock_fd: int | None = None
        self._bound: tuple[int, int] = (-1, -1)  # (st_dev, st_ino) of the socket bound

    def start(self) -> None:
        """Bind and listen; OSError (e.g. the directory is missing) propagates to the caller."""
        p = self.path
        if not p.parent.is_dir():  # before: "[Errno 2] No such file or directory", unnamed
            raise OSError(
                f"{p.parent}: no such directory for the control socket (under systemd the "
                "unit's RuntimeDirectory=fincontroller creates /run/fincontroller)"
            )
        self._lock_fd = _lock_socket_path(p)
        try:
            self._server = server = self._bind_and_listen(p)
        except BaseException:
            self._release_lock()
            raise
        self._thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.05}, name="fin-ctl", daemon=True
        )
        self._thread.start()

    def _bind_and_listen(self, p: Path) -> _Server:
        if p.exists() or p.is_symlink():
            if not stat.S_ISSOCK(p.lstat().st_mode):
                raise OSError(f"{p} exists and is not a socket")
            if _someone_listens(p):
                raise OSError(f"{p}: another fincontroller is serving this socket")
            p.unlink()  # stale socket from a previous run
        server = _Server(str(p), self.dispatcher)
        old = os.umask(0o117)  # the socket node is created 0660 from the start
        try:
            server.server_bind()
        except BaseException:
            server.server_close()
            raise
        finally:
            os.umask(old)
        try:
            st = p.lstat()
            self._bound = (st.st_dev, st.st_ino)
            os.chmod(p, SOCKET_MODE)
            if self.group is not None:
                os.chown(p, -1, grp.getgrnam(self.group).gr_gid)
            server.server_activate()
        except BaseException:
            # a refused start leaves nothing behind: before, a failed chown (EPERM) left the
            # bound socket file and its open descriptor
            server.server_close()
            with contextlib.suppress(OSError):
                if (p.lstat().st_dev, p.lstat().st_ino) == self._bound:
                    p.unlink()
            raise
        return server

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            os.close(fd)  # releases the flock; the lock file stays (unlinking it would race)

    def stop(self) -> None:
        server, self._server = self._server, None
        if server is None:
            return
        server.shutdown()
        server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        # only the socket this server bound: another daemon's (started against it) stays
        with contextlib.suppress(FileNotFoundError):
            st = self.path.lstat()
            if (st.st_dev, st.st_ino) == self._bound:
                self.path.unlink()
        self._release_lock()
