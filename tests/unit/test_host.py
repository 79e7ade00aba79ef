"""Host steal time from /proc/stat (fincontroller/bench/host.py)."""

from __future__ import annotations

from pathlib import Path

from fincontroller.bench.host import CpuTicks, read_cpu_ticks, steal_fraction


def _stat(tmp_path: Path, first_line: str) -> str:
    path = tmp_path / "stat"
    path.write_text(first_line + "\ncpu0 1 2 3 4 5 6 7 8 9 10\nintr 12345\n")
    return str(path)


def test_the_cpu_line_sums_to_steal_and_leaves_guest_time_out(tmp_path: Path) -> None:
    # user nice system idle iowait irq softirq steal guest guest_nice
    ticks = read_cpu_ticks(_stat(tmp_path, "cpu  100 5 50 800 10 1 4 30 70 2"))
    assert ticks == CpuTicks(total=1000, steal=30)


def test_an_unreadable_or_foreign_stat_gives_none(tmp_path: Path) -> None:
    assert read_cpu_ticks(str(tmp_path / "missing")) is None
    assert read_cpu_ticks(_stat(tmp_path, "intr 1 2 3 4 5 6 7 8")) is None
    assert read_cpu_ticks(_stat(tmp_path, "cpu  100 5 50 800")) is None  # no steal field
    assert read_cpu_ticks(_stat(tmp_path, "cpu  a b c d e f g h")) is None


def test_steal_fraction_is_the_share_of_all_cpu_time_between_readings() -> None:
    before, after = CpuTicks(total=1000, steal=30), CpuTicks(total=1400, steal=130)
    assert steal_fraction(before, after) == 0.25
    assert steal_fraction(None, after) is None
    assert steal_fraction(before, None) is None
    assert steal_fraction(after, after) is None  # no time passed


def test_this_machine_reports_ticks_that_grow() -> None:
    before = read_cpu_ticks()
    if before is None:  # not Linux, or /proc not mounted: nothing to check
        return
    sum(i * i for i in range(200_000))  # let some CPU time pass
    after = read_cpu_ticks()
    assert after is not None and after.total > before.total and after.steal >= before.steal
