"""The shipped systemd unit agrees with what the daemon does (exit codes, watchdog, BLAS)."""

from __future__ import annotations

from pathlib import Path

from fincontroller.runtime import service

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "fincontroller.service"


def directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")) and "=" in line:
            key, value = line.split("=", 1)
            out.setdefault(key, []).append(value)
    return out


def test_a_refused_configuration_is_not_restarted_anything_else_is() -> None:
    d = directives()
    assert d["Restart"] == ["always"]
    assert d["RestartPreventExitStatus"] == [str(service.EXIT_CONFIG)]
    assert service.EXIT_CONFIG != service.EXIT_STARTUP


def test_one_blas_thread_and_a_watchdog_the_daemon_feeds() -> None:
    d = directives()
    env = " ".join(d["Environment"]).split()
    assert "OPENBLAS_NUM_THREADS=1" in env and "OMP_NUM_THREADS=1" in env
    assert d["WatchdogSec"] == ["2s"] and d["Type"] == ["notify"]
    # no ExecStartPre= check: its exit 2 would not be matched by RestartPreventExitStatus=
    # (main process only), so a refused configuration would be restarted to the start limit
    assert "ExecStartPre" not in d
    (start,) = d["ExecStart"]
    assert start.endswith("fincontroller run --config /etc/fincontroller/fincontroller.yaml")
