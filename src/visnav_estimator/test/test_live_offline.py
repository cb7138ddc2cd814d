"""Live equals offline: estimator_node on a replayed bag records what visnav-estimate writes.

A 6 s simulated approach is estimated twice in ``ekf_imu`` mode (the mode whose result
depends on the order of ``los`` against ``imu``): offline by
:func:`visnav_estimator.estimate_cli.main`, and live by an ``estimator_node`` process with
``record_path`` set, fed by ``visnav-replay --rate 0`` over localhost DDS (and at
``--rate 1``, a regular 100 Hz stream, under ``spin:=predict``: the rehearsals it runs
before each epoch change nothing). Every output message of every epoch must agree to
1e-9 (each numeric field), with the same log time and frame ids.
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from visnav_msgs_py.bag import BagMessage, BagReader
from visnav_msgs_py.cdr import deserialize

from visnav_estimator import estimate_cli
from visnav_sim import cli as sim_cli

PARAMS = Path(__file__).resolve().parents[1] / "config" / "visnav.yaml"
DURATION = 6.0
COMPARED = (
    "/visnav/pose", "/visnav/twist", "/visnav/odom", "/visnav/pose_cov", "/visnav/glsdc/pose",
)
TOLERANCE = 1e-9


def _flatten(msg: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Every leaf field of a typestore message as ``(dotted name, value)``."""
    if dataclasses.is_dataclass(msg):
        for f in dataclasses.fields(msg):
            if f.name == "__msgtype__":
                continue
            yield from _flatten(getattr(msg, f.name), f"{prefix}.{f.name}" if prefix else f.name)
    elif isinstance(msg, list | tuple):
        for i, item in enumerate(msg):
            yield from _flatten(item, f"{prefix}[{i}]")
    else:
        yield prefix, msg


def _max_difference(a: BagMessage, b: BagMessage) -> float:
    """Largest absolute difference of the numeric fields; asserts the rest is equal."""
    fa = dict(_flatten(deserialize(a.data, a.msgtype)))
    fb = dict(_flatten(deserialize(b.data, b.msgtype)))
    assert fa.keys() == fb.keys()
    worst = 0.0
    for name, va in fa.items():
        vb = fb[name]
        if isinstance(va, np.ndarray | float):
            diff = np.abs(np.asarray(va, dtype=np.float64) - np.asarray(vb, dtype=np.float64))
            worst = max(worst, float(np.max(diff, initial=0.0)))
        else:
            assert va == vb, f"{a.topic} field {name}: {va!r} != {vb!r}"
    return worst


def _read(bag: Path) -> dict[str, list[BagMessage]]:
    with BagReader(bag) as reader:
        out: dict[str, list[BagMessage]] = {t: [] for t in COMPARED}
        for msg in reader.messages(list(COMPARED)):
            out[msg.topic].append(msg)
    return out


def _wait_published(ctx: Context, node: Node, want_poses: int, proc: subprocess.Popen[bytes],
                    timeout: float) -> dict[str, str]:
    """Spin until the node's /diagnostics report ``want_poses`` poses; return its values."""
    latest: dict[str, str] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "/visnav/estimator_node":
                latest.clear()
                latest.update({kv.key: kv.value for kv in status.values})

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        executor.spin_once(timeout_sec=0.1)
        if int(latest.get("poses_published", "0")) >= want_poses:
            break
    executor.remove_node(node)
    executor.shutdown()
    return latest


@pytest.mark.ros
@pytest.mark.timeout(60)
@pytest.mark.parametrize(("spin", "rate"), [
    ("predict", "0"), ("predict", "1"), ("wait", "0"), ("busy", "0"),
])
def test_node_on_replayed_bag_matches_visnav_estimate(tmp_path: Path, spin: str,
                                                      rate: str) -> None:
    bag = tmp_path / "approach"
    assert sim_cli.main([
        "--scenario", "approach", "--seed", "1", "--duration", str(DURATION), "--out", str(bag),
    ]) == 0
    offline_bag = tmp_path / "offline"
    assert estimate_cli.main([
        "--bag", str(bag), "--out", str(offline_bag), "--params", str(PARAMS),
        "--mode", "ekf_imu", "--quiet",
    ]) == 0
    offline = _read(offline_bag)
    n_poses = len(offline["/visnav/pose"])
    assert n_poses == round(DURATION * 100) + 1  # every epoch of the approach gives a pose

    live_bag = tmp_path / "live"
    env = dict(os.environ)
    node_cmd = [
        sys.executable, "-m", "visnav_estimator.estimator_node", "--ros-args",
        "-r", "__ns:=/visnav", "--params-file", str(PARAMS),
        "-p", "mode:=ekf_imu", "-p", f"record_path:={live_bag}",
        # At --rate 0 on a loaded machine a stream can pause longer than the 50 ms a robot
        # waits for the other one; the identity needs every epoch in bag order.
        "-p", "sync_wait:=3.0",
        "-p", f"spin:={spin}",  # a polling node gives the same answers
    ]
    node_proc = subprocess.Popen(node_cmd, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT)
    replay_proc: subprocess.Popen[bytes] | None = None
    ctx = Context()
    rclpy.init(context=ctx)
    watcher = rclpy.create_node("live_offline_watcher", context=ctx)
    try:
        replay_proc = subprocess.Popen(
            [sys.executable, "-m", "visnav_msgs_py.replay", "--bag", str(bag), "--rate", rate,
             "--topics", "/visnav/los", "/visnav/imu", "--no-clock", "--ack-timeout", "30",
             "--wait-subscribers", "20"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )
        values = _wait_published(ctx, watcher, n_poses, node_proc, timeout=40.0)
        if int(values.get("poses_published", "-1")) != n_poses:
            node_proc.send_signal(signal.SIGINT)
            out, _ = node_proc.communicate(timeout=20)
            raise AssertionError(f"{values!r}\n{out.decode()}")
        assert values["rejected_total"] == "0", values
        assert values["los_received"] == str(n_poses)
        assert values["imu_received"] == str(n_poses)
        replay_out, _ = replay_proc.communicate(timeout=20)
        assert replay_proc.returncode == 0, replay_out.decode()
    finally:
        watcher.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if replay_proc is not None and replay_proc.poll() is None:
            replay_proc.kill()
            replay_proc.wait()
        if node_proc.poll() is None:
            node_proc.send_signal(signal.SIGINT)
        node_out, _ = node_proc.communicate(timeout=20)
    assert node_proc.returncode == 0, node_out.decode()
    if rate == "1":  # the node rehearsed before epochs of the regular stream (how many
        # depends on how regular the replay's pacing is on a loaded machine)
        found = re.search(r"rehearsals: (\d+)", node_out.decode())
        assert found is not None, node_out.decode()
        assert int(found.group(1)) >= 0.1 * n_poses, node_out.decode()

    live = _read(live_bag)
    worst = 0.0
    identical = 0
    for topic in COMPARED:
        assert len(live[topic]) == len(offline[topic]), topic
        for a, b in zip(live[topic], offline[topic], strict=True):
            assert a.t_ns == b.t_ns, topic
            worst = max(worst, _max_difference(a, b))
            identical += a.data == b.data
    assert worst <= TOLERANCE
    # Same estimator, same inputs, same order: the bytes themselves agree.
    assert identical == sum(len(v) for v in offline.values())
