"""A bus recorded in python-can's .asc format decodes with the project's DBC via cantools."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import pytest

from fincontroller.can.bus import BusConfig, ManagedBus
from fincontroller.can.codec import Codec
from hil.canhub import SerialCanHub

pytestmark = pytest.mark.hil


def _send_frames(codec: Codec, channel: str) -> tuple[list[float], int]:
    """50 fin-angle and valve frames; send() can report a tty timeout for a frame that still
    left (measured), so only the frames it confirmed are required in the log."""
    bus = ManagedBus(BusConfig(interface="serial", channel=channel))
    try:
        time.sleep(1.0)  # the logger's interpreter starts, the hub sees its port
        fin = codec.encoder("FinAngleSensor")
        valve = codec.encoder("ValveCommand")
        angles, valves = [], 0
        for k in range(50):
            if bus.send(fin.pack(0.5 * k)):
                angles.append(0.5 * k)
            valves += bus.send(valve.pack(1.0, -2.5))
            time.sleep(0.004)
        return angles, valves
    finally:
        bus.close()


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_recorded_log_decodes_with_the_dbc(tmp_path, suffix):
    codec = Codec()
    out = tmp_path / f"bus{suffix}"
    with SerialCanHub(2, tmp_path / "bus") as hub:
        logger = subprocess.Popen(
            [sys.executable, "-m", "hil.canlog", str(out), "--set", "can.interface=serial",
             "--set", f"can.channel={hub.links[1]}"],
            stderr=subprocess.PIPE,
        )  # fmt: skip
        try:
            confirmed_angles, confirmed_valves = _send_frames(codec, hub.links[0])
            time.sleep(0.5)
            logger.send_signal(signal.SIGINT)
            assert logger.wait(10) == 0, logger.stderr.read().decode()
        finally:
            if logger.poll() is None:
                logger.kill()
                logger.wait()
    reader = can.ASCReader(out) if suffix == ".asc" else can.BLFReader(out)
    angles, currents = [], []
    for msg in reader:
        decoded = codec.db.decode_message(msg.arbitration_id, msg.data)  # cantools + the DBC
        name = codec.db.get_message_by_frame_id(msg.arbitration_id).name
        if name == "FinAngleSensor":
            angles.append(decoded["FinAngle"])
        elif name == "ValveCommand":
            currents.append(decoded["ValveCurrent"])
    assert len(confirmed_angles) >= 45 and confirmed_valves >= 45  # the bus worked
    logged = {round(a, 3) for a in angles}
    assert {round(a, 3) for a in confirmed_angles} <= logged
    assert logged <= {round(0.5 * k, 3) for k in range(50)}
    assert angles == sorted(angles)  # in order
    assert len(currents) >= confirmed_valves
    assert currents == pytest.approx([-2.5] * len(currents), abs=0.001)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["x.zzz"], "unknown log format '.zzz'"),
        (["/nonexistent/dir/x.asc"], "no such folder"),
        (["x.asc", "--set", "can.interface=bogus"], "can.interface: expected one of"),
        (["x.asc", "--set", "foo"], "override 'foo': expected KEY=VALUE"),
    ],
)
def test_bad_logger_arguments_are_exit_2_before_the_bus_is_opened(argv, needle, tmp_path, capsys):
    """Before: ValueError / FileNotFoundError / ConfigError tracebacks (exit 1), the bad
    suffix found only at the first frame, and the bus left open."""
    from hil.canlog import main

    argv = [str(tmp_path / a) if a.startswith("x.") else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
