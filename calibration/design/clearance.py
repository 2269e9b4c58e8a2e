"""Whether arm points stay clear of the plates: one check for poses and for paths.

A plate is an obstacle as a slab: its extent plus a margin, from its surface
down. Points are joint origins, link midpoints, the flange and the probe tip,
each with its own margin.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibration.io.setup import CellSetup
from calibration.models.kinematics import ChainState

ARM_MARGIN = 0.05  # [m] joint origins and link midpoints
FLANGE_MARGIN = 0.02  # [m]
TIP_MARGIN = 0.005  # [m] the probe tip beyond its radius


def arm_points(state: ChainState) -> list[tuple[np.ndarray, float]]:
    """Return the arm's check points with their margins: arrays (n, k, 3) [m] and [m]."""
    origins = state.origins
    mids = 0.5 * (origins[:, 1:] + origins[:, :-1])
    flange = state.flange2base[:, None, :3, 3]
    return [(origins, ARM_MARGIN), (mids, ARM_MARGIN), (flange, FLANGE_MARGIN)]


def clear_of_plates(setup: CellSetup, checks: Sequence[tuple[np.ndarray, float]]) -> np.ndarray:
    """Return a bool per configuration (n,): no check point is inside a plate's slab.

    Parameters
    ----------
    checks : sequence of (points, margin)
        ``points`` of shape (n, k, 3) in the base frame [m], each group with
        its margin [m].
    """
    n = len(checks[0][0])
    ok = np.ones(n, dtype=bool)
    for plate in setup.plates:
        u, v = plate.axes()
        for points, margin in checks:
            rel = points - plate.point
            over = (np.abs(rel @ u) < plate.size[0] / 2 + margin) & (
                np.abs(rel @ v) < plate.size[1] / 2 + margin
            )
            ok &= ~np.any(over & (rel @ plate.normal < margin), axis=1)
    return ok
