"""The closed-loop world's compiled measurement layers against the open-loop numpy layers.

(And its compiled IMU layer against the same samples through numpy.)

:meth:`ClosedLoopWorld._measure_block` runs :mod:`visnav_sim.measure_kernels`; the
reference here is the same block through :mod:`visnav_sim.sensor`,
:mod:`visnav_sim.energy` and :mod:`visnav_sim.psd` as the world measured it before the
kernels. Every field of every set must be the same bits: nominal poses, the radial image
noise model, emission and incidence exponents other than 1, a PSD without ripples,
saturated and undetected beacons, beacons outside the field of view, an open dropout
window.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from visnav_msgs_py.los import LosSet
from visnav_sim.closed_loop import ClosedLoopWorld, load_dock_scenario
from visnav_sim.dock_scenario import DockScenario
from visnav_sim.energy import geometric_gain, snr_factor
from visnav_sim.errors import SensorModelError
from visnav_sim.psd import TrueDistortion
from visnav_sim.scenario import NoiseModel
from visnav_sim.sensor import add_los_noise, ideal_los_dcm, in_fov
from visnav_sim.trajectory import euler321


def _reference(world: ClosedLoopWorld, p_s: np.ndarray, A_s: np.ndarray, n_los: np.ndarray,
               n_psd: np.ndarray, k0: int) -> list[LosSet]:
    """The block through the numpy layers (the world's measurement before the kernels)."""
    base = world.scenario.base
    sen, en = base.sensor, base.energy
    f = sen.focal_length
    dist = TrueDistortion.from_scenario(base)
    b = ideal_los_dcm(p_s, A_s, base.beacon_positions, per_beacon=True)
    fov = in_fov(b, sen.fov_half_angle)
    bx = np.where(fov, b[..., 0], 1.0)
    yz = np.where(fov[..., None], -f * b[..., 1:] / bx[..., None], 0.0)
    n_ep = p_s.shape[0]
    visible = fov & world._allowed(np.arange(k0, k0 + n_ep, dtype=np.int64))
    gain = geometric_gain(base.beacon_positions, p_s, A_s, en, base.beacon_axes,
                          per_beacon=True)
    power = np.where(gain > 0.0, en.target_level / np.where(gain > 0.0, gain, 1.0),
                     1.0).clip(en.min_power, 1.0)
    signal = power * gain
    total = signal + en.ambient
    level = np.minimum(total, 1.0)
    measured = visible & (signal >= en.detect_threshold) & ~(total >= 1.0)
    sel = measured.ravel()
    yz_m = yz.reshape(-1, 2)[sel]
    sigma0 = sen.noise.sigma_image_at(np.linalg.norm(yz_m, axis=-1)) / f
    snr = snr_factor(signal.ravel()[sel], en)
    sigma = sigma0 * snr
    vectors = add_los_noise(b.reshape(-1, 3)[sel], sigma, n_los.reshape(-1, 2)[sel])
    v = dist.voltages(yz_m) + (dist.voltage_sigma(yz_m) * snr)[:, None] * n_psd.reshape(
        -1, 2)[sel]
    v = np.clip(v, -1.0, 1.0)
    m_idx = np.tile(np.arange(base.beacon_ids.size), n_ep)[sel]
    bounds = [0, *np.cumsum(measured.sum(axis=1)).tolist()]
    out = []
    for e in range(n_ep):
        s = slice(bounds[e], bounds[e + 1])
        out.append(LosSet(
            stamp=world.start_time_ns + (k0 + e) * world.period_ns,
            beacon_ids=base.beacon_ids[m_idx][s], vectors=vectors[s], sigma=sigma[s],
            v_y=v[s, 0].copy(), v_z=v[s, 1].copy(), intensity=level.ravel()[sel][s],
            t_offset=world._t_offset[m_idx][s], frame_id=base.sensor_frame,
        ))
    return out


def _poses(world: ClosedLoopWorld, n_ep: int, seed: int) -> tuple[np.ndarray, ...]:
    """Per-beacon sensor poses (E, N, ...) scattered around the approach corridor, the
    sensor looking at the target with a few degrees of error, and the normals."""
    rng = np.random.default_rng(seed)
    n = world.scenario.base.beacon_ids.size
    centroid = world.scenario.base.beacon_centroid
    ranges = rng.choice([0.6, 3.0, 12.0, 40.0, 75.0, 200.0], size=n_ep)
    p = np.empty((n_ep, n, 3))
    A = np.empty((n_ep, n, 3, 3))
    for e in range(n_ep):
        d = np.array([-1.0, *rng.normal(0.0, 0.4, 2)])
        pos = centroid + ranges[e] * d / np.linalg.norm(d)
        yaw = np.degrees(np.arctan2(-d[1], -d[0]))
        pitch = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
        for i in range(n):
            err = rng.normal(0.0, 15.0 if e % 4 == 3 else 2.0, 3)  # some beacons leave the FOV
            p[e, i] = pos + rng.normal(0.0, 1e-3, 3)
            A[e, i] = euler321(*np.radians([yaw + err[0], pitch + err[1], err[2]]))
    return p, A, rng.standard_normal((n_ep, n, 2)), rng.standard_normal((n_ep, n, 2))


def _variant(name: str) -> DockScenario:
    sc = load_dock_scenario("dock")
    base = sc.base
    if name == "radial_noise":
        noise = NoiseModel("radial", 0.0, (1.5e-5, 2.0e-4, 3.0e-2))
        base = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, noise=noise))
    elif name == "exponents":
        base = dataclasses.replace(base, energy=dataclasses.replace(
            base.energy, emission_exponent=2.0, incidence_exponent=1.7))
    elif name == "no_ripples":
        base = dataclasses.replace(base, psd=dataclasses.replace(base.psd, ripples=()))
    elif name == "saturating":
        base = dataclasses.replace(base, energy=dataclasses.replace(
            base.energy, ambient=0.35, min_power=0.6, detect_threshold=0.05))
    return dataclasses.replace(sc, base=base)


@pytest.mark.parametrize("variant", ["dock", "radial_noise", "exponents", "no_ripples",
                                     "saturating"])
def test_compiled_layers_give_the_bits_of_the_numpy_layers(variant: str) -> None:
    world = ClosedLoopWorld(_variant(variant), 5)
    p, A, n_los, n_psd = _poses(world, 24, 11)
    want = _reference(world, p, A, n_los, n_psd, 0)
    got = world._measure_block(p, A, n_los, n_psd, 0)
    assert len(got) == len(want) == 24
    sizes = [s.beacon_ids.size for s in got]
    assert 0 < sum(sizes) < 24 * world.scenario.base.beacon_ids.size  # some left out
    for g, w in zip(got, want, strict=True):
        assert g.stamp == w.stamp and g.frame_id == w.frame_id
        for field in ("beacon_ids", "vectors", "sigma", "v_y", "v_z", "intensity",
                      "t_offset"):
            a, b = getattr(g, field), getattr(w, field)
            assert a.dtype == b.dtype and a.shape == b.shape, field
            assert a.tobytes() == b.tobytes(), field


def test_an_open_dropout_window_is_honoured_as_by_the_numpy_layers() -> None:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 2)
    w, _, _ = world._windows[0]
    world._windows[0] = (w, True, 3)  # opened at epoch 3: only its visible beacons
    p, A, n_los, n_psd = _poses(world, 8, 4)
    got = world._measure_block(p, A, n_los, n_psd, 0)
    want = _reference(world, p, A, n_los, n_psd, 0)
    allowed = set(int(i) for i in w.visible_ids)
    assert set(got[4].beacon_ids.tolist()) <= allowed
    for g, r in zip(got, want, strict=True):
        assert g.vectors.tobytes() == r.vectors.tobytes()
        assert g.beacon_ids.tobytes() == r.beacon_ids.tobytes()


def test_a_beacon_at_the_sensor_is_refused() -> None:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 0)
    base = world.scenario.base
    p = np.broadcast_to(base.beacon_positions[0], (1, base.beacon_ids.size, 3)).copy()
    A = np.broadcast_to(np.eye(3), (1, base.beacon_ids.size, 3, 3)).copy()
    z = np.zeros((1, base.beacon_ids.size, 2))
    with pytest.raises(SensorModelError, match="coincides with the sensor"):
        world._measure_block(p, A, z, z, 0)


def _imu_reference(world: ClosedLoopWorld, j: np.ndarray, kin: object, rows: np.ndarray,
                   d_a: np.ndarray, d_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The IMU samples through numpy (the world's IMU layer before the kernels)."""
    base = world.scenario.base
    imu = base.imu
    idx = j // world._imu_steps
    t = kin.t[rows]  # type: ignore[attr-defined]
    h = np.where(idx == 0, 0.0, world.imu_period_ns / 1e9)
    root_h = np.sqrt(h)[:, None]
    walk_a = np.cumsum(np.vstack([world._walk_a, d_a[:, 1] * imu.accel.bias_walk_sigma
                                  * root_h]), axis=0)[1:]
    walk_g = np.cumsum(np.vstack([world._walk_g, d_g[:, 1] * imu.gyro.bias_walk_sigma
                                  * root_h]), axis=0)[1:]
    b_a = imu.accel.bias_shape(t) + walk_a
    b_g = imu.gyro.bias_shape(t) + walk_g
    specific = np.einsum("mij,mj->mi", kin.A_si[rows],  # type: ignore[attr-defined]
                         kin.a_i[rows] - base.gravity)  # type: ignore[attr-defined]
    f = specific + b_a + d_a[:, 0] * imu.accel.white_sigma
    w = kin.w_si[rows] + b_g + d_g[:, 0] * imu.gyro.white_sigma  # type: ignore[attr-defined]
    return f, w


def test_compiled_imu_samples_are_the_bits_of_the_numpy_layer() -> None:
    world = ClosedLoopWorld(load_dock_scenario("dock"), 9)
    for _ in range(3):
        world.step_block(7)  # the walks away from zero, the bias shapes at t > 0
    j0 = world._j
    n = 5 * world._steps_per_epoch
    X = np.repeat(world._x[None], n + 1, axis=0)
    D = np.repeat(world._dx[None], n + 1, axis=0)
    D[:, 3:6] += np.random.default_rng(1).normal(0.0, 0.1, (n + 1, 3))  # accelerating
    kin = world._kin_rows(j0, X, D)
    rows = np.arange(world._imu_steps - j0 % world._imu_steps, n + 1, world._imu_steps)
    state_a = world._rng_acc.bit_generator.state
    state_g = world._rng_gyro.bit_generator.state
    d_a = world._rng_acc.standard_normal((rows.size, 2, 3))
    d_g = world._rng_gyro.standard_normal((rows.size, 2, 3))
    want_f, want_w = _imu_reference(world, j0 + rows, kin, rows, d_a, d_g)
    world._rng_acc.bit_generator.state = state_a  # the same draws again
    world._rng_gyro.bit_generator.state = state_g
    got = world._imu_block(j0 + rows, kin, rows)
    assert len(got) == rows.size > 3
    assert np.stack([s.accel for s in got]).tobytes() == want_f.tobytes()
    assert np.stack([s.gyro for s in got]).tobytes() == want_w.tobytes()
