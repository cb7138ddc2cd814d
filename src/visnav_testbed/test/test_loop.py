"""The offline closed loop's pieces: what a controller receives, the contact message, the
settings, and a short run against a scripted controller (the reference controller's
dockings are tested in examples/visnav_docking_controller)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from visnav_msgs_py.attitude import mrp_to_dcm
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_testbed.loop import (
    EPOCH_STATUS_PERIOD_NS,
    ControllerInput,
    Fault,
    LoopConfig,
    LoopError,
    contact_status,
    dock_geometry,
    run_closed_loop,
)
from visnav_testbed.navmsg import NavMessageError, odometry_from_cdr, truth_nav_state

from visnav_msgs_py import builders


def test_odometry_decoder_matches_the_typestore() -> None:
    rng = np.random.default_rng(7)
    sigma = np.array([0.1, -0.2, 0.05])
    P = rng.standard_normal((12, 12))
    P = P @ P.T + np.eye(12)
    t_ns = 1_800_000_000_123_456_789
    msg = builders.odometry(t_ns, "visnav_target", "visnav_sensor", [1.0, 2.0, 3.0], sigma,
                            [0.1, 0.2, 0.3], [0.01, 0.02, 0.03], P)
    data = serialize(msg, "nav_msgs/msg/Odometry")
    nav = odometry_from_cdr(data)
    ref = deserialize(data, "nav_msgs/msg/Odometry")
    assert nav.stamp_ns == t_ns
    q = ref.pose.pose.orientation
    np.testing.assert_array_equal(nav.orientation, [q.x, q.y, q.z, q.w])
    np.testing.assert_array_equal(nav.position, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(nav.velocity, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(nav.angular_velocity, [0.01, 0.02, 0.03])
    np.testing.assert_array_equal(nav.pose_covariance.ravel(), ref.pose.covariance)
    np.testing.assert_array_equal(nav.twist_covariance.ravel(), ref.twist.covariance)
    with pytest.raises(NavMessageError, match="end early"):
        odometry_from_cdr(data[:100])
    with pytest.raises(NavMessageError, match="not little-endian CDR"):
        odometry_from_cdr(b"\x00\x00\x00\x00" + data[4:])


def test_truth_navigation_is_the_truth_in_the_odometry_conventions() -> None:
    sigma = np.array([0.2, 0.1, -0.3])
    v_target = np.array([1.0, -2.0, 0.5])
    nav = truth_nav_state(5, np.zeros(3), sigma, v_target, np.array([0.0, 0.0, 0.1]))
    A = mrp_to_dcm(sigma)
    np.testing.assert_allclose(nav.velocity, A @ v_target, atol=1e-15)  # sensor frame
    x, y, z, w = nav.orientation
    R = np.array([  # body -> target: A^T
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    np.testing.assert_allclose(R, A.T, atol=1e-14)
    assert np.all(np.diag(nav.pose_covariance) > 0)


def test_contact_message_carries_the_spec_keys() -> None:
    from visnav_sim.closed_loop import ContactResult

    c = ContactResult(True, 0.021, 0.002, 0.03, 91.5, 91_500_000_000)
    status = contact_status(c)
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == 0 and values["captured"] == "True"  # as sim_node writes it
    assert float(values["closing_speed_m_s"]) == 0.021
    assert set(values) == {"captured", "closing_speed_m_s", "lateral_miss_m",
                           "misalignment_deg", "time_s"}
    assert contact_status(c._replace(captured=False)).level == 2
    data = serialize(status, "diagnostic_msgs/msg/DiagnosticStatus")
    assert deserialize(data, "diagnostic_msgs/msg/DiagnosticStatus").name == (
        "sim_node: dock contact")


def test_status_period_is_the_estimator_nodes() -> None:
    from visnav_estimator import estimator_node

    assert estimator_node.EPOCH_STATUS_PERIOD_NS == EPOCH_STATUS_PERIOD_NS


def test_dock_geometry_in_the_sensor_frame() -> None:
    g = dock_geometry("dock")
    np.testing.assert_array_equal(g.port_axis, [-1.0, 0.0, 0.0])
    np.testing.assert_array_equal(g.probe_offset, [2.0, 0.0, 0.0])
    assert g.envelope.closing_speed > 0


class Scripted:
    """A controller that pushes +x in the body frame and records what it was given."""

    def __init__(self) -> None:
        self.inputs: list[ControllerInput] = []

    def __call__(self, inputs: ControllerInput) -> object:
        from visnav_sim.closed_loop import Command

        self.inputs.append(inputs)
        return Command("accel", "visnav_sensor", np.array([0.1, 0.0, 0.0]), np.zeros(3))


def test_the_controller_gets_odometry_and_health_with_the_loop_latency() -> None:
    ctrl = Scripted()
    result = run_closed_loop(ctrl, LoopConfig(max_time_s=2.0, latency_s=0.003,
                                              control_every=5))
    assert not result.docked and result.contact is None
    assert math.isclose(result.time_s, 2.0)
    assert len(ctrl.inputs) == 40  # every 5th of 200 epochs
    first, last = ctrl.inputs[0], ctrl.inputs[-1]
    # called after epoch 4 (stamp 40 ms), whose set was complete at 50 ms; + 3 ms latency
    assert first.t_ns == 53_000_000
    assert first.odom is not None and first.odom.stamp_ns >= 40_000_000
    assert first.health is not None and first.health.health in ("initializing", "ok")
    assert last.odom.stamp_ns > first.odom.stamp_ns
    # The filter converges: its velocity variance falls from the prior (initial_covariance,
    # 10 m^2/s^2) to about 0.35 m^2/s^2 in 2 s at 66 m.
    assert first.odom.twist_covariance[0, 0] > 5.0
    assert last.odom.twist_covariance[0, 0] < 0.1 * first.odom.twist_covariance[0, 0]
    assert result.commands.sent == 40 and result.commands.kind == "accel"
    assert result.health_timeline[0].health == "initializing"


def test_truth_navigation_feeds_the_truth() -> None:
    ctrl = Scripted()
    result = run_closed_loop(ctrl, LoopConfig(max_time_s=1.0, truth_navigation=True))
    assert result.truth_navigation
    assert all(i.health.health == "ok" for i in ctrl.inputs)
    assert ctrl.inputs[-1].odom.pose_covariance[0, 0] == pytest.approx(1e-12)


def test_blackout_empties_the_sets_and_the_estimator_coasts() -> None:
    result = run_closed_loop(Scripted(), LoopConfig(
        max_time_s=2.0, faults=(Fault("blackout", at_time_s=1.0, duration_s=0.5),)))
    assert [(f.kind, f.start_s, f.end_s) for f in result.faults] == [("blackout", 1.0, 1.5)]
    healths = [(h.t_s, h.health) for h in result.health_timeline]
    assert (1.0, "coasting") in healths
    assert any(t == pytest.approx(1.5) and h != "coasting" for t, h in healths)


@pytest.mark.parametrize(("settings", "match"), [
    ({"latency_s": -0.1}, "latency_s must be finite and >= 0"),
    ({"max_time_s": 0.0}, "max_time_s must be finite and > 0"),
    ({"faults": (Fault("blackout", at_time_s=1.0, duration_s=math.nan),)},
     "duration_s must be finite"),
])
def test_bad_settings_are_refused(settings: dict[str, object], match: str) -> None:
    with pytest.raises(LoopError, match=match):
        run_closed_loop(Scripted(), LoopConfig(**settings))  # type: ignore[arg-type]


def test_a_controller_returning_garbage_is_refused() -> None:
    with pytest.raises(LoopError, match="a command needs kind, frame_id and 3-vectors"):
        run_closed_loop(lambda _inputs: "faster", LoopConfig(max_time_s=0.2))


def test_an_existing_bag_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(LoopError, match="exists already"):
        run_closed_loop(Scripted(), LoopConfig(max_time_s=0.1, bag=tmp_path))


def test_the_controllers_odometry_is_the_bytes_the_estimator_publishes(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # The loop builds the controller's NavState from the estimator's values, without
    # rendering: every one equals, bit for bit, the decoded odom message of the bag.
    from visnav_msgs_py.bag import BagReader

    ctrl = Scripted()
    run_closed_loop(ctrl, LoopConfig(max_time_s=1.5, bag=tmp_path / "bag"))
    with BagReader(tmp_path / "bag") as reader:
        published = {nav.stamp_ns: nav for nav in (
            odometry_from_cdr(m.data) for m in reader.messages(["/visnav/odom"]))}
    seen = [i.odom for i in ctrl.inputs if i.odom is not None]
    assert len(seen) == len(ctrl.inputs) and len(published) >= len(seen)
    for nav in seen:
        ref = published[nav.stamp_ns]
        for a, b in zip(nav, ref, strict=True):
            if isinstance(a, int):
                assert a == b
            else:
                assert a.dtype == np.float64 and a.shape == b.shape
                assert a.tobytes() == b.tobytes()


def test_nav_state_of_an_epoch_without_estimate_is_none() -> None:
    from visnav_testbed.loop import default_estimator_params, nav_state_of

    from visnav_estimator.config import EstimatorConfig

    class NoEstimate:
        estimate = None
        stamp = 5

    cfg = EstimatorConfig.from_ros_yaml(default_estimator_params())
    assert nav_state_of(NoEstimate(), cfg) is None
