"""Session-wide test settings: DDS stays on loopback, one ROS domain per test session."""

from __future__ import annotations

import os
import random

# Set before any test imports rclpy, so every participant in this session (and every
# child process it starts, which inherits os.environ) discovers only on localhost.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
if "VISNAV_TEST_DOMAIN_ID" in os.environ:
    os.environ["ROS_DOMAIN_ID"] = os.environ["VISNAV_TEST_DOMAIN_ID"]
else:
    # 1..101 are valid for any participant count on Linux; pick one per session.
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def pytest_sessionstart(session: object) -> None:
    """Compile (or load) the estimator's kernels once, before any test starts a node.

    Node tests start ``estimator_node`` processes; on a cold kernel cache each would
    otherwise compile the kernels itself, at the same time, for tens of seconds.
    """
    from visnav_estimator.estimator import warm_up

    warm_up()
