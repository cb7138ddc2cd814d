"""Estimator.process_block gives exactly what on_imu/on_los give, input by input."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from visnav_estimator.estimator import Estimator, EstimatorOutput, InputBlock
from visnav_msgs_py.los import LosSet

from visnav_estimator.config import EstimatorConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from estimator_synthetic import BEACON_IDS, IMU_CFG, imu_truth, measure, ns
from estimator_synthetic import los_set as _los

N = 560
DT = 0.01


def _rotate(b: np.ndarray, angle: float) -> np.ndarray:
    """``b`` turned by ``angle`` about an axis across it (still unit vectors)."""
    axis = np.cross(b, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return b * math.cos(angle) + np.cross(axis, b) * math.sin(angle)


def _bad_input(
    k: int, t: float, b: np.ndarray, accel: np.ndarray, gyro: np.ndarray
) -> LosSet | tuple[float, object, object] | None:
    """The input of epoch ``k`` (130..139): each an input the estimator rejects."""
    ids = BEACON_IDS
    if k == 130:
        return _los(t, b, np.r_[ids[:7], ids[0]])  # repeated id
    if k == 131:
        return _los(t, b, np.r_[ids[:7], 99])  # unknown id
    if k == 132:
        return _los(t - DT, b, ids)  # stale stamp
    if k == 133:
        return _los(t, np.where(np.arange(8)[:, None] == 1, np.nan, b), ids)
    if k == 134:
        return _los(t, b * 1.01, ids)  # not unit vectors
    if k == 135:
        return _los(t, b, ids, sigma=0.0)
    if k == 136:
        return (ns(t - 0.5), accel, gyro)  # stale IMU stamp
    if k == 137:
        return (ns(t + 1e-4), [np.nan, 0.0, 0.0], gyro)
    if k == 138:
        return (ns(t + 2e-4), [0.0, 0.0], gyro)  # wrong shape
    return None  # undecodable


def _inputs() -> list[LosSet | tuple[float, object, object] | None]:
    """IMU samples and line-of-sight sets with every kind of event in them."""
    run = imu_truth(np.random.default_rng(51), N)
    rng = np.random.default_rng(52)
    inputs: list[LosSet | tuple[float, object, object] | None] = []
    ids = BEACON_IDS
    multiplexed = np.arange(8) * 1e-3
    for k in range(N):
        t = float(run.truth.t[k]) + 50.0
        if k >= 3:  # the first sets come before any IMU sample
            inputs.append((ns(t), run.accel[k], run.gyro[k]))
        b = measure(rng, run.truth.p[k], run.truth.R[k])
        mask = np.ones(8, bool)
        off = multiplexed if 40 <= k < 60 else None
        if 100 <= k < 110:
            mask[:] = False  # no beacons: coasting
        elif 110 <= k < 120:
            mask[3:] = False  # three: too few for GLSDC, still an update
        elif 120 <= k < 125:
            mask[2:] = False
        elif 200 <= k < 204:
            b[2] = _rotate(b[2], 0.05)  # one outlier: degraded
        elif 300 <= k < 312:
            b = _rotate(b, 0.02)  # every beacon off: divergence, then a restart
        elif 400 <= k < 470:
            mask[:] = False  # an outage beyond max_coast_time
        if 130 <= k < 140:
            bad = _bad_input(k, t, b, run.accel[k], run.gyro[k])
            inputs.append(bad)
            if k in (132, 136, 137, 138, 139):
                inputs.append(_los(t, b, ids))
            continue
        inputs.append(_los(t, b[mask], ids[mask], None if off is None else off[mask]))
    return inputs


@pytest.fixture(scope="module")
def inputs() -> list[LosSet | tuple[float, object, object] | None]:
    return _inputs()


def _config(mode: str) -> EstimatorConfig:
    return EstimatorConfig(mode=mode, divergence_epochs=5, max_coast_time=0.5, **IMU_CFG)


def _one_by_one(est: Estimator, inputs: list) -> list:
    block = InputBlock.from_inputs(inputs)
    return [est._take(block, i) for i in range(len(inputs))]


def _equal(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
            and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        )
    if isinstance(a, tuple) and hasattr(a, "_fields"):
        return type(a) is type(b) and all(
            _equal(getattr(a, f), getattr(b, f)) for f in a._fields
        )
    if dataclasses.is_dataclass(a):
        names = [f.name for f in dataclasses.fields(a)]
        return type(a) is type(b) and all(_equal(getattr(a, n), getattr(b, n)) for n in names)
    if isinstance(a, Exception):
        return type(a) is type(b) and str(a) == str(b)
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("mode", ["ekf_imu", "ekf", "glsdc"])
def test_the_same_results_bit_for_bit_whatever_the_block(inputs, mode, monkeypatch) -> None:
    expected = _one_by_one(Estimator(_config(mode)), inputs)
    healths = {o.health for o in expected if isinstance(o, EstimatorOutput)}
    if mode != "glsdc":
        assert {"initializing", "ok", "coasting", "degraded", "reinitialized"} <= healths
    if mode == "ekf_imu":
        assert "no_pose" in healths  # sets before the first IMU sample
    reasons = {getattr(o, "reason", None) for o in expected} - {None}
    assert {"duplicate_beacon", "unknown_beacon", "stale_stamp", "non_finite",
            "bad_shape"} <= reasons
    on_los = Estimator.on_los
    slow = []

    def counted(self: Estimator, los: LosSet) -> EstimatorOutput:
        slow.append(los)
        return on_los(self, los)

    monkeypatch.setattr(Estimator, "on_los", counted)
    for size in (1, 7, 64, len(inputs)):
        slow.clear()
        est = Estimator(_config(mode))
        got = []
        for s in range(0, len(inputs), size):
            got += est.process_block(InputBlock.from_inputs(inputs[s:s + size]))
        assert len(got) == len(expected)
        bad = [i for i, (a, b) in enumerate(zip(expected, got, strict=True)) if not _equal(a, b)]
        assert bad == [], f"block {size}: inputs {bad[:5]} differ"
        # the compiled path took nearly every epoch; the estimator's own the rest
        assert len(slow) < 0.1 * N, len(slow)
        ref = Estimator(_config(mode))
        _one_by_one(ref, inputs)
        assert _equal(est.estimate(), ref.estimate())


def test_the_compiled_path_continues_from_the_estimators_state(inputs) -> None:
    """Mixing the two paths (live calls, then blocks, then calls) changes nothing."""
    cfg = _config("ekf_imu")
    expected = _one_by_one(Estimator(cfg), inputs)
    est = Estimator(cfg)
    third = len(inputs) // 3
    got = _one_by_one(est, inputs[:third])
    got += est.process_block(InputBlock.from_inputs(inputs[third:2 * third]))
    got += _one_by_one(est, inputs[2 * third:])
    assert all(_equal(a, b) for a, b in zip(expected, got, strict=True))


@pytest.mark.parametrize("mode", ["ekf_imu", "ekf"])
def test_records_render_to_the_bytes_of_their_outputs(inputs, mode) -> None:
    """process_block_records leaves the estimator where process_block does, and its
    records render (render_records) to the messages render_epochs makes of the outputs:
    every health, GLSDC converged or too few beacons, any rejected count."""
    from visnav_estimator.outputs import OUTPUT_TOPICS, render_epochs, render_records
    from visnav_msgs_py.bag import MESSAGE_HEAD_SIZE

    from visnav_estimator import block_kernels as bk

    cfg = _config(mode)
    a, b = Estimator(cfg), Estimator(cfg)
    topics = list(OUTPUT_TOPICS)
    healths, outcomes, n_messages = set(), set(), 0
    for s in range(0, len(inputs), 64):
        block = InputBlock.from_inputs(inputs[s:s + 64])
        results = a.process_block(block)
        records = b.process_block_records(block)
        assert records.mode == mode
        rows = np.flatnonzero(records.done == bk.DONE_LOS)
        assert rows.shape[0] == records.rec_f.shape[0] == records.rec_i.shape[0]
        for i, res in records.taken.items():
            assert records.done[i] == bk.DONE_TAKEN and _equal(res, results[i])
        outs = [results[i] for i in rows.tolist()]
        assert all(isinstance(o, EstimatorOutput) for o in outs)
        healths |= {o.health for o in outs}
        outcomes |= {o.glsdc.converged for o in outs}
        rejected = np.arange(len(outs), dtype=np.int64) * 3 + s
        assert np.array_equal(records.stamps, [block.stamps[i] for i in rows.tolist()])
        assert [o.stamp for o in outs] == records.stamps.tolist()
        got = render_records((records.rec_f, records.rec_i, records.stamps), mode, cfg,
                             b.glsdc_settings,
                             rejected, MESSAGE_HEAD_SIZE)
        assert got is not None
        buffer, which, ends = got
        starts = np.r_[0, ends[:-1]] + MESSAGE_HEAD_SIZE
        flat = [m for msgs in render_epochs(outs, cfg, rejected.tolist()) for m in msgs]
        assert len(flat) == which.shape[0] and int(ends[-1] if len(ends) else 0) == len(buffer)
        for k, msg in enumerate(flat):
            assert topics[which[k]] == msg.topic
            assert bytes(buffer[starts[k]:ends[k]]) == msg.data, (s, k, msg.topic)
        n_messages += len(flat)
    assert _equal(a.estimate(), b.estimate())
    assert {"ok", "coasting", "degraded"} <= healths and outcomes == {True, False}
    assert n_messages > 5 * N // 2


def test_records_that_cannot_be_rendered_as_they_are_are_left_to_the_outputs(inputs) -> None:
    from visnav_estimator.outputs import render_records

    from visnav_estimator import block_kernels as bk

    cfg = _config("ekf_imu")
    est = Estimator(cfg)
    records = est.process_block_records(InputBlock.from_inputs(inputs[:200]))
    rec = (records.rec_f, records.rec_i, records.stamps)
    zero = np.zeros(records.rec_f.shape[0], dtype=np.int64)
    assert render_records(rec, "ekf_imu", cfg, est.glsdc_settings, zero, 31) is not None
    for column, value in ((bk.R_P_OUT + 13, np.nan), (bk.R_OUT + 2, np.inf),
                          (bk.R_P_OUT, -1.0), (bk.R_BIAS + 1, np.nan), (bk.R_POSE + 6, np.nan)):
        bad = records.rec_f.copy()
        bad[5, column] = value
        if column == bk.R_POSE + 6:
            assert records.rec_i[5, bk.RI_GLSDC] == bk.GLSDC_CONVERGED
        assert render_records((bad, records.rec_i, records.stamps), "ekf_imu", cfg,
                              est.glsdc_settings, zero, 31) is None, column
    for stamp in (-1, 2**31 * 10**9):  # beyond builtin_interfaces/Time
        bad_ns = records.stamps.copy()
        bad_ns[5] = stamp
        assert render_records((records.rec_f, records.rec_i, bad_ns), "ekf_imu", cfg,
                              est.glsdc_settings, zero, 31) is None
    with pytest.raises(ValueError, match="not mode 'glsdc'"):
        render_records(rec, "glsdc", cfg, est.glsdc_settings, zero, 31)
    with pytest.raises(ValueError, match="shapes"):
        render_records(rec, "ekf_imu", cfg, est.glsdc_settings, zero[1:], 31)
    empty = (records.rec_f[:0], records.rec_i[:0], records.stamps[:0])
    buffer, which, ends = render_records(empty, "ekf", cfg, est.glsdc_settings, zero[:0], 31)
    assert buffer == bytearray() and which.shape == ends.shape == (0,)


def test_from_inputs_takes_the_decoders_blocks_in_a_few_array_operations(inputs) -> None:
    """Blocks of well-formed inputs take the array path, others the input-by-input one;
    both give the same block."""
    taken = 0
    for size in (1, 7, 64):
        for s in range(0, len(inputs), size):
            part = inputs[s:s + size]
            fast = InputBlock._from_decoded(part)
            slow = InputBlock._from_any(part)
            if fast is None:
                continue
            taken += 1
            for name in InputBlock._fields[:-1]:
                a, b = getattr(fast, name), getattr(slow, name)
                assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert taken > 0.8 * (len(inputs) + len(inputs) // 7 + len(inputs) // 64)
    listed = inputs[1]._replace(vectors=inputs[1].vectors.tolist(), sigma=list(inputs[1].sigma))
    assert isinstance(listed, LosSet) and np.array_equal(
        InputBlock._from_decoded([listed]).vectors, InputBlock._from_any([listed]).vectors
    )
    from visnav_estimator import block_kernels as bk

    odd = [(10**9, [0.0, 0.0], [0.0, 0.0, 0.0]), (1_010_000_000, 0.5, [0.0, 0.0, 0.0])]
    assert InputBlock._from_decoded(odd[:1]) is None and InputBlock._from_decoded(odd) is None
    assert InputBlock.from_inputs(odd).kind[0] == bk.KIND_TAKE  # the estimator says why
    floats = [(1.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])]  # a float stamp: not ns
    assert InputBlock._from_decoded(floats) is None
    assert InputBlock.from_inputs(floats).kind.tolist() == [bk.KIND_TAKE]
    assert Estimator(_config("ekf")).process_block(InputBlock.from_inputs(floats))[0].reason \
        == "malformed"
