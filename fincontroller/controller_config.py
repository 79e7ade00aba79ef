"""Load the controller configuration (YAML + dotted overrides) into a ControllerConfig."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from fincontroller.control.config import ControllerConfig
from fincontroller.settings import apply_overrides, from_mapping, load_yaml

DEFAULT_CONTROLLER_FILE = Path(__file__).with_name("control") / "controller.yaml"


def load_controller_config(
    path: str | Path | None = None, overrides: Iterable[str] = ()
) -> ControllerConfig:
    """Read ``path`` (default: the packaged controller.yaml), apply overrides, validate."""
    tree = load_yaml(path or DEFAULT_CONTROLLER_FILE)
    tree = apply_overrides(tree, overrides)
    return from_mapping(ControllerConfig, tree)
