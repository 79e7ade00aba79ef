"""``finctl``: the operator's command line for the fincontroller service.

Talks newline-delimited JSON to the service's Unix socket (``service.socket``; default
``$FINCTL_SOCKET`` or ``/run/fincontroller/control.sock``). Exit status: 0 done,
1 refused by the service (the reason is printed), 2 daemon unreachable or bad usage,
3 the output could not be written (a full disk; a closed pipe, e.g. ``| head``, silently),
4 a state-changing request got no answer in time: it may or may not have been applied
(``finctl status`` tells).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import time
from typing import Any, TextIO

from fincontroller.cliutil import finite_float, non_negative_int, positive_seconds

#: the modes an operator may request (INIT and FAULT are the system's own)
OPERATOR_MODES = ("standby", "park", "conventional", "zero_speed", "local")


def _mode_name(text: str) -> str:
    """``zero-speed`` / ``ZERO_SPEED`` → ``zero_speed`` (then checked against the choices)."""
    return text.strip().lower().replace("-", "_")


DEFAULT_SOCKET = "/run/fincontroller/control.sock"
EXIT_OK, EXIT_REFUSED, EXIT_UNREACHABLE, EXIT_OUTPUT, EXIT_UNKNOWN = 0, 1, 2, 3, 4
#: the requests that change nothing (answered again on a new connection if need be)
READ_ONLY = ("status", "faults")


class Unreachable(Exception):  # noqa: N818 - reads better at the call site
    """The daemon could not be reached or answered nonsense."""


class _Closed(Unreachable):
    """The service closed the connection (or reset it) before answering."""


class NoAnswer(Unreachable):
    """A state-changing request was sent but not answered in time: its outcome is unknown."""


class Client:
    """One connection to the control socket; ``call(doc)`` sends a request, returns the answer."""

    def __init__(self, path: str, timeout_s: float = 3.0) -> None:
        self.path = path
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""

    def connect(self) -> None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(self.timeout_s)
        try:
            # a busy service whose listen queue is full answers EAGAIN (a Unix socket does
            # not wait for room): that is not "not running", try again within the timeout
            deadline = time.monotonic() + self.timeout_s
            while True:
                try:
                    s.connect(self.path)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        raise
                    time.sleep(0.01)
        except OSError as exc:
            s.close()
            hint = " (is the service running?)"
            if isinstance(exc, PermissionError):
                hint = " (are you in the service's group?)"
            elif isinstance(exc, BlockingIOError):
                hint = " (the service is running but did not accept the connection in time)"
            raise Unreachable(
                f"cannot reach fincontroller at {self.path}: {exc.strerror or exc}{hint}"
            ) from None
        self._sock = s

    def call(self, doc: dict[str, Any]) -> dict[str, Any]:
        """Send ``doc``, return the answer. A read-only request (status, faults) on a
        connection the service closed meanwhile (idle for its 60 s limit, e.g. ``watch
        --interval 90``) is sent again once on a new connection."""
        try:
            return self._call(doc)
        except _Closed:
            if doc.get("cmd") not in READ_ONLY:
                raise
            self.close()
            return self._call(doc)

    def _call(self, doc: dict[str, Any]) -> dict[str, Any]:
        if self._sock is None:
            self.connect()
        sock = self._sock
        assert sock is not None
        # one deadline for the whole answer: a per-read timeout let a peer dripping a byte
        # every 2 s keep finctl waiting for good
        deadline = time.monotonic() + self.timeout_s
        try:
            # a broken pipe: the service answered and closed before we sent (e.g. "too
            # many connections"); its answer may be waiting
            with contextlib.suppress(BrokenPipeError):
                sock.sendall((json.dumps(doc, allow_nan=False) + "\n").encode())
            while b"\n" not in self._buf:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError
                sock.settimeout(remaining)
                chunk = sock.recv(65536)
                if not chunk:
                    raise _Closed("fincontroller closed the connection without an answer")
                self._buf += chunk
        except TimeoutError:
            if doc.get("cmd") in READ_ONLY:
                raise Unreachable(
                    f"fincontroller did not answer within {self.timeout_s:g} s"
                ) from None
            raise NoAnswer(
                f"fincontroller did not answer within {self.timeout_s:g} s: the request may "
                "or may not have been applied (see finctl status)"
            ) from None
        except ConnectionResetError as exc:
            raise _Closed(f"connection to fincontroller failed: {exc}") from None
        except OSError as exc:
            raise Unreachable(f"connection to fincontroller failed: {exc}") from None
        line, _, self._buf = self._buf.partition(b"\n")
        try:
            answer = json.loads(line)
        except ValueError:
            raise Unreachable(f"fincontroller sent something that is not JSON: {line!r}") from None
        if not isinstance(answer, dict):
            raise Unreachable("fincontroller sent an answer that is not an object")
        return answer

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._buf = b""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="finctl", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--socket",
        default=os.environ.get("FINCTL_SOCKET") or DEFAULT_SOCKET,  # set but empty: default
        help="control socket of the service (default: $FINCTL_SOCKET or %(default)s)",
    )
    sub = p.add_subparsers(dest="command", required=True)
    st = sub.add_parser("status", help="mode, authority, angles, faults, loop timing")
    st.add_argument("--json", action="store_true", help="the full status document as JSON")
    m = sub.add_parser("mode", help="request a mode")
    m.add_argument(
        "mode",
        type=_mode_name,
        choices=OPERATOR_MODES,
        help="standby | park | conventional | zero_speed | local (see docs/operator.md)",
    )
    a = sub.add_parser("authority", help="take (local) or hand back (remote) control")
    a.add_argument("authority", choices=("local", "remote"))
    sp = sub.add_parser("setpoint", help="fin angle setpoint in degrees (LOCAL mode)")
    sp.add_argument("deg", type=finite_float, help="degrees, e.g. 10, -12.5 or -1e1")
    f = sub.add_parser("faults", help="every fault: level, count, first/last seen, latched")
    f.add_argument("--json", action="store_true")
    sub.add_parser("reset", help="reset a latched FAULT (only once its cause is gone)")
    w = sub.add_parser("watch", help="live view of the status (Ctrl-C to leave)")
    w.add_argument("--interval", type=positive_seconds, default=0.5, help="refresh period [s]")
    w.add_argument(
        "--count", type=non_negative_int, default=0, help="stop after N refreshes (0: never)"
    )
    return p


def format_status(s: dict[str, Any]) -> str:
    lp = s.get("loop", {})
    law = s.get("fin_law", {})
    faults = ", ".join(s.get("faults") or []) or "none"
    warn = ", ".join(s.get("recent_warnings") or [])
    lines = [
        f"mode         {s.get('mode')}   authority {s.get('authority')}   "
        f"controller {s.get('controller')}",
        f"fin angle    {s.get('fin_angle_deg'):8.2f} deg{_sample_mark(s.get('fin_sample'))}"
        f"   command {s.get('command_deg'):8.2f} deg   limit {s.get('limit_deg'):6.2f} deg",
        f"swashplate   {s.get('swash_deg'):8.2f} deg{_sample_mark(s.get('swash_sample'))}"
        f"   swash sp {s.get('swash_setpoint_deg'):7.2f} deg   valve {s.get('valve_ma'):7.3f} mA",
        f"ship speed   {s.get('ship_speed_kn'):6.2f} kn   CCU command "
        f"{s.get('ccu', {}).get('command_deg', 0.0):7.2f} deg "
        f"({'fresh' if s.get('ccu', {}).get('fresh') else 'absent'}"
        + (
            f", CCU {s['ccu']['node_state']}"
            if s.get("ccu", {}).get("node_state") not in (None, "OPERATIONAL")
            else ""
        )
        + ")",
        _hpu_line(s.get("hpu") or {}),
        f"faults       {faults}" + (f"   (recent warnings: {warn})" if warn else ""),
        f"loop         {lp.get('rate_hz')} Hz, ticks {lp.get('ticks')}, lateness p99 "
        f"{lp.get('lateness_p99_us')} us, max {lp.get('lateness_max_us')} us, "
        f"overruns {lp.get('overruns')}"
        + _age_mark(s.get("age_s"), s.get("status_period_s") or 0.02),
        f"counts       e2e errors {s.get('e2e_errors')}, foreign valve commands "
        f"{s.get('foreign_valve_commands')}, implausible samples "
        f"{s.get('implausible_samples')}, solver fallbacks {law.get('solver_fallbacks')}, "
        f"estimator resets {law.get('estimator_resets')}, rejected inputs "
        f"{law.get('rejected_inputs')}",
    ]
    return "\n".join(lines)


def _sample_mark(state: str | None) -> str:
    """After an angle: nothing while its sensor is fresh; otherwise what the value is."""
    return {"none": " (no sample)", "stale": " (stale)"}.get(state or "fresh", "")


#: a status copy older than this, and than three of its publishing periods, is said to be
STALE_STATUS_S = 0.2


def _age_mark(age_s: float | None, period_s: float) -> str:
    if age_s is None or age_s <= max(STALE_STATUS_S, 3.0 * period_s):
        return ""
    return f"   STATUS {age_s:.1f} s OLD (the loop is not ticking)"


def _hpu_line(h: dict[str, Any]) -> str:
    if h.get("motor_running") is None:
        return "hpu          no HpuStatus received"
    return (
        f"hpu          line {h['line_pressure_max_mpa']:5.2f} MPa, charge "
        f"{h['charge_pressure_mpa']:4.2f} MPa, oil {h['oil_level_pct']:5.1f} % "
        f"{h['oil_temperature_c']:5.1f} degC, motor "
        f"{'running' if h['motor_running'] else 'STOPPED'}, filter "
        f"{'CLOGGED' if h['filter_clogged'] else 'ok'}" + ("" if h.get("fresh") else " (stale)")
    )


def format_faults(doc: dict[str, Any]) -> str:
    rows = [f"{'fault':<22} {'level':<8} {'count':>5} {'trips':>5} {'first(s)':>9} latched"]
    for name, f in doc.get("faults", {}).items():
        first = f.get("first_seen_s")
        rows.append(
            f"{name:<22} {f.get('level'):<8} {f.get('count'):>5} {f.get('trips'):>5} "
            f"{'-' if first is None else f'{first:.3f}':>9} {'yes' if f.get('latched') else ''}"
        )
    return "\n".join(rows)


def _print_answer(answer: dict[str, Any], out: TextIO, err: TextIO) -> int:
    if answer.get("ok"):
        extra = f" ({answer['reason']})" if answer.get("reason") else ""
        print(
            f"ok: mode {answer.get('mode')}, authority {answer.get('authority')}{extra}", file=out
        )
        return EXIT_OK
    print(f"finctl: {answer.get('error', 'refused')}", file=err)
    if answer.get("busy"):  # not the service's verdict: it could not take the request
        return EXIT_UNREACHABLE
    if answer.get("outcome_unknown"):
        return EXIT_UNKNOWN
    return EXIT_REFUSED


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    client = Client(args.socket)
    try:
        rc = _dispatch(client, args, out, err)
        out.flush()  # a failed write shows here, not as a traceback at interpreter exit
        return rc
    except NoAnswer as exc:
        print(f"finctl: {exc}", file=err)
        return EXIT_UNKNOWN
    except Unreachable as exc:
        print(f"finctl: {exc}", file=err)
        return EXIT_UNREACHABLE
    except OSError as exc:  # writing the output failed (the client's own errors are Unreachable)
        _output_failed(exc, out, err)
        return EXIT_OUTPUT
    finally:
        client.close()


def _output_failed(exc: OSError, out: TextIO, err: TextIO) -> None:
    """A closed pipe (``finctl watch | head``) ends quietly; anything else (a full disk) is
    said on stderr. Either way the rest of the output goes nowhere, so that the interpreter's
    own flush at exit does not fail again with a traceback."""
    if out is sys.stdout:
        with contextlib.suppress(OSError, ValueError):  # no file behind stdout: nothing to do
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
    if isinstance(exc, BrokenPipeError):
        return
    with contextlib.suppress(OSError):  # stderr gone too: the exit status still tells
        print(f"finctl: cannot write the output: {exc.strerror or exc}", file=err)


def _dispatch(client: Client, args: argparse.Namespace, out: TextIO, err: TextIO) -> int:
    """Run ``args.command`` on ``client``, printing to ``out`` / ``err``; the exit status."""
    if args.command == "status":
        ans = client.call({"cmd": "status"})
        if not ans.get("ok"):
            return _print_answer(ans, out, err)
        s = ans["status"]
        print(json.dumps(s, indent=2) if args.json else format_status(s), file=out)
        return EXIT_OK
    if args.command == "faults":
        ans = client.call({"cmd": "faults"})
        if not ans.get("ok"):
            return _print_answer(ans, out, err)
        doc = {k: v for k, v in ans.items() if k != "ok"}
        print(json.dumps(doc, indent=2) if args.json else format_faults(doc), file=out)
        return EXIT_OK
    if args.command == "mode":
        return _print_answer(client.call({"cmd": "mode", "mode": args.mode}), out, err)
    if args.command == "authority":
        doc = {"cmd": "authority", "authority": args.authority}
        return _print_answer(client.call(doc), out, err)
    if args.command == "setpoint":
        return _print_answer(client.call({"cmd": "setpoint", "deg": args.deg}), out, err)
    if args.command == "reset":
        return _print_answer(client.call({"cmd": "reset"}), out, err)
    if args.command == "watch":
        return _watch(client, args, out)
    return EXIT_UNREACHABLE  # pragma: no cover - argparse guarantees a known command


def _watch(client: Client, args: argparse.Namespace, out: TextIO) -> int:
    tty = out.isatty()
    n = 0
    try:
        while True:
            ans = client.call({"cmd": "status"})
            text = format_status(ans["status"]) if ans.get("ok") else ans.get("error", "?")
            stamp = time.strftime("%H:%M:%S")
            if tty:
                out.write("\x1b[H\x1b[2J")  # home + clear screen
            out.write(f"finctl watch  {args.socket}  {stamp}\n{text}\n")
            if not tty:
                out.write("\n")
            out.flush()
            n += 1
            if args.count and n >= args.count:
                return EXIT_OK
            time.sleep(max(0.05, args.interval))
    except KeyboardInterrupt:
        return EXIT_OK


def _negative_setpoint_as_value(argv: list[str]) -> list[str]:
    """``setpoint -1e1``: argparse takes "-1e1" for an option (it knows only -1 and -1.5 as
    negative numbers) and said "the following arguments are required: deg"; a negative
    number right after ``setpoint`` is its value."""
    out = list(argv)
    if "setpoint" in out and "--" not in out:
        i = out.index("setpoint") + 1
        if i < len(out) and out[i].startswith("-"):
            try:
                float(out[i])
            except ValueError:
                return out
            out.insert(i, "--")
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return run(build_parser().parse_args(_negative_setpoint_as_value(argv)))


if __name__ == "__main__":
    sys.exit(main())
