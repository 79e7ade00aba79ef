"""finctl's answer deadline counts from the request, also across a read that got a part of
the answer: a peer that sends one byte just before the deadline and then nothing is given up
at the deadline, not a whole timeout after that byte."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

from fincontroller import finctl


def test_a_late_partial_answer_does_not_extend_the_deadline(tmp_path: Path) -> None:
    path = str(tmp_path / "late.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(path)
    srv.listen(1)

    def one_byte_late() -> None:
        conn, _ = srv.accept()
        time.sleep(0.8)  # of finctl's 1.0 s
        conn.sendall(b" ")
        time.sleep(1.5)
        conn.close()
        srv.close()

    t = threading.Thread(target=one_byte_late, daemon=True)
    t.start()
    client = finctl.Client(path, timeout_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(finctl.Unreachable, match=r"did not answer within 1 s"):
        client.call({"cmd": "status"})
    elapsed = time.monotonic() - t0
    client.close()
    assert elapsed < 1.4, elapsed  # a per-read timeout: about 1.8 s
    t.join(3)
