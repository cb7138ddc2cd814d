"""Ahead-of-use compilation of the estimator's numerical kernels (numba).

The per-epoch arithmetic of GLSDC and the two EKFs (6×6 to 15×15 matrices, 8 beacons)
costs far more in interpreter dispatch than in floating point when written with numpy
calls; compiled, an epoch costs microseconds. The kernels are plain Python functions on
float64 arrays and scalars, compiled by :func:`kernel` on first call and cached on disk
(``__pycache__`` next to the source, or ``NUMBA_CACHE_DIR``), so a process after the first
loads machine code instead of compiling.

The kernels are compiled without ``fastmath``: results are IEEE-754 double precision,
the same in the live node and the offline tool, run after run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import numba

__all__ = ["kernel"]

F = TypeVar("F", bound=Callable[..., object])


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba in nopython mode (cached, GIL released), keeping its type."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
