"""The shipped sample bag is readable and what visnav-sim writes for its scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from visnav_msgs_py.bag import BagReader
from visnav_msgs_py.los import los_from_cdr

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample_approach_2s"


def test_sample_bag_holds_the_first_two_seconds_of_the_approach() -> None:
    with BagReader(SAMPLE) as reader:
        assert reader.topics == {
            "/visnav/los": "sensor_msgs/msg/PointCloud2",
            "/visnav/imu": "sensor_msgs/msg/Imu",
            "/visnav/truth/odom": "nav_msgs/msg/Odometry",
        }
        los = [los_from_cdr(m.data) for m in reader.messages(["/visnav/los"])]
    assert len(los) == 201
    stamps = [s.stamp for s in los]
    assert all(isinstance(t, int) for t in stamps)
    assert np.diff(stamps).tolist() == [10_000_000] * 200  # 100 Hz, exact integer ns
    assert all(s.beacon_ids.tolist() == list(range(1, 9)) for s in los)
    norms = np.linalg.norm(np.concatenate([s.vectors for s in los]), axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-12)
