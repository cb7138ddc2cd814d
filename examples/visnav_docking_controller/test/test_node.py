"""The reference controller *node* in the live closed loop, tested the way a user tests
theirs: ``visnav_live_stack`` starts ``sim_node`` (closed loop) and ``estimator_node`` on
the session's localhost domain around the controller's command, calls its
``dock/start`` and waits for ``dock/contact``; everything is stopped afterwards.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

CONFIG = Path(__file__).resolve().parents[1] / "config" / "dock.yaml"

#: The node as ``ros2 run visnav_docking_controller docking_controller`` starts it.
NODE = [sys.executable, "-m", "visnav_docking_controller.controller_node", "--ros-args",
        "-r", "__ns:=/visnav", "--params-file", str(CONFIG), "-p", "use_sim_time:=true"]


def _short_dock(directory: Path) -> Path:
    """The shipped ``dock`` scenario from 12 m instead of 66 m (the whole approach is
    flown live by ``bench/bench_closed_loop.py``), written into ``directory``."""
    from importlib import resources

    import yaml

    data = yaml.safe_load((resources.files("visnav_sim") / "data" / "dock.yaml").read_text())
    data["name"] = "dock_short"
    data["duration"] = 120.0
    data["initial"]["position"] = [-10.0, 4.0, 4.0]
    data["dropouts"] = []
    path = directory / "dock_short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.ros
@pytest.mark.slow
def test_controller_node_docks_in_the_live_loop(visnav_live_stack, tmp_path: Path) -> None:
    # Real time: the estimator and the controller share two cores with the simulator;
    # the acceptance figures over 20 seeds are the offline loop's (bench_closed_loop.py).
    stack = visnav_live_stack(NODE, scenario=str(_short_dock(tmp_path)), seed=1,
                              rate_factor=1.0)
    assert stack.start_answer == (True, "docking started")
    contact = stack.wait_for_contact(timeout_s=300.0)
    assert contact.captured, contact  # inside the dock scenario's capture envelope
    assert contact.time_s < 120.0
    latency = stack.latencies_s()
    assert latency.size > 100  # commands flowed, each after an epoch


@pytest.mark.ros
def test_controller_node_refuses_a_bad_parameter_with_its_reason(tmp_path: Path) -> None:
    import subprocess

    result = subprocess.run(
        [*NODE, "-p", "command_kind:=force"], capture_output=True, text=True, timeout=60,
        check=False,
    )
    assert result.returncode == 2
    assert "command_kind must be 'accel' or 'vel'" in result.stderr
