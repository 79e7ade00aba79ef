"""Load the controller configuration (YAML + dotted overrides) into a ControllerConfig."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from fincontroller.control.config import ControllerConfig
from fincontroller.settings import apply_overrides, from_mapping, load_yaml, merge_trees

DEFAULT_CONTROLLER_FILE = Path(__file__).with_name("control") / "controller.yaml"


def load_controller_config(
    path: str | Path | None = None, overrides: Iterable[str] = ()
) -> ControllerConfig:
    """The packaged controller.yaml, with ``path`` (a site file) laid over it key by key,
    then the overrides; validated.

    A site file thus holds only what differs from the packaged tuning. (Until 2026-12-19 it
    replaced the packaged file, so a key it left out took the dataclass default, which for
    several keys is the paper's printed form, not the tuned one: e.g. ``model.discretisation``
    euler, whose hydraulic mode is unstable, and ``mpc.eso.input`` setpoint.)
    """
    tree = load_yaml(DEFAULT_CONTROLLER_FILE)
    if path is not None:
        tree = merge_trees(tree, load_yaml(path))
    tree = apply_overrides(tree, overrides)
    return from_mapping(ControllerConfig, tree)
