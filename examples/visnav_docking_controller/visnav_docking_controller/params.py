"""The controller's parameters from a ROS 2 parameter file (``--params-file`` layout).

``load_config(path)`` reads the ``ros__parameters`` of the ``docking_controller`` node
(under any namespace, or ``/**``) into a :class:`DockingConfig`, so that an offline test
runs the controller with exactly the parameters its node is started with.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import yaml

from visnav_docking_controller.state_machine import DockingConfig

__all__ = ["config_from_parameters", "load_config"]

NODE_NAME = "docking_controller"


def config_from_parameters(params: dict[str, Any]) -> DockingConfig:
    """A validated :class:`DockingConfig` of ``name: value`` parameters (others ignored:
    the node's topic names, ``use_sim_time``).

    Raises:
        ValueError: a bad value (its name in the message).
    """
    known = {f.name for f in fields(DockingConfig)}
    kw: dict[str, Any] = {}
    for name, value in params.items():
        if name not in known:
            continue
        if isinstance(value, list | tuple):
            value = tuple(float(x) for x in value)
        elif isinstance(value, int) and not isinstance(value, bool) and name != "max_retries":
            value = float(value)
        kw[name] = value
    config = DockingConfig(**kw)
    config.validate()
    return config


def load_config(path: str | Path, node_name: str = NODE_NAME) -> DockingConfig:
    """The :class:`DockingConfig` of a parameter file's ``node_name`` section.

    Raises:
        ValueError: no such section, or a bad value.
    """
    data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    merged: dict[str, Any] = {}
    found = False
    for key, section in data.items():
        name = str(key).rsplit("/", 1)[-1]
        if name in (node_name, "**") and isinstance(section, dict):
            found = found or name == node_name
            merged.update(section.get("ros__parameters", {}) or {})
    if not found:
        raise ValueError(f"{str(path)!r} has no {node_name!r} section")
    return config_from_parameters(merged)
