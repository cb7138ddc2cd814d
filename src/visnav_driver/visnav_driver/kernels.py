"""Ahead-of-use compilation of the driver's numba kernels (the calibration maps).

The Chebyshev rows (:mod:`visnav_driver.calibration.chebyshev`) and the local map's
point-by-point blend (:mod:`visnav_driver.calibration.local`) are compiled with
``cache=True``: the machine code is kept in ``__pycache__`` next to the sources. The
package's build step (``colcon build``, ``make setup``) calls :func:`warm_up`, so a
fresh install already holds it and ``driver_node`` loads it instead of compiling at
its first configure.

:func:`warm_up` goes through the models' public ``apply``/``line_of_sight`` with
the same argument kinds a node passes (an ``(N, 2)`` float64 array, and its column
views inside ``apply``), so the signatures compiled are the ones used.
"""

from __future__ import annotations

import numpy as np

from visnav_driver.calibration import (
    ChebyshevCalibration,
    LocalCalibration,
    TwoStepCalibration,
    VoltageDomain,
)
from visnav_driver.calibration.chebyshev import n_terms

__all__ = ["warm_up"]


def warm_up() -> None:
    """Compile, or load from the on-disk cache, every numba kernel of the driver."""
    domain = VoltageDomain((-1.0, -1.0), (1.0, 1.0))
    order = 2
    global_map = ChebyshevCalibration(
        0.01, order, domain, np.zeros((n_terms(order), 2))
    )
    grid = (1, 1)
    local_map = LocalCalibration(
        0.01,
        domain,
        grid,
        1,
        np.zeros((grid[0] + 1, grid[1] + 1, n_terms(1), 2)),
        np.ones((grid[0] + 1, grid[1] + 1), dtype=bool),
        np.ones(grid, dtype=bool),
    )
    v = np.zeros((3, 2))
    for model in (global_map, local_map, TwoStepCalibration(global_map, local_map)):
        model.apply(v)
        model.line_of_sight(v)
