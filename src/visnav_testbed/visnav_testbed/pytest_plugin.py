"""pytest fixtures for testing docking controllers against the VisNav sensor and estimator.

Installed with visnav_testbed as a ``pytest11`` plugin, so every test session in an
environment that has the package gets the fixtures without a ``conftest.py``:

``visnav_dock_run``
    a factory: ``visnav_dock_run(controller, **settings) -> DockRunResult`` runs a
    controller *callable* in the offline closed loop
    (:func:`visnav_testbed.loop.run_closed_loop`; ``settings`` are the fields of
    :class:`visnav_testbed.loop.LoopConfig`, e.g. ``seed``, ``mode``, ``faults``,
    ``truth_navigation``). ``bag=True`` writes the run's bag into the test's temporary
    directory (its path is ``result.bag``).

``visnav_live_stack``
    a factory: ``visnav_live_stack(controller_cmd, **settings) -> LiveStack`` starts
    ``sim_node`` (closed loop) and ``estimator_node`` as processes on the session's
    localhost-only ROS domain, then the user's controller command (any executable, e.g.
    ``["ros2", "run", "my_pkg", "my_controller"]``), and returns a handle that waits for
    the contact (:meth:`visnav_testbed.live.LiveStack.wait_for_contact`). Every process
    is stopped after the test, passed or failed.

A short test of a user's controller::

    from visnav_testbed.loop import Fault

    def test_my_controller_docks(visnav_dock_run):
        result = visnav_dock_run(MyController(), seed=3,
                                 faults=[Fault("blackout", at_distance_m=4.0, duration_s=3.0)])
        assert result.docked
        assert result.contact.closing_speed_m_s <= 0.03

    def test_my_controller_node_docks(visnav_live_stack):
        stack = visnav_live_stack(["my_controller"], start_service="/visnav/dock/start")
        contact = stack.wait_for_contact(timeout_s=300.0)
        assert contact.captured
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

__all__ = ["visnav_dock_run", "visnav_live_stack"]


@pytest.fixture
def visnav_dock_run(tmp_path: Path) -> Callable[..., Any]:
    """Factory running a controller callable in the offline closed loop (module docstring)."""
    from visnav_testbed.loop import LoopConfig, run_closed_loop

    count = [0]

    def run(controller: Callable[..., Any], *, bag: bool | str | Path = False,
            **settings: Any) -> Any:
        if "faults" in settings:
            settings["faults"] = tuple(settings["faults"])
        if bag is True:
            count[0] += 1
            settings["bag"] = tmp_path / f"dock_run_{count[0]}"
        elif bag:
            settings["bag"] = Path(bag)
        return run_closed_loop(controller, LoopConfig(**settings))

    return run


@pytest.fixture
def visnav_live_stack(tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Factory starting sim_node, estimator_node and a controller process (module
    docstring); everything it started is stopped at the end of the test."""
    from visnav_testbed.live import LiveStack

    stacks: list[LiveStack] = []

    def start(controller_cmd: Sequence[str] | None = None, **settings: Any) -> LiveStack:
        stack = LiveStack(tmp_path / f"live_{len(stacks) + 1}", **settings)
        stacks.append(stack)
        stack.start(controller_cmd)
        return stack

    try:
        yield start
    finally:
        for stack in reversed(stacks):
            stack.stop()
