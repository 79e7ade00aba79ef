"""The daemon's log writer: a failed write is counted, never raised; the stream is given up."""

from __future__ import annotations

import io
import os

from fincontroller.runtime.logoutput import LineWriter
from fincontroller.runtime.logqueue import LogQueue


def test_lines_go_to_the_file_while_it_works() -> None:
    buf = io.StringIO()
    w = LineWriter(buf)
    w.info('{"event": "a"}')
    w.error('{"event": "b"}')
    assert buf.getvalue() == '{"event": "a"}\n{"event": "b"}\n' and w.failures == 0


def test_a_pipe_without_reader_counts_every_line_and_is_pointed_at_dev_null() -> None:
    r, wfd = os.pipe()
    os.close(r)
    f = os.fdopen(wfd, "w")
    w = LineWriter(f)
    for _ in range(3):
        w.info("x")  # EPIPE (Python ignores SIGPIPE): no exception
    assert w.broken and w.failures == 3 and "BrokenPipeError" in w.last_error
    assert os.path.samestat(os.fstat(wfd), os.stat(os.devnull))
    f.close()  # the buffered line now goes to /dev/null: no error at close either


def test_a_closed_file_object_is_counted_too() -> None:
    f = io.StringIO()
    f.close()
    w = LineWriter(f)
    w.warning("x")
    assert w.broken and w.failures == 1 and "ValueError" in w.last_error


def test_the_queue_reports_lines_its_output_lost() -> None:
    w = LineWriter(io.StringIO())
    q = LogQueue(maxlen=4, output=w)
    w.broken = True
    w.info("lost")
    q.put("e", {})
    assert q.dropped == 1  # nothing lost in the queue, one line lost by the writer
