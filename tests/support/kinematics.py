"""Kinematic models with known errors for the export and calibration tests."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from calibration.models.frames import placements
from calibration.models.robots import DHTable, RobotModel, from_dh


def dh_frame_errors(nominal: RobotModel, deltas: np.ndarray) -> tuple[RobotModel, np.ndarray]:
    """Return the DH model with ``deltas`` (4, 6: theta, a, d, alpha) and its frame errors.

    Each frame error row is the log of the nominal placement's inverse times
    the perturbed one, so the nominal with those errors is the perturbed table.
    """
    table = nominal.dh
    assert table is not None
    perturbed = from_dh(
        "perturbed",
        DHTable(
            d=table.d + deltas[2],
            a=table.a + deltas[1],
            alpha=table.alpha + deltas[3],
            theta=deltas[0],
        ),
        nominal.lower,
        nominal.upper,
        nominal.joint_names,
    )
    rows = [
        pin.log6(pin.SE3(np.linalg.inv(p) @ c)).vector
        for p, c in zip(placements(nominal), placements(perturbed), strict=True)
    ]
    return perturbed, np.array(rows)
