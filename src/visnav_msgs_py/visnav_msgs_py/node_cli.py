"""Command-line conventions shared by the VisNav node executables.

A node executable is started as ``ros2 run PKG NAME [--help] [--ros-args ...]``. Arguments
after ``--ros-args`` belong to rclpy; ``--help`` (or ``-h``) before them prints the node's
usage with every parameter, its default and meaning, and exits 0 without starting ROS.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple


class ParamDoc(NamedTuple):
    """One documented node parameter."""

    default: object
    description: str


def own_arguments(argv: Sequence[str]) -> list[str]:
    """Return the arguments before ``--ros-args`` (the program name excluded)."""
    args = list(argv[1:])
    if "--ros-args" in args:
        args = args[: args.index("--ros-args")]
    return args


def wants_help(argv: Sequence[str]) -> bool:
    """True when ``--help`` or ``-h`` appears before ``--ros-args``."""
    return any(a in ("--help", "-h") for a in own_arguments(argv))


def usage_text(prog: str, description: str, parameters: Mapping[str, ParamDoc]) -> str:
    """Format a node's usage: synopsis, description and its parameters with defaults."""
    lines = [
        f"usage: {prog} [--help] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] ...]",
        "",
        description,
        "",
        "parameters (ROS 2, set with -p NAME:=VALUE or --params-file FILE):",
    ]
    width = max((len(name) for name in parameters), default=0)
    for name, doc in parameters.items():
        lines.append(f"  {name.ljust(width)}  {doc.description} (default: {doc.default!r})")
    return "\n".join(lines)
