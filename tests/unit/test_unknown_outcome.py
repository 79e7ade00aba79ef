"""A state-changing request whose outcome is unknown (the loop took it but did not answer
in time; or finctl got no answer at all) ends finctl with exit 4, "may or may not have been
applied", never with 1 (refused) or 2 (unreachable): the operator must check the status."""

from __future__ import annotations

import io
import socket
import threading
import time
from pathlib import Path

import pytest

from fincontroller import finctl
from fincontroller.runtime.control_socket import Dispatcher

try:  # tests/ as a package (tests/unit/__init__.py present) or tests/unit on sys.path
    from tests.unit.loop_rig import Rig
except ModuleNotFoundError:
    from loop_rig import Rig  # type: ignore[no-redef]


def test_a_request_taken_but_not_answered_is_flagged_and_exits_4(monkeypatch) -> None:
    """The dispatcher's answer is flagged ``outcome_unknown``; finctl maps it to exit 4."""
    rig = Rig()
    rig.loop.running = True  # but nobody ticks it
    rig.to_standby()
    monkeypatch.setattr(rig.loop, "withdraw", lambda req: False)  # the loop has taken it
    answer = Dispatcher(rig.loop, answer_timeout_s=0.02).handle(
        {"cmd": "authority", "authority": "local"}
    )
    rig.close()
    assert not answer["ok"] and answer["outcome_unknown"] is True, answer
    err = io.StringIO()
    assert finctl._print_answer(answer, io.StringIO(), err) == finctl.EXIT_UNKNOWN == 4
    assert "may still be applied" in err.getvalue()


def test_finctl_exits_4_when_a_state_changing_request_gets_no_answer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = str(tmp_path / "mute.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(1)

    def mute() -> None:  # reads the request, never answers
        conn, _ = srv.accept()
        time.sleep(0.6)
        conn.close()
        srv.close()

    t = threading.Thread(target=mute, daemon=True)
    t.start()
    real = finctl.Client

    class QuickClient(real):  # type: ignore[misc, valid-type]
        def __init__(self, p: str, timeout_s: float = 0.2) -> None:
            super().__init__(p, timeout_s)

    monkeypatch.setattr(finctl, "Client", QuickClient)
    err = io.StringIO()
    args = finctl.build_parser().parse_args(["--socket", path, "mode", "park"])
    assert finctl.run(args, io.StringIO(), err) == finctl.EXIT_UNKNOWN
    assert "may or may not have been applied" in err.getvalue()
    t.join(2)
