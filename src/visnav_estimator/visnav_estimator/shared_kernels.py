"""Compiled pieces shared by the GLSDC and EKF kernels.

The attitude matrix of eq. 4.14 and a Cholesky factorization, written once for
:mod:`visnav_estimator.glsdc_kernels` and :mod:`visnav_estimator.ekf_kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from visnav_estimator._jit import kernel

__all__ = ["cholesky_factor", "dcm"]

FloatArray = NDArray[np.float64]


@kernel
def dcm(s0: float, s1: float, s2: float, A: FloatArray) -> None:
    """Write the attitude matrix ``A(σ)`` of eq. 4.14 (target -> sensor) into ``A`` (3, 3).

    ``A = I + (8[σ×]² − 4(1 − σᵀσ)[σ×])/(1 + σᵀσ)²``, with ``[σ×]² = σσᵀ − σᵀσ I``.
    """
    ss = s0 * s0 + s1 * s1 + s2 * s2
    den = 1.0 / ((1.0 + ss) * (1.0 + ss))
    c8 = 8.0 * den
    c4 = 4.0 * (1.0 - ss) * den
    A[0, 0] = 1.0 + c8 * (s0 * s0 - ss)
    A[0, 1] = c8 * s0 * s1 + c4 * s2
    A[0, 2] = c8 * s0 * s2 - c4 * s1
    A[1, 0] = c8 * s0 * s1 - c4 * s2
    A[1, 1] = 1.0 + c8 * (s1 * s1 - ss)
    A[1, 2] = c8 * s1 * s2 + c4 * s0
    A[2, 0] = c8 * s0 * s2 + c4 * s1
    A[2, 1] = c8 * s1 * s2 - c4 * s0
    A[2, 2] = 1.0 + c8 * (s2 * s2 - ss)


@kernel
def cholesky_factor(S: FloatArray, L: FloatArray) -> bool:
    """Write the Cholesky factor of a symmetric positive definite ``S`` (n, n) into ``L``.

    ``S = L Lᵀ``: the lower triangle and diagonal of ``L`` are written, its upper
    triangle is left as it is, and only the lower triangle of ``S`` is read. Returns
    False (``L`` partly written) when a pivot is not positive (or NaN): ``S`` is then not
    numerically positive definite.
    """
    n = S.shape[0]
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        ljj = math.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            v = S[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / ljj
    return True
