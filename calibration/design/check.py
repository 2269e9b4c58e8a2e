"""Check poses: a handful of contacts chosen for their sensitivity to the offsets.

A check measures how far the active offsets are off, from a few contacts
(fewer than the six unknowns, so no solve): each contact's distance from its
plate with the active version is the measurement. The poses are chosen once
per robot by a Bayesian D-optimal greedy: with the prior information
``I / prior_std^2`` of the offsets, each step adds the candidate that most
increases ``log det(I / prior_std^2 + J^T J / sigma^2)`` (J: the contacts'
offset rows [m/rad]). Unlike the solve's design this works for any count, and
it spreads the contacts over the offsets' directions: a drift of any joint
shows in some contact.
"""

from __future__ import annotations

import numpy as np

from calibration.design.sampler import ContactPoses
from calibration.errors import InputError
from calibration.identify.problem import Problem
from calibration.io.setup import CellSetup

N_OFFSETS = 6
# Offsets a check looks for [rad]: drift of a few mrad.
PRIOR_STD_RAD = 0.005


def choose_check_poses(
    setup: CellSetup,
    candidates: ContactPoses,
    n: int,
    *,
    sigma_m: float,
    prior_std_rad: float = PRIOR_STD_RAD,
) -> np.ndarray:
    """Return the indices (n,) into ``candidates`` of the check poses, in the order chosen.

    Parameters
    ----------
    sigma_m : float
        Noise of one contact's distance from its plate [m].
    """
    if n < 1:
        raise InputError("check count", f"must be at least 1, got {n}")
    if n > len(candidates):
        raise InputError("check count", f"{n} poses asked, {len(candidates)} candidates")
    if not (sigma_m > 0 and prior_std_rad > 0):
        raise ValueError("sigma_m and prior_std_rad must be positive")
    _, jac, _ = Problem.at_poses(setup, candidates.plate_index, candidates.q).nominal()
    rows = jac[:, :N_OFFSETS] / sigma_m
    info = np.eye(N_OFFSETS) / prior_std_rad**2
    chosen: list[int] = []
    free = np.ones(len(rows), dtype=bool)
    for _ in range(n):
        # det(A + r r^T) = det(A) (1 + r^T A^-1 r): maximise the quadratic form.
        gain = np.einsum("ij,jk,ik->i", rows, np.linalg.inv(info), rows)
        gain[~free] = -np.inf
        best = int(np.argmax(gain))
        chosen.append(best)
        free[best] = False
        info = info + np.outer(rows[best], rows[best])
    return np.array(chosen, dtype=int)
