"""Compiled per-block layers of the closed-loop world's measurements (numba, float64).

The closed-loop world measures a block of epochs (E epochs × N beacons, each beacon from
the pose of its own multiplexing slot) through the open-loop layers of
:mod:`visnav_sim.sensor`, :mod:`visnav_sim.energy` and :mod:`visnav_sim.psd`, and its IMU
samples through the Table 6 error model. Written
with numpy, that is about a hundred small array operations per block, which cost far
more than their arithmetic; these kernels do the elementwise parts in one pass each,
with the very operations of those layers in the same order (IEEE-754 ``+ − × ÷ √``,
``min``/``max``, no ``fastmath``), so the results are the same bits. The parts whose
bits belong to numpy's own loops (the rotations by ``einsum``, the PSD map's matrix
products and transcendental functions) stay numpy calls between the kernels.

Public API::

    beacon_geometry(p (E, N, 3), beacons (N, 3)) -> (r, d (E, N, 3), rng (E, N))
        # r = (beacon − sensor) / range, d = sensor − beacon
    select_measured(b, Ad (E, N, 3), rng, allowed (E, N), d, axes (N, 3),
                    n_los (E, N, 2), n_psd (E, N, 2), par (MEASURE_PAR,))
        -> (count (E,), index (K,), vectors (K, 3), sigma, level, yz (K, 2),
            radius (K, 1), voltage_sigma, n_psd (K, 2))
    psd_distort(yz, radius, atan2(radius, f), f, kappa, fy, fs2, k1, k2, centre (R, 2),
                2 w² (R,)) -> (u (K, 2), envelope exponents (K, R))
    finish_voltages(u @ mix_t, exp(exponents), sin(u @ k_t + phase), amp, at_zero, on_y,
                    on_z, offset, voltage_sigma, n_psd) -> (v_y, v_z)
    imu_walks(h (M,), d_a, d_g (M, 2, 3), walk_a, walk_g, σ_walk_a, σ_walk_g (3,))
        -> (walk_a, walk_g (M, 3))                       # the IMU's bias random walks
    imu_measure(A_SI (a − g), ω_SI, shape_a, shape_g, walk_a, walk_g (M, 3), d_a, d_g,
                σ_white_a, σ_white_g) -> (f, ω (M, 3))

``par`` (:data:`MEASURE_PAR` floats, see the ``M_*`` offsets): focal length, cos of the
field-of-view half-angle, the energy settings, the image-noise model, the PSD's voltage
noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
F = TypeVar("F", bound=Callable[..., Any])

__all__ = [
    "MEASURE_PAR",
    "beacon_geometry",
    "finish_voltages",
    "imu_measure",
    "imu_walks",
    "psd_distort",
    "select_measured",
    "warm_up",
]

# Offsets into par.
(M_F, M_COS_FOV, M_EMISSION, M_INCIDENCE, M_SAT_RANGE, M_TARGET, M_MIN_POWER, M_AMBIENT,
 M_THRESHOLD, M_NOISE_QUAD, M_SIGMA_IMAGE, M_C0, M_C1, M_C2, M_FY, M_FS2, M_SIGMA_CENTER,
 M_EDGE) = range(18)
MEASURE_PAR = 18


def _kernel(fn: F) -> F:
    return cast(F, numba.njit(cache=True, nogil=True)(fn))


@_kernel
def beacon_geometry(p: FloatArray, beacons: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                  FloatArray]:
    """Unit vectors sensor → beacon ``r``, beacon → sensor ``d`` and the ranges.

    As :func:`visnav_sim.sensor.ideal_los_dcm` (``R = r_i − p``, ``R / |R|``) and
    :func:`visnav_sim.energy.geometric_gain` (``d = p − r_i``) take them; a zero range
    gives ``r = 0`` (the caller refuses ranges under 1e-9 m, as those layers do).
    """
    E, N = p.shape[0], p.shape[1]
    r = np.empty((E, N, 3))
    d = np.empty((E, N, 3))
    rng = np.empty((E, N))
    for e in range(E):
        for i in range(N):
            R0 = beacons[i, 0] - p[e, i, 0]
            R1 = beacons[i, 1] - p[e, i, 1]
            R2 = beacons[i, 2] - p[e, i, 2]
            n = math.sqrt(R0 * R0 + R1 * R1 + R2 * R2)
            rng[e, i] = n
            if n > 0.0:  # else the caller refuses the block (a beacon at the sensor)
                r[e, i, 0], r[e, i, 1], r[e, i, 2] = R0 / n, R1 / n, R2 / n
            else:
                r[e, i, 0], r[e, i, 1], r[e, i, 2] = 0.0, 0.0, 0.0
            d[e, i, 0] = p[e, i, 0] - beacons[i, 0]
            d[e, i, 1] = p[e, i, 1] - beacons[i, 1]
            d[e, i, 2] = p[e, i, 2] - beacons[i, 2]
    return r, d, rng


@_kernel
def _power(x: float, m: float) -> float:
    """``x ** m`` as numpy's array power takes a scalar exponent (1 and 2 exactly)."""
    if m == 1.0:
        return x
    if m == 2.0:
        return x * x
    return float(x ** m)


@_kernel
def select_measured(
    b: FloatArray, Ad: FloatArray, rng: FloatArray, allowed: BoolArray, d: FloatArray,
    axes: FloatArray, n_los: FloatArray, n_psd: FloatArray, par: FloatArray,
) -> tuple[IntArray, IntArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
           FloatArray, FloatArray]:
    """The measured beacons of a block, epoch after epoch in beacon order.

    ``b`` are the ideal unit LOS (``A r``), ``Ad`` the rotated ``A d``; the field of view
    and image points (:mod:`visnav_sim.sensor`), the gain, the ideal power, the signal,
    level and saturation (:mod:`visnav_sim.energy`), the detection, the calibrated-LOS
    sigma with the shot-noise factor, the noisy unit vectors
    (:func:`visnav_sim.sensor.add_los_noise`), the image points and their radii (K, 1),
    and the PSD voltage sigma (:meth:`visnav_sim.psd.TrueDistortion.voltage_sigma`)
    times the same factor.
    """
    E, N = b.shape[0], b.shape[1]
    f = par[M_F]
    cap = E * N
    count = np.zeros(E, dtype=np.int64)
    index = np.empty(cap, dtype=np.int64)
    vec = np.empty((cap, 3))
    sigma = np.empty(cap)
    level = np.empty(cap)
    yz = np.empty((cap, 2))
    vsig = np.empty(cap)
    npsd = np.empty((cap, 2))
    rad = np.empty((cap, 1))
    k = 0
    for e in range(E):
        for i in range(N):
            b0, b1, b2 = b[e, i, 0], b[e, i, 1], b[e, i, 2]
            nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
            fov = b0 >= par[M_COS_FOV] * nb
            if not (fov and allowed[e, i]):
                continue
            R = rng[e, i]
            cos_e = (d[e, i, 0] * axes[i, 0] + d[e, i, 1] * axes[i, 1]
                     + d[e, i, 2] * axes[i, 2]) / R
            cos_e = max(cos_e, 0.0)
            cos_i = max(-Ad[e, i, 0] / R, 0.0)
            q = par[M_SAT_RANGE] / R
            gain = (_power(cos_e, par[M_EMISSION]) * _power(cos_i, par[M_INCIDENCE])
                    * (q * q))
            power = par[M_TARGET] / gain if gain > 0.0 else 1.0
            power = min(max(power, par[M_MIN_POWER]), 1.0)
            signal = power * gain
            total = signal + par[M_AMBIENT]
            if not (signal >= par[M_THRESHOLD]) or total >= 1.0:
                continue
            y = -f * b1 / b0
            z = -f * b2 / b0
            index[k] = i
            level[k] = min(total, 1.0)
            yz[k, 0], yz[k, 1] = y, z
            rr = math.sqrt(y * y + z * z)
            rad[k, 0] = rr
            if par[M_NOISE_QUAD] == 1.0:
                s0 = (par[M_C0] + par[M_C1] * rr + par[M_C2] * rr * rr) / f
            else:
                s0 = par[M_SIGMA_IMAGE] / f
            snr = max(math.sqrt(par[M_TARGET] / max(signal, 1e-300)), 1.0)
            s = s0 * snr
            sigma[k] = s
            # tangent basis: e1 = ref × b / |ref × b|, e2 = b × e1
            if abs(b2) < 0.9:
                a0, a1, a2 = 0.0, 0.0, 1.0
            else:
                a0, a1, a2 = 0.0, 1.0, 0.0
            u0 = a1 * b2 - a2 * b1
            u1 = a2 * b0 - a0 * b2
            u2 = a0 * b1 - a1 * b0
            nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            u0, u1, u2 = u0 / nu, u1 / nu, u2 / nu
            w0 = b1 * u2 - b2 * u1
            w1 = b2 * u0 - b0 * u2
            w2 = b0 * u1 - b1 * u0
            n1, n2 = n_los[e, i, 0], n_los[e, i, 1]
            o0 = b0 + s * (n1 * u0 + n2 * w0)
            o1 = b1 + s * (n1 * u1 + n2 * w1)
            o2 = b2 + s * (n1 * u2 + n2 * w2)
            no = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
            vec[k, 0], vec[k, 1], vec[k, 2] = o0 / no, o1 / no, o2 / no
            v0, v1 = y / par[M_FY], z / par[M_FY]
            rho2 = (v0 * v0 + v1 * v1) / par[M_FS2]
            vsig[k] = par[M_SIGMA_CENTER] * (1.0 + par[M_EDGE] * rho2) * snr
            npsd[k, 0], npsd[k, 1] = n_psd[e, i, 0], n_psd[e, i, 1]
            count[e] += 1
            k += 1
    return (count, index[:k].copy(), vec[:k].copy(), sigma[:k].copy(), level[:k].copy(),
            yz[:k].copy(), rad[:k].copy(), vsig[:k].copy(), npsd[:k].copy())


@_kernel
def psd_distort(
    yz: FloatArray, rad: FloatArray, theta: FloatArray, f: float, kappa: float, fy: float,
    fs2: float, k1: float, k2: float, centre: FloatArray, w2x2: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The PSD map's lens and radial steps (:meth:`visnav_sim.psd.TrueDistortion.lens`,
    ``voltages``) of image points yz (K, 2), their radii (K, 1) and ``θ = atan2(r, f)``
    (K, 1): the distorted voltages ``u`` (K, 2), and the exponents of the ripples'
    envelopes ``−|u − c|² / (2 w²)`` (K, R)."""
    K, R = yz.shape[0], centre.shape[0]
    u = np.empty((K, 2))
    x = np.empty((K, R))
    for k in range(K):
        r = rad[k, 0]
        ratio = (1.0 - kappa) + kappa * theta[k, 0] * f / r if r > 0.0 else 1.0
        u0 = yz[k, 0] * ratio / fy
        u1 = yz[k, 1] * ratio / fy
        rho2 = (u0 * u0 + u1 * u1) / fs2
        g = 1.0 + k1 * rho2 + k2 * rho2 * rho2
        u0, u1 = u0 * g, u1 * g
        u[k, 0], u[k, 1] = u0, u1
        for j in range(R):
            c0, c1 = u0 - centre[j, 0], u1 - centre[j, 1]
            x[k, j] = -(c0 * c0 + c1 * c1) / w2x2[j]
    return u, x


@_kernel
def finish_voltages(
    mixed: FloatArray, env: FloatArray, sin_phase: FloatArray, amp: FloatArray,
    at_zero: FloatArray, on_y: FloatArray, on_z: FloatArray, offset: FloatArray,
    vsig: FloatArray, npsd: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The measured normalized voltages: the mixed voltages (K, 2) plus the ripples
    ``amp (E sin φ − E₀ sin φ₀)`` on their axes, the offset, the noise ``σ_v n``,
    clipped to [−1, 1]."""
    K, R = mixed.shape[0], amp.shape[0]
    v_y = np.empty(K)
    v_z = np.empty(K)
    for k in range(K):
        a, b = mixed[k, 0], mixed[k, 1]
        if R > 0:
            sy = 0.0
            sz = 0.0
            for j in range(R):
                t = amp[j] * (env[k, j] * sin_phase[k, j] - at_zero[j])
                ty, tz = t * on_y[j], t * on_z[j]
                sy = ty if j == 0 else sy + ty
                sz = tz if j == 0 else sz + tz
            a, b = a + sy, b + sz
        a, b = a + offset[0], b + offset[1]
        v_y[k] = min(max(a + vsig[k] * npsd[k, 0], -1.0), 1.0)
        v_z[k] = min(max(b + vsig[k] * npsd[k, 1], -1.0), 1.0)
    return v_y, v_z


@_kernel
def imu_walks(
    h: FloatArray, d_a: FloatArray, d_g: FloatArray, walk_a: FloatArray, walk_g: FloatArray,
    walk_sigma_a: FloatArray, walk_sigma_g: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The bias random walks at M IMU samples (:meth:`ClosedLoopWorld._imu_block`): from
    ``walk_a``, ``walk_g`` (3,), each sample adds ``d[:, 1] σ_walk √h`` (its interval
    h s, draws d (M, 2, 3)), accumulated in order as ``np.cumsum``."""
    M = h.shape[0]
    wa = np.empty((M, 3))
    wg = np.empty((M, 3))
    a0, a1, a2 = walk_a[0], walk_a[1], walk_a[2]
    g0, g1, g2 = walk_g[0], walk_g[1], walk_g[2]
    for m in range(M):
        r = math.sqrt(h[m])
        a0 += d_a[m, 1, 0] * walk_sigma_a[0] * r
        a1 += d_a[m, 1, 1] * walk_sigma_a[1] * r
        a2 += d_a[m, 1, 2] * walk_sigma_a[2] * r
        g0 += d_g[m, 1, 0] * walk_sigma_g[0] * r
        g1 += d_g[m, 1, 1] * walk_sigma_g[1] * r
        g2 += d_g[m, 1, 2] * walk_sigma_g[2] * r
        wa[m, 0], wa[m, 1], wa[m, 2] = a0, a1, a2
        wg[m, 0], wg[m, 1], wg[m, 2] = g0, g1, g2
    return wa, wg


@_kernel
def imu_measure(
    specific: FloatArray, rate: FloatArray, shape_a: FloatArray, shape_g: FloatArray,
    walk_a: FloatArray, walk_g: FloatArray, d_a: FloatArray, d_g: FloatArray,
    white_a: FloatArray, white_g: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """The IMU's measurements (M, 3) each: ``f = A_SI (a − g) + (shape + walk) + d σ_w``
    and ``ω = ω_SI + (shape + walk) + d σ_w`` (the white draws ``d[:, 0]``)."""
    M = specific.shape[0]
    f = np.empty((M, 3))
    w = np.empty((M, 3))
    for m in range(M):
        for c in range(3):
            f[m, c] = specific[m, c] + (shape_a[m, c] + walk_a[m, c]) + d_a[m, 0, c] * white_a[c]
            w[m, c] = rate[m, c] + (shape_g[m, c] + walk_g[m, c]) + d_g[m, 0, c] * white_g[c]
    return f, w


def warm_up() -> None:
    """Compile, or load from the on-disk cache, the kernels (a block of one beacon)."""
    p = np.zeros((1, 1, 3))
    beacons = np.array([[1.0, 0.0, 0.0]])
    r, d, rng = beacon_geometry(p, beacons)
    select_measured(r, -r, rng, np.ones((1, 1), dtype=np.bool_), d, beacons,
                    np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), np.zeros(MEASURE_PAR))
    u, x = psd_distort(np.zeros((1, 2)), np.zeros((1, 1)), np.zeros((1, 1)), 1.0, 0.0, 1.0,
                       1.0, 0.0, 0.0, np.zeros((1, 2)), np.ones(1))
    z1 = np.zeros(1)
    finish_voltages(u, x, x, z1, z1, z1, z1, np.zeros(2), z1, np.zeros((1, 2)))
    z3, d = np.zeros(3), np.zeros((1, 2, 3))
    wa, wg = imu_walks(z1, d, d, z3, z3, z3, z3)
    imu_measure(wa, wg, wa, wg, wa, wg, d, d, z3, z3)
