"""Tests of the offline bag (read back with the wire package) and the visnav-sim CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from visnav_msgs_py.attitude import quat_to_dcm
from visnav_msgs_py.bag import BagMessage, BagReader
from visnav_msgs_py.builders import time_to_ns
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.errors import BagError
from visnav_msgs_py.los import los_from_cdr
from visnav_sim.bagwrite import write_bag
from visnav_sim.cli import main
from visnav_sim.scenario import load_scenario
from visnav_sim.sensor import ideal_los_dcm
from visnav_sim.trajectory import truth_at
from visnav_sim.world import World


def _read(path: Path) -> list[BagMessage]:
    with BagReader(path) as bag:
        return list(bag.messages())


@pytest.fixture(scope="module")
def approach_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bags") / "approach"
    assert main(["--scenario", "approach", "--seed", "1", "--out", str(out)]) == 0
    return out


def test_approach_bag_has_6001_epochs_and_2e_3_rad_residuals(approach_bag: Path) -> None:
    sc = load_scenario("approach")
    with BagReader(approach_bag) as bag:
        assert bag.topics == {
            "/visnav/los": "sensor_msgs/msg/PointCloud2",
            "/visnav/imu": "sensor_msgs/msg/Imu",
            "/visnav/truth/odom": "nav_msgs/msg/Odometry",
        }
        los = [los_from_cdr(m.data) for m in bag.messages(["/visnav/los"])]
    assert len(los) == 6001
    ids = np.concatenate([s.beacon_ids for s in los])
    t = np.concatenate([s.stamp / 1e9 + s.t_offset for s in los])
    vec = np.concatenate([s.vectors for s in los])
    tr = truth_at(sc, t)
    idx = np.searchsorted(sc.beacon_ids, ids)
    true = ideal_los_dcm(tr.p, tr.A, sc.beacon_positions[idx], per_beacon=True)
    angle = np.arccos(np.clip(np.sum(vec * true, axis=1), -1.0, 1.0))
    for bid in sc.beacon_ids:
        a = angle[ids == bid]
        assert a.size >= 5800
        # Per-axis residual RMS: the angle is the norm of two independent axis errors.
        per_axis_rms = float(np.sqrt(np.mean(a**2) / 2.0))
        assert per_axis_rms == pytest.approx(2.0e-3, rel=0.05), int(bid)


def test_log_time_is_the_stamp_and_truth_follows_spec(approach_bag: Path) -> None:
    sc = load_scenario("approach")
    msgs = _read(approach_bag)
    assert [m.t_ns for m in msgs] == sorted(m.t_ns for m in msgs)
    odoms = []
    for m in msgs[::97]:
        msg = deserialize(m.data, m.msgtype)
        assert time_to_ns(msg.header.stamp) == m.t_ns
        assert msg.header.frame_id == (
            "visnav_target" if m.topic.endswith("odom") else "visnav_sensor"
        )
        if m.topic.endswith("odom"):
            odoms.append(msg)
    assert odoms
    for o in odoms:
        stamp = time_to_ns(o.header.stamp) * 1e-9
        tr = truth_at(sc, stamp)
        q = o.pose.pose.orientation
        np.testing.assert_allclose(quat_to_dcm([q.x, q.y, q.z, q.w]), tr.A[0], atol=1e-12)
        p = o.pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], tr.p[0], atol=1e-12)
        v = o.twist.twist.linear
        np.testing.assert_allclose([v.x, v.y, v.z], tr.A[0] @ tr.v[0], atol=1e-12)
        w = o.twist.twist.angular
        np.testing.assert_allclose([w.x, w.y, w.z], tr.omega[0], atol=1e-12)
        assert o.child_frame_id == "visnav_sensor"
        assert np.all(np.diag(o.pose.covariance.reshape(6, 6)) > 0.0)


def test_same_seed_gives_identical_message_data(tmp_path: Path) -> None:
    sc = load_scenario("approach").with_duration(1.5)
    write_bag(World(sc, 4), tmp_path / "a")
    write_bag(World(sc, 4), tmp_path / "b")
    write_bag(World(sc, 5), tmp_path / "c")
    a, b, c = _read(tmp_path / "a"), _read(tmp_path / "b"), _read(tmp_path / "c")
    assert len(a) == 3 * 151
    assert a == b
    los_a = [m.data for m in a if m.topic == "/visnav/los"]
    los_c = [m.data for m in c if m.topic == "/visnav/los"]
    assert all(x != y for x, y in zip(los_a, los_c, strict=True))


def test_imu_messages_carry_the_world_samples(tmp_path: Path) -> None:
    sc = load_scenario("hold").with_duration(0.5)
    world = World(sc, 2, start_time_ns=100_000_000_000)
    write_bag(world, tmp_path / "h", namespace="/robot")
    imu = [deserialize(m.data, m.msgtype) for m in _read(tmp_path / "h")
           if m.topic == "/robot/imu"]
    assert len(imu) == world.imu_batch.t.size == 51
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                     m.linear_acceleration.z] for m in imu])
    np.testing.assert_array_equal(acc, world.imu_batch.accel)
    assert time_to_ns(imu[3].header.stamp) == 100_030_000_000
    np.testing.assert_allclose(imu[0].linear_acceleration_covariance[[0, 4, 8]], 1e-6)
    assert imu[0].orientation_covariance[0] == -1.0


def test_write_bag_errors(tmp_path: Path) -> None:
    world = World(load_scenario("approach").with_duration(0.1), 0)
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match=r"exists already"):
        write_bag(world, tmp_path / "exists")


def test_cli_plots_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plots = tmp_path / "plots"
    code = main(["--scenario", "flyaround", "--duration", "2", "--out", str(tmp_path / "f"),
                 "--plot", str(plots)])
    assert code == 0
    for name in ("trajectory.png", "image_tracks.png"):
        data = (plots / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert "wrote" in capsys.readouterr().out
    assert main(["--scenario", "nowhere", "--out", str(tmp_path / "n")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("visnav-sim: error: unknown scenario 'nowhere'") and "\n" not in err
    assert main(["--out", str(tmp_path / "f")]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["--duration", "-2", "--out", str(tmp_path / "d")]) == 2
    assert "duration must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--seed", "1"])
    assert exc.value.code == 2
    assert "nothing to do" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "--scenario" in capsys.readouterr().out


WALL = 1_800_000_000_000_000_000  # 1.8e9 s in ns


def _unstamped(m: BagMessage) -> tuple[int, object]:
    """The message's header stamp (int ns) and its content with the stamp zeroed."""
    if m.topic.endswith("/los"):
        los = los_from_cdr(m.data)
        return los.stamp, los._replace(stamp=0)
    msg = deserialize(m.data, m.msgtype)
    stamp = time_to_ns(msg.header.stamp)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
    return stamp, serialize(msg, m.msgtype)


def test_wall_clock_start_gives_exact_stamps_and_the_same_data(tmp_path: Path) -> None:
    sc = load_scenario("approach").with_duration(0.5)
    write_bag(World(sc, 3), tmp_path / "zero")
    assert main(["--scenario", "approach", "--duration", "0.5", "--seed", "3",
                 "--start-time-ns", str(WALL), "--out", str(tmp_path / "wall")]) == 0
    a, b = _read(tmp_path / "zero"), _read(tmp_path / "wall")
    assert len(a) == len(b) == 3 * 51
    for ma, mb in zip(a, b, strict=True):
        assert (ma.topic, mb.t_ns) == (mb.topic, ma.t_ns + WALL)
        sa, ca = _unstamped(ma)
        sb, cb = _unstamped(mb)
        assert (sa, sb) == (ma.t_ns, mb.t_ns)
        if ma.topic.endswith("/los"):
            for field in ("vectors", "sigma", "v_y", "v_z", "intensity", "t_offset"):
                np.testing.assert_array_equal(getattr(ca, field), getattr(cb, field))
        else:
            assert ca == cb
    # Every stamp is start + k * 10 ms exactly (IMU and epochs at 100 Hz coincide).
    assert sorted({m.t_ns for m in b}) == [WALL + k * 10_000_000 for k in range(51)]
