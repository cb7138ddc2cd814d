"""Every node executable lives in SPEC §2's ``/visnav`` unless ``__ns`` says otherwise.

The four node processes are started as a user starts them (``python -m MODULE --ros-args
...``, what ``ros2 run PKG NAME`` runs), first with no namespace and then with ``-r
__ns:=/other``; a probe node in this process reads the ROS graph over localhost DDS and
checks each node's namespace and the full names of the topics it publishes or takes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

pytestmark = pytest.mark.ros

TIMEOUT = 90.0

#: node name -> (module, extra ROS arguments, a relative topic it publishes or takes,
#: "pub" or "sub").
NODES: dict[str, tuple[str, tuple[str, ...], str, str]] = {
    # held before its first epoch (no one subscribes 99 times): only the graph is looked at
    "sim_node": ("visnav_sim.sim_node", ("-p", "wait_for_subscribers:=99"), "los", "pub"),
    "estimator_node": ("visnav_estimator.estimator_node", (), "pose", "pub"),
    "driver_node": ("visnav_driver.driver_node", ("-p", "reconnect_max_delay:=0.5"), "", ""),
    "recorder_node": ("visnav_msgs_py.recorder_node", (), "", ""),
}


@pytest.fixture
def probe() -> Iterator[Node]:
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f"namespace_probe_{os.getpid()}", context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _start(tmp: Path, tag: str, ns: str | None) -> dict[str, subprocess.Popen[bytes]]:
    procs = {}
    for name, (module, extra, _topic, _kind) in NODES.items():
        args = [sys.executable, "-m", module, "--ros-args", *extra]
        if name == "driver_node":  # a device that is not there: the node retries configure
            args += ["-p", f"port:={tmp / f'no_device_{tag}'}"]
        if name == "recorder_node":
            args += ["-p", "topics:=[/visnav/pose]", "-p", f"output:={tmp / f'bag_{tag}'}"]
        if ns is not None:
            args += ["-r", f"__ns:={ns}"]
        procs[name] = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return procs


def _stop(procs: dict[str, subprocess.Popen[bytes]]) -> dict[str, int]:
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    codes = {}
    for name, proc in procs.items():
        try:
            codes[name] = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            codes[name] = proc.wait()
    return codes


def _wait_graph(probe: Node, ns: str, procs: dict[str, subprocess.Popen[bytes]]) -> None:
    """Until every node is in the graph under ``ns`` with its topic under ``ns``."""
    deadline = time.monotonic() + TIMEOUT
    missing: list[str] = list(NODES)
    while time.monotonic() < deadline:
        for name, proc in procs.items():
            if proc.poll() is not None:
                err = proc.stderr.read().decode() if proc.stderr else ""
                raise AssertionError(f"{name} exited {proc.returncode}: {err[-2000:]}")
        present = set(probe.get_node_names_and_namespaces())
        missing = []
        for name, (_m, _e, topic, kind) in NODES.items():
            if (name, ns) not in present:
                missing.append(f"{name} in {ns}")
                continue
            if not topic:
                continue
            get = (probe.get_publisher_names_and_types_by_node if kind == "pub"
                   else probe.get_subscriber_names_and_types_by_node)
            names = {t for t, _types in get(name, ns)}
            if f"{ns}/{topic}" not in names:
                missing.append(f"{ns}/{topic} of {name} (has {sorted(names)})")
        if not missing:
            return
        time.sleep(0.2)
    raise AssertionError(f"not in the ROS graph after {TIMEOUT:.0f} s: {missing}")


@pytest.mark.parametrize("ns", [None, "/other_ns"], ids=["default", "remapped"])
def test_nodes_default_to_visnav_and_ns_remap_wins(
    probe: Node, tmp_path: Path, ns: str | None
) -> None:
    procs = _start(tmp_path, "default" if ns is None else "remapped", ns)
    try:
        _wait_graph(probe, "/visnav" if ns is None else ns, procs)
    finally:
        codes = _stop(procs)
    assert codes == dict.fromkeys(NODES, 0)
