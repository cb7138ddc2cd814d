"""The node's restamped beacon markers and its optional stage timing (no DDS needed)."""

from __future__ import annotations

import gc
import time

import pytest
from visnav_estimator.estimator_node import RestampedMessage
from visnav_estimator.node_profile import PROFILE_ENV, StageProfile, from_environment
from visnav_msgs_py.cdr import deserialize, serialize

from visnav_estimator.config import EstimatorConfig
from visnav_msgs_py import builders

MARKERS = "visualization_msgs/msg/MarkerArray"


def _markers(stamp: int) -> bytes:
    c = EstimatorConfig()
    return serialize(builders.beacon_markers(stamp, c.target_frame, c.beacon_ids, c.beacons),
                     MARKERS)


@pytest.mark.parametrize("stamp", [0, 1, 999_999_999, 1_000_000_000, 1_800_000_000_123_456_789,
                                   2**31 * 10**9 - 1])
def test_restamped_markers_equal_a_fresh_serialization(stamp: int) -> None:
    restamped = RestampedMessage(_markers)
    assert restamped.at(stamp) == _markers(stamp)
    header = deserialize(restamped.at(stamp), MARKERS).markers[-1].header.stamp
    assert header.sec * 10**9 + header.nanosec == stamp


def test_restamped_message_serializes_anew_when_the_stamp_is_not_found() -> None:
    calls: list[int] = []

    def odd(stamp: int) -> bytes:  # the stamp shows only as a decimal text
        calls.append(stamp)
        return str(stamp).encode()

    restamped = RestampedMessage(odd)
    assert restamped.at(123) == b"123"
    assert calls[-1] == 123


def test_stage_profile_times_calls_and_gc_and_writes_a_summary(tmp_path, monkeypatch) -> None:
    path = tmp_path / "profile.txt"
    monkeypatch.setenv(PROFILE_ENV, str(path))
    profile = from_environment()
    assert isinstance(profile, StageProfile)
    def callback(x: int) -> int:
        time.sleep(0.002)
        profile.mark_pose()
        return x * 2

    timed = profile.wrap("los", callback)
    assert [timed(i) for i in range(3)] == [0, 2, 4]
    gc.collect()
    profile.write("test")
    text = path.read_text()
    los = next(line.split() for line in text.splitlines() if line.split()[:1] == ["los"])
    assert los[1] == "3" and float(los[2]) >= 2000.0  # 3 calls, each >= 2 ms (µs)
    assert any(line.split()[:1] == ["gc2"] for line in text.splitlines())
    assert "los callbacks 3" in text
    assert "poses published in callbacks {'los': 3}" in text
    pose = next(line.split() for line in text.splitlines() if line.split()[:1] == ["los_to_pose"])
    assert pose[1] == "3" and float(pose[2]) >= 2000.0
    assert profile._on_gc not in gc.callbacks


def test_profile_is_off_without_the_variable(monkeypatch) -> None:
    monkeypatch.delenv(PROFILE_ENV, raising=False)
    assert from_environment() is None
