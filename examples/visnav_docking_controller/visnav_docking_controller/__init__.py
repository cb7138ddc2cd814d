"""Reference docking controller on VisNav estimates (an example package to copy).

:mod:`visnav_docking_controller.state_machine` is the controller itself, plain numpy;
:mod:`visnav_docking_controller.controller_node` is its thin rclpy node.
"""

from __future__ import annotations

__version__ = "0.1.0"
