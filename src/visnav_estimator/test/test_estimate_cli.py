"""Tests of the offline estimator tool (visnav_estimator.estimate_cli, ``visnav-estimate``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from visnav_msgs_py.bag import BagReader, BagWriter
from visnav_msgs_py.cdr import deserialize, serialize
from visnav_msgs_py.los import LosSet, los_to_cdr
from visnav_msgs_py.types import msg_class

from visnav_estimator import estimate_cli
from visnav_msgs_py import builders

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, NOISE, imu_truth, measure

PARAMS = Path(__file__).resolve().parents[1] / "config" / "approach.yaml"
N_EPOCHS = 60


@pytest.fixture(scope="module")
def bag_in(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 0.6 s bag: /visnav/los and /visnav/imu at 100 Hz, time-multiplexed beacons."""
    path = tmp_path_factory.mktemp("bags") / "in"
    run = imu_truth(np.random.default_rng(41), N_EPOCHS, accel_noise=1e-3, gyro_noise=1.4e-4)
    rng = np.random.default_rng(42)
    off = np.arange(8) * 1e-3
    nan = np.full(8, np.nan)
    with BagWriter(path) as bag:
        bag.add_topic("/visnav/los", "sensor_msgs/msg/PointCloud2")
        bag.add_topic("/visnav/imu", "sensor_msgs/msg/Imu")
        bag.add_topic("/visnav/other", "std_msgs/msg/String")
        for k in range(N_EPOCHS):
            t = float(run.truth.t[k]) + 100.0
            t_ns = builders.stamp_to_ns(t)
            msg = builders.imu(t_ns, "visnav_sensor", run.accel[k], run.gyro[k], 1e-6, 2e-8)
            bag.write("/visnav/imu", t_ns, serialize(msg, "sensor_msgs/msg/Imu"))
            b = measure(rng, run.truth.p[k], run.truth.R[k])
            los = LosSet(t_ns, BEACON_IDS, b, np.full(8, NOISE), nan, nan, nan, off)
            bag.write("/visnav/los", t_ns, los_to_cdr(los))
        other = msg_class("std_msgs/msg/String")(data="not an input")
        bag.write_msg("/visnav/other", builders.stamp_to_ns(100.0), other)
    return path


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with BagReader(path) as reader:
        return [(m.topic, m.t_ns, bytes(m.data)) for m in reader.messages()]


def test_writes_every_output_topic(bag_in: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    rc = estimate_cli.main(["--bag", str(bag_in), "--out", str(out), "--params", str(PARAMS)])
    assert rc == 0
    with BagReader(out) as reader:
        topics = reader.topics
        msgs = list(reader.messages())
    assert topics == {
        "/visnav/pose": "geometry_msgs/msg/PoseStamped",
        "/visnav/twist": "geometry_msgs/msg/Twist",
        "/visnav/odom": "nav_msgs/msg/Odometry",
        "/visnav/pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/visnav/glsdc/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    counts = {t: sum(m.topic == t for m in msgs) for t in topics}
    assert counts == {t: N_EPOCHS for t in topics}
    odom = [
        deserialize(m.data, "nav_msgs/msg/Odometry") for m in msgs if m.topic == "/visnav/odom"
    ]
    last = odom[-1]
    assert (last.header.frame_id, last.child_frame_id) == ("visnav_target", "visnav_sensor")
    # Stamped with its epoch's own stamp, exactly (SPEC §2).
    assert abs(builders.time_to_ns(last.header.stamp) - 100_590_000_000) <= 1
    run = imu_truth(np.random.default_rng(41), N_EPOCHS)
    p = last.pose.pose.position
    cov = np.asarray(last.pose.covariance).reshape(6, 6)
    err = np.array([p.x, p.y, p.z]) - (run.truth.p[-1] + 0.007 * run.truth.v[-1])
    assert np.all(np.abs(err) < 0.1) and np.all(np.abs(err) < 6 * np.sqrt(np.diag(cov)[:3]))
    diag = [
        deserialize(m.data, "diagnostic_msgs/msg/DiagnosticArray")
        for m in msgs
        if m.topic == "/diagnostics"
    ]
    values = {kv.key: kv.value for kv in diag[-1].status[0].values}
    assert values["mode"] == "ekf_imu" and values["beacons_used"] == "8"
    assert values["glsdc_converged"] == "True" and "accel_bias_x_std" in values


def test_deterministic(bag_in: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert estimate_cli.main(
            ["--bag", str(bag_in), "--out", str(out), "--params", str(PARAMS), "--quiet"]
        ) == 0
    assert _messages(a) == _messages(b)


def test_mode_override(bag_in: Path, tmp_path: Path) -> None:
    out = tmp_path / "g"
    assert estimate_cli.main(
        ["--bag", str(bag_in), "--out", str(out), "--params", str(PARAMS), "--mode", "glsdc"]
    ) == 0
    diag = [m for m in _messages(out) if m[0] == "/diagnostics"]
    msg = deserialize(diag[-1][2], "diagnostic_msgs/msg/DiagnosticArray")
    assert {kv.key: kv.value for kv in msg.status[0].values}["mode"] == "glsdc"


def test_bad_inputs_exit_nonzero_with_one_line(bag_in: Path, tmp_path: Path, capsys) -> None:
    bad_params = tmp_path / "bad.yaml"
    bad_params.write_text("estimator_node:\n  ros__parameters:\n    mode: kalman\n")
    existing = tmp_path / "exists"
    existing.mkdir()
    empty = tmp_path / "empty_bag"
    with BagWriter(empty) as bag:
        bag.add_topic("/visnav/imu", "sensor_msgs/msg/Imu")
    cases = [
        (["--bag", str(tmp_path / "nope")], "is not a directory"),
        (["--bag", str(bag_in), "--params", str(bad_params)], "mode 'kalman'"),
        (["--bag", str(bag_in), "--out", str(existing)], "exists already"),
        (["--bag", str(empty)], "has no '/visnav/los' topic"),
    ]
    for extra, pattern in cases:
        args = {"--out": str(tmp_path / "o"), "--params": str(PARAMS)}
        args.update(dict(zip(extra[::2], extra[1::2], strict=True)))
        argv = [x for kv in args.items() for x in kv] + (
            ["--bag", str(bag_in)] if "--bag" not in args else []
        )
        assert estimate_cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and pattern in err, err


def test_console_script_help() -> None:
    exe = Path(sys.executable).with_name("visnav-estimate")
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "--params" in res.stdout and "--mode" in res.stdout
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "required" in res.stderr


def _reference_run(bag: Path, mode: str) -> list[tuple[str, int, bytes]]:
    """Each epoch rendered right after the estimator returned it, with the generic decoder."""
    from visnav_estimator.estimator import Estimator, RejectedMeasurement
    from visnav_estimator.outputs import render_epoch
    from visnav_msgs_py.los import los_from_cdr

    from visnav_estimator.config import EstimatorConfig

    config = EstimatorConfig.from_ros_yaml(PARAMS).with_updates(mode=mode)
    est = Estimator(config)
    out_msgs: list[tuple[str, int, bytes]] = []
    rejected = 0
    with BagReader(bag) as reader:
        for m in reader.messages(["/visnav/los", "/visnav/imu"]):
            try:
                if m.topic == "/visnav/imu":
                    imu = deserialize(m.data, "sensor_msgs/msg/Imu")
                    a, w = imu.linear_acceleration, imu.angular_velocity
                    est.on_imu(builders.time_to_ns(imu.header.stamp), (a.x, a.y, a.z),
                               (w.x, w.y, w.z))
                    continue
                out = est.on_los(los_from_cdr(m.data, default_sigma=config.default_sigma))
            except RejectedMeasurement:
                rejected += 1
                continue
            for r in render_epoch(out, config, rejected):
                topic = r.topic if r.topic.startswith("/") else f"/visnav/{r.topic}"
                out_msgs.append((topic, m.t_ns, r.data))
    return out_msgs


@pytest.mark.parametrize("mode", ["glsdc", "ekf", "ekf_imu"])
def test_output_is_the_epoch_by_epoch_rendering_whatever_the_block(
    bag_in: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    expected = _reference_run(bag_in, mode)
    assert len(expected) >= 5 * N_EPOCHS
    for block, read in ((1, 1), (7, 3), (64, 256)):
        monkeypatch.setattr(estimate_cli, "RENDER_BLOCK", block)
        monkeypatch.setattr(estimate_cli, "READ_BLOCK", read)
        out = tmp_path / f"{mode}{block}"
        assert estimate_cli.main(["--bag", str(bag_in), "--out", str(out), "--params",
                                  str(PARAMS), "--mode", mode, "--quiet"]) == 0
        assert _messages(out) == expected  # same bytes, topics, log times and order


def test_malformed_inputs_are_counted_and_skipped(bag_in: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad_in"
    with BagReader(bag_in) as reader, BagWriter(bad) as writer:
        for topic, msgtype in reader.topics.items():
            writer.add_topic(topic, msgtype)
        n_los = 0
        for i, m in enumerate(reader.messages()):
            data = m.data[:20] if (m.topic == "/visnav/imu" and i == 9) else m.data
            if m.topic == "/visnav/los":
                n_los += 1
                if n_los == 20:
                    data = data[:-70]  # cut short
                elif n_los == 21:
                    data = data.replace(b"beacon_id", b"beacon_xx")  # no id field
            writer.write(m.topic, m.t_ns, data)
    from visnav_estimator.config import EstimatorConfig

    summary = estimate_cli.run(bad, tmp_path / "out", EstimatorConfig.from_ros_yaml(PARAMS))
    assert summary["rejected"] == {"malformed": 3}
    assert summary["los"] == N_EPOCHS and summary["poses"] == N_EPOCHS - 2


@pytest.mark.parametrize("mode", ["glsdc", "ekf_imu"])
def test_an_unpublishable_epoch_ends_the_run_after_the_epochs_before_it(
    bag_in: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str
) -> None:
    """Through the outputs (glsdc) and through the records (ekf_imu): the records that
    cannot be rendered as they are go the outputs' way, which raises for the bad one."""
    from visnav_estimator.estimator import BlockRecords, Estimator, EstimatorOutput

    from visnav_estimator import block_kernels as bk

    process_block = Estimator.process_block
    process_block_records = Estimator.process_block_records
    seen = []

    def corrupting(self: Estimator, block: object) -> list[object]:
        results = process_block(self, block)  # type: ignore[arg-type]
        for out in results:
            if isinstance(out, EstimatorOutput) and out.estimate is not None:
                seen.append(out)
                if len(seen) == 10:
                    out.estimate.P[0, 1] = np.nan  # the 10th epoch cannot be published
        return results

    def corrupting_records(self: Estimator, block: object) -> BlockRecords:
        records = process_block_records(self, block)  # type: ignore[arg-type]
        for r in range(records.rec_f.shape[0]):
            seen.append(r)
            if len(seen) == 9:  # the 10th epoch: the filter's start came before the records
                records.rec_f[r, bk.R_P_OUT + 1] = np.nan
        return records

    if mode == "glsdc":
        monkeypatch.setattr(Estimator, "process_block", corrupting)
    else:
        monkeypatch.setattr(Estimator, "process_block_records", corrupting_records)
    out = tmp_path / "out"
    assert estimate_cli.main(["--bag", str(bag_in), "--out", str(out), "--params",
                              str(PARAMS), "--mode", mode, "--quiet"]) == 2
    epochs = sorted({t for _, t, _ in _messages(out)})
    with BagReader(bag_in) as reader:
        los = [m.t_ns for m in reader.messages(["/visnav/los"])]
    assert epochs == los[:9]  # the nine epochs before the unpublishable one, all of them


@pytest.mark.parametrize("mode", ["glsdc", "ekf_imu"])
def test_ctrl_c_ends_the_run_with_the_epochs_before_it_in_the_bag(
    bag_in: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    mode: str,
) -> None:
    add, add_records = estimate_cli._Outputs.add, estimate_cli._Outputs.add_records
    seen: list[int] = []

    def interrupted(self: object, t_ns: int, out: object, rejected: int) -> None:
        if len(seen) == 20:
            raise KeyboardInterrupt  # SIGINT (the main thread's) as the 21st epoch comes in
        seen.append(t_ns)
        add(self, t_ns, out, rejected)  # type: ignore[arg-type]

    def interrupted_records(self: object, est: object, mode: str, log_times: list[int],
                            *args: object) -> None:
        if len(seen) >= 20:
            raise KeyboardInterrupt  # as the epochs after the 20th come in
        seen.extend(log_times)
        add_records(self, est, mode, log_times, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(estimate_cli, "READ_BLOCK", 10)  # 5 epochs a block
    monkeypatch.setattr(estimate_cli._Outputs, "add", interrupted)
    monkeypatch.setattr(estimate_cli._Outputs, "add_records", interrupted_records)
    out = tmp_path / "out"
    assert estimate_cli.main(["--bag", str(bag_in), "--out", str(out), "--params",
                              str(PARAMS), "--mode", mode, "--quiet"]) == 130
    assert "interrupted" in capsys.readouterr().err
    epochs = sorted({t for topic, t, _ in _messages(out) if topic == "/visnav/pose"})
    assert epochs == sorted(seen) and len(epochs) == 20  # every epoch before the interrupt


def test_an_estimator_failure_in_the_estimating_thread_is_reported(
    bag_in: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from visnav_estimator.errors import EstimatorError
    from visnav_estimator.estimator import Estimator

    process_block_records = Estimator.process_block_records
    calls = []

    def failing(self: Estimator, block: object) -> object:
        calls.append(block)
        if len(calls) == 3:
            raise EstimatorError("the third block fails")
        return process_block_records(self, block)  # type: ignore[arg-type]

    monkeypatch.setattr(estimate_cli, "READ_BLOCK", 10)
    monkeypatch.setattr(estimate_cli, "RENDER_BLOCK", 1)
    monkeypatch.setattr(Estimator, "process_block_records", failing)
    out = tmp_path / "out"
    assert estimate_cli.main(["--bag", str(bag_in), "--out", str(out), "--params",
                              str(PARAMS), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == (
        "visnav-estimate: error: the third block fails"
    )
    epochs = sorted({t for topic, t, _ in _messages(out) if topic == "/visnav/pose"})
    assert len(epochs) == 10  # the two blocks before it (5 epochs each), written
