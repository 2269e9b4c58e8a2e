"""Errors of an arm's fixed placements: the whole geometric model beyond joint offsets.

A serial arm has seven fixed placements: the base to joint 1, joint i to joint
i+1 (five of them) and joint 6 to the flange (``RobotModel.joint_in_parent``
then ``RobotModel.flange_in_last``). A real arm's placements differ from the
nominal table by a small rigid motion each. Its error is a row
``[dx, dy, dz, rx, ry, rz]`` (m, rad), a twist in the placement's own frame,
post-multiplied onto the nominal placement::

    T = T_nominal * exp(error)

with ``exp`` the SE(3) exponential (Pinocchio's ``exp6``: the linear part is
the twist's, not the translation's, which differ at second order). Row 0 is
the base's, row 6 the flange's. With every joint turning about its local z (a
DH model), the ``rz`` of rows 0-5 turns the next joint's zero: it adds to that
joint's offset, which is how the identification treats it (a gauge).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin

from calibration.models.robots import N_JOINTS, RobotModel

N_PLACEMENTS = N_JOINTS + 1  # base to joint 1, five links, joint 6 to flange
TWIST = 6  # [dx, dy, dz, rx, ry, rz] per placement


def check_frame_errors(errors: np.ndarray | list, name: str = "frame_errors") -> np.ndarray:
    """Return ``errors`` as a finite float array of shape (7, 6), or raise ``ValueError``."""
    array = np.asarray(errors, dtype=float)
    if array.shape != (N_PLACEMENTS, TWIST) or not np.all(np.isfinite(array)):
        raise ValueError(
            f"{name} must be {N_PLACEMENTS} rows of {TWIST} finite numbers "
            f"[dx, dy, dz, rx, ry, rz] (m, rad), got shape {array.shape}"
        )
    return array


def twist_transform(twist: np.ndarray) -> np.ndarray:
    """Return ``exp(twist)``, shape (4, 4), of a twist ``[dx, dy, dz, rx, ry, rz]`` (m, rad)."""
    twist = np.asarray(twist, dtype=float)
    motion = pin.Motion(twist[:3], twist[3:])
    return np.asarray(pin.exp6(motion).homogeneous)


def placements(model: RobotModel) -> np.ndarray:
    """Return the model's seven fixed placements, shape (7, 4, 4): six joints, the flange."""
    return np.concatenate([model.joint_in_parent, model.flange_in_last[None]], axis=0)


def with_frame_errors(model: RobotModel, errors: np.ndarray) -> RobotModel:
    """Return ``model`` with every placement post-multiplied by the exp of its error row.

    ``errors``: shape (7, 6), see the module docstring. Zero errors return an
    equal model (the same placements; the DH table is dropped whenever any
    error is not zero, since the model is then no longer that table).
    """
    errors = check_frame_errors(errors)
    if not np.any(errors):
        return model
    moved = np.array(
        [p @ twist_transform(e) for p, e in zip(placements(model), errors, strict=True)]
    )
    return replace(
        model,
        joint_in_parent=moved[:N_JOINTS],
        flange_in_last=moved[N_JOINTS],
        dh=None,
    )
