"""The plant node's fault specs (hil/faults.py): ``name[=value][@start[+duration]]``."""

from __future__ import annotations

import pytest

from fincontroller.settings import ConfigError
from hil.faults import FaultSpec, parse_fault


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        # before: the start time's pattern took the '+', so every spec with a duration (the
        # syntax docs/hil.md gives, e.g. fin_dropout@2+1) failed with "could not convert"
        ("fin_dropout@2+1", FaultSpec("fin_dropout", 0.0, 2.0, 1.0)),
        ("pause@1.5+0.3", FaultSpec("pause", 0.0, 1.5, 0.3)),
        ("relief=9e0@1e-1+2.5e0", FaultSpec("relief", 9.0, 0.1, 2.5)),
        ("fin_noise=0.1@.5", FaultSpec("fin_noise", 0.1, 0.5, None)),
        ("pressure_offset=-1.5", FaultSpec("pressure_offset", -1.5, 0.0, None)),
        ("fin_dropout@2", FaultSpec("fin_dropout", 0.0, 2.0, None)),
        ("fin_dropout", FaultSpec("fin_dropout", 0.0, 0.0, None)),
    ],
)
def test_fault_specs_parse(text: str, spec: FaultSpec) -> None:
    assert parse_fault(text) == spec


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("fin_dropout@2+", "expected name[=value][@start_s[+duration_s]]"),
        ("fin_dropout@-1", "expected name[=value][@start_s[+duration_s]]"),
        ("no_such_fault@1", "unknown fault 'no_such_fault'"),
        ("relief@1", "relief needs a value"),
        # values outside what the fault can mean: before, fin_delay=-5 was accepted and
        # crashed the running node (IndexError) once the fault became active
        ("fin_delay=-5", "fin_delay value -5 is outside [0, 10000]"),
        ("fin_noise=-0.1", "fin_noise value -0.1 is outside [0, 45]"),
        ("oil_level=120@1", "oil_level value 120 is outside [0, 100]"),
        ("pause=3", "pause takes no value"),
        ("fin_dropout=1@2", "fin_dropout takes no value"),
    ],
)
def test_bad_fault_specs_are_clear_errors(text: str, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fault(text)
    assert needle in str(err.value)


def test_a_config_files_fault_with_a_bad_value_is_refused(tmp_path) -> None:
    from hil.node import load_node_config

    p = tmp_path / "node.yaml"
    p.write_text("faults:\n  - {name: swash_delay, value: -3}\n")
    with pytest.raises(ConfigError, match=r"faults\[0\]: swash_delay value -3 is outside"):
        load_node_config(p)


def test_a_trace_path_in_a_missing_folder_is_refused_before_the_run(tmp_path) -> None:
    """Before: found at exit, after the whole run, as a FileNotFoundError (bus left open)."""
    from hil.node import load_node_config

    with pytest.raises(ConfigError, match=r"node\.trace: no such folder"):
        load_node_config(None, [f"node.trace={tmp_path / 'missing' / 'p.npz'}"])
    assert load_node_config(None, [f"node.trace={tmp_path / 'p.npz'}"]).node.trace
