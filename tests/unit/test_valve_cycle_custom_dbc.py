"""The check that a base tick is no longer than ValveCommand's DBC cycle applies to a DBC
given in ``can.dbc`` too, with that file's cycle: a custom DBC with a 2 ms ValveCommand takes
``loop.rate_hz: 500`` and refuses 250 Hz; the packaged DBC (1 ms) refuses 500 Hz."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import fincontroller.can as can_pkg
from fincontroller.service_config import can_codec, load_service_config
from fincontroller.settings import ConfigError

MINIMAL = "can: {interface: virtual, channel: t}\nservice: {socket: /tmp/fc-test.sock}\n"


def _config(tmp_path: Path, rate: int, fin: int, dbc: Path | None):
    p = tmp_path / "svc.yaml"
    p.write_text(MINIMAL)
    extra = [f"can.dbc={dbc}"] if dbc is not None else []
    return load_service_config(p, [f"loop.rate_hz={rate}", f"loop.fin_rate_hz={fin}", *extra])


def test_a_custom_dbcs_valve_cycle_is_checked_against_the_base_tick(tmp_path: Path) -> None:
    text = (Path(can_pkg.__file__).parent / "fin_ehss.dbc").read_text()
    text, n = re.subn(r'BA_ "GenMsgCycleTime" BO_ 32 1;', 'BA_ "GenMsgCycleTime" BO_ 32 2;', text)
    assert n == 1  # ValveCommand (ID 32): 2 ms in this copy
    dbc = tmp_path / "custom.dbc"
    dbc.write_text(text)
    can_codec(_config(tmp_path, 500, 100, dbc))  # 2 ms ticks against a 2 ms cycle: taken
    with pytest.raises(ConfigError, match=r"loop.rate_hz: .* longer than its DBC cycle \(2 ms"):
        can_codec(_config(tmp_path, 250, 50, dbc))
    with pytest.raises(ConfigError, match=r"longer than its DBC cycle \(1 ms"):
        can_codec(_config(tmp_path, 500, 100, None))
