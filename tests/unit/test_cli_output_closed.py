"""A command whose output pipe its reader closes (``… | head``) ends quietly, exit 3."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from hil import cli as hil_cli


def test_a_closed_pipe_ends_the_bench_quietly_with_exit_3() -> None:
    """Before: ``fincontroller bench can | head -1`` ended in a BrokenPipeError traceback."""
    p = subprocess.Popen(
        [sys.executable, "-m", "fincontroller.cli", "bench", "can"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert p.stdout is not None and p.stderr is not None
    first = p.stdout.readline()
    p.stdout.close()  # the reader leaves, as head does
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 3, err
    assert first.startswith(b"CAN codec benchmark") and "Traceback" not in err, err


def test_fin_hil_turns_a_broken_pipe_into_a_quiet_exit_3(monkeypatch: pytest.MonkeyPatch) -> None:
    def build() -> argparse.ArgumentParser:
        p = argparse.ArgumentParser()

        def run(_args: argparse.Namespace) -> int:
            raise BrokenPipeError(32, "Broken pipe")

        p.set_defaults(_run=run)
        return p

    monkeypatch.setattr(hil_cli, "build_parser", build)
    monkeypatch.setattr(hil_cli, "output_closed", lambda: 3)  # leave pytest's stdout alone
    assert hil_cli.main([]) == 3
