"""finctl against a live (in-process) loop and socket: outputs and exit codes."""

from __future__ import annotations

import contextlib
import io
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fincontroller import finctl
from fincontroller.runtime.modes import Mode

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import LiveRig
except ModuleNotFoundError:
    from loop_rig import LiveRig  # type: ignore[no-redef]


def run(sock: str, *argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = finctl.run(finctl.build_parser().parse_args(["--socket", sock, *argv]), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def live(tmp_path: Path):
    with LiveRig(str(tmp_path / "ctl.sock")) as lr:
        t0 = time.monotonic()
        while lr.rig.loop.modes.mode is not Mode.STANDBY:
            assert time.monotonic() - t0 < 10
            time.sleep(0.01)
        yield lr


def test_status_json_has_the_documented_keys(live: LiveRig) -> None:
    code, out, _ = run(live.path, "status", "--json")
    assert code == 0
    s = json.loads(out)
    for key in ("mode", "authority", "fin_angle_deg", "command_deg", "swash_deg", "faults", "loop"):
        assert key in s
    assert isinstance(s["faults"], list)
    assert {"lateness_p99_us", "overruns"} <= set(s["loop"])


def test_status_text(live: LiveRig) -> None:
    code, out, _ = run(live.path, "status")
    assert code == 0 and "STANDBY" in out and "lateness p99" in out


def status_of(live: LiveRig) -> dict:
    return json.loads(run(live.path, "status", "--json")[1])


def test_local_operation_sequence(live: LiveRig) -> None:
    before = status_of(live)
    code, _, err = run(live.path, "mode", "local")
    assert code == 1 and "refused" in err and "REMOTE" in err
    after = status_of(live)  # refused: nothing changed
    assert (after["mode"], after["authority"]) == (before["mode"], before["authority"])
    assert run(live.path, "authority", "local")[0] == 0
    code, out, _ = run(live.path, "mode", "local")
    assert code == 0 and "mode LOCAL" in out
    assert run(live.path, "setpoint", "8.5")[0] == 0
    s = json.loads(run(live.path, "status", "--json")[1])
    assert s["command_deg"] == pytest.approx(8.5)
    code, _, err = run(live.path, "setpoint", "60")
    assert code == 1 and "limit" in err
    s = status_of(live)  # refused: the set-point is still 8.5°
    assert s["command_deg"] == pytest.approx(8.5) and s["setpoint_deg"] == pytest.approx(8.5)
    code, _, err = run(live.path, "authority", "remote")  # refused while in LOCAL mode
    assert code == 1 and "refused" in err
    assert status_of(live)["authority"] == "LOCAL"
    assert run(live.path, "mode", "park")[0] == 0
    with pytest.raises(SystemExit) as exc:  # bad usage: refused by finctl itself (exit 2)
        run(live.path, "mode", "hover")
    assert exc.value.code == 2
    s = json.loads(run(live.path, "status", "--json")[1])
    assert s["mode"] == "PARK"  # nothing changed


def test_faults_and_reset(live: LiveRig) -> None:
    code, out, _ = run(live.path, "faults")
    assert code == 0 and "fin_sensor_timeout" in out and "latched" in out
    code, out, _ = run(live.path, "faults", "--json")
    assert code == 0 and "over_travel" in json.loads(out)["faults"]
    code, out, _ = run(live.path, "reset")
    assert code == 0 and "no latched fault" in out


def test_watch_refreshes(live: LiveRig) -> None:
    code, out, _ = run(live.path, "watch", "--interval", "0.05", "--count", "3")
    assert code == 0 and out.count("finctl watch") == 3


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["watch", "--count", "-1"], "--count: must be 0 or more"),
        (["watch", "--interval", "0"], "--interval: must be a positive number"),
        (["watch", "--interval", "nan"], "--interval: must be a positive number"),
        # before: drew once, then an OverflowError traceback in time.sleep (exit 1)
        (["watch", "--interval", "1e10"], "--interval: must be a positive number of seconds up"),
        # before: sent to the daemon, refused there with exit 1 (or sent as NaN, not JSON)
        (["mode", "bogus"], "argument mode: invalid choice: 'bogus'"),
        (["mode", "fault"], "argument mode: invalid choice: 'fault'"),
        (["mode", "init"], "argument mode: invalid choice: 'init'"),
        (["setpoint", "nan"], "argument deg: must be a finite number, got nan"),
        (["setpoint", "inf"], "argument deg: must be a finite number, got inf"),
        (["setpoint", "1e309"], "argument deg: must be a finite number, got 1e309"),
        (["setpoint", "ten"], "argument deg: not a number: 'ten'"),
        # before: taken as Python reads them (10, 3, 3)
        (["setpoint", "1_0"], "argument deg: not a number: '1_0'"),
        (["setpoint", "\u0663"], "argument deg: not a number: '\u0663'"),
        (["setpoint", " 3"], "argument deg: not a number: ' 3'"),
        (["watch", "--count", "\uff13"], "--count: not an integer: '\uff13'"),
        # before: "the following arguments are required: deg" (taken for an option)
        (["setpoint", "-inf"], "argument deg: must be a finite number, got -inf"),
    ],
)
def test_watch_refuses_bad_arguments_before_connecting(
    tmp_path: Path, args: list[str], needle: str, capsys
) -> None:
    """Before: --count -1 never stopped. Refused by the parser (exit 2): nothing is sent."""
    with pytest.raises(SystemExit) as exc:
        finctl.main(["--socket", str(tmp_path / "none.sock"), *args])
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err


def test_unreachable_daemon(tmp_path: Path) -> None:
    code, out, err = run(str(tmp_path / "none.sock"), "status")
    assert code == 2 and out == ""
    assert "cannot reach fincontroller" in err and "is the service running?" in err


def test_main_entry_point_uses_env_socket(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("FINCTL_SOCKET", str(tmp_path / "env.sock"))
    assert finctl.main(["status"]) == 2
    assert "env.sock" in capsys.readouterr().err


def _finctl(sock: str, *argv: str, stdout: object) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "fincontroller.finctl", "--socket", sock, *argv],
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this machine")
@pytest.mark.parametrize("argv", [["status", "--json"], ["faults"], ["status"]])
def test_output_that_cannot_be_written_is_one_line_and_exit_3(
    live: LiveRig, argv: list[str]
) -> None:
    """Before: a traceback (OSError ENOSPC) and exit 1, finctl's "refused"."""
    with open("/dev/full", "w") as full:
        p = _finctl(live.path, *argv, stdout=full)
        _, err = p.communicate(timeout=30)
    assert p.returncode == finctl.EXIT_OUTPUT, err
    assert "Traceback" not in err
    assert err.strip().splitlines() == ["finctl: cannot write the output: No space left on device"]


def test_watch_into_a_pipe_closed_by_its_reader_ends_quietly(live: LiveRig) -> None:
    """``finctl watch | head -2``: before, a BrokenPipeError traceback and exit 1."""
    p = _finctl(live.path, "watch", "--interval", "0.05", "--count", "200", stdout=subprocess.PIPE)
    assert p.stdout is not None
    assert "finctl watch" in p.stdout.readline()
    p.stdout.close()  # the reader goes away
    _, err = p.communicate(timeout=30)
    assert p.returncode == finctl.EXIT_OUTPUT and err == ""


def test_a_mode_written_with_a_dash_or_capitals_is_the_operator_mode() -> None:
    """`finctl mode zero-speed` and `ZERO_SPEED` both mean zero_speed (a mutation review:
    dropping the normalisation failed no test)."""
    from fincontroller.finctl import build_parser

    for text in ("zero-speed", "ZERO_SPEED", " Zero-Speed "):
        assert build_parser().parse_args(["mode", text]).mode == "zero_speed"


def _serve_once(path: str, behave) -> threading.Thread:
    """A fake service at ``path`` that accepts one connection and runs ``behave(conn)``."""
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(1)

    def run() -> None:
        conn, _ = srv.accept()
        try:
            behave(conn)
        finally:
            conn.close()
            srv.close()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_a_busy_service_is_unreachable_not_a_refusal(tmp_path: Path) -> None:
    """ "too many connections" is no verdict of the service: exit 2, not 1. The answer is
    read even when the service closed before finctl sent (a broken pipe)."""
    path = str(tmp_path / "busy.sock")
    t = _serve_once(
        path, lambda c: c.sendall(b'{"ok":false,"busy":true,"error":"too many connections"}\n')
    )
    client = finctl.Client(path)
    client.connect()
    t.join(2)  # answered and closed before the client writes: its send breaks the pipe
    err = io.StringIO()
    code = finctl._print_answer(client.call({"cmd": "mode", "mode": "standby"}), io.StringIO(), err)
    client.close()
    assert code == finctl.EXIT_UNREACHABLE and "too many connections" in err.getvalue()


def test_no_answer_to_a_state_changing_request_is_an_unknown_outcome(tmp_path: Path) -> None:
    """No answer in time to ``mode park``: exit 4 and "may or may not have been applied".
    Before: exit 2, "unreachable", while the service applied it later."""
    path = str(tmp_path / "mute.sock")
    t = _serve_once(path, lambda c: time.sleep(0.5))
    client = finctl.Client(path, timeout_s=0.2)
    with pytest.raises(finctl.NoAnswer, match="may or may not have been applied"):
        client.call({"cmd": "mode", "mode": "park"})
    client.close()
    t.join(2)


def test_the_answer_deadline_is_one_for_the_whole_answer(tmp_path: Path) -> None:
    """A peer dripping a byte every 0.1 s (never a newline) is given up at the deadline.
    Before, the timeout applied to each read: finctl waited for good."""
    path = str(tmp_path / "drip.sock")

    def drip(c: socket.socket) -> None:
        for _ in range(30):
            with contextlib.suppress(OSError):
                c.sendall(b" ")
            time.sleep(0.1)

    t = _serve_once(path, drip)
    client = finctl.Client(path, timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(finctl.Unreachable, match=r"did not answer within 0\.5 s"):
        client.call({"cmd": "status"})
    assert time.monotonic() - t0 < 1.5
    client.close()
    t.join(4)


def test_an_empty_finctl_socket_variable_means_the_default(monkeypatch) -> None:
    monkeypatch.setenv("FINCTL_SOCKET", "")
    assert finctl.build_parser().parse_args(["status"]).socket == finctl.DEFAULT_SOCKET


def test_a_negative_setpoint_with_an_exponent_needs_no_double_dash() -> None:
    """Before: argparse took "-1e1" for an option ("the following arguments are required")."""
    argv = finctl._negative_setpoint_as_value(["setpoint", "-1e1"])
    assert finctl.build_parser().parse_args(argv).deg == -10.0
    assert finctl._negative_setpoint_as_value(["setpoint", "--", "-1e1"]) == [
        "setpoint",
        "--",
        "-1e1",
    ]


def test_the_old_status_mark_follows_the_publishing_period() -> None:
    """A copy 0.3 s old is stale at the default 20 ms period, not at a 0.5 s one (a
    reviewer saw a healthy loop with ``service.status_period_s=0.5`` marked "not ticking")."""
    assert "OLD" in finctl._age_mark(0.3, 0.02)
    assert finctl._age_mark(0.3, 0.5) == ""
    assert "OLD" in finctl._age_mark(1.6, 0.5)
    assert finctl._age_mark(None, 0.02) == ""
