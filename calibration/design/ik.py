"""Inverse kinematics of the probe: batched damped least squares, and stand-off configurations.

Pure functions of the nominal model. :func:`solve_ik` reaches probe-centre
targets with given flange orientations (the sampler's contact poses, the
emulator's straight-line paths); :func:`standoff_joints` backs a contact pose
off along its approach direction with the same orientation (where the probing
procedure starts its approach and where it retracts to).
"""

from __future__ import annotations

import numpy as np

from calibration.errors import IKFailed
from calibration.io.setup import CellSetup
from calibration.models.kinematics import check_joints, tcp_pose_jacobian

IK_TOLERANCE = 1e-12  # [m] and [rad]
# The probing procedure's default distances from the calibration plane [m]
# (calibration.probing.procedure.ProbingConfig): where the approach starts and where the
# probe retracts to between poses. The sampler keeps only poses that have both.
DEFAULT_STANDOFF = 0.015
DEFAULT_CLEARANCE = 0.05
STANDOFF_ITERATIONS = 30  # from a contact pose a few cm away: a handful of steps suffice


def _orientation_error(rot: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Return the small-angle rotation (n, 3) that takes ``rot`` to ``target``."""
    return 0.5 * np.sum(np.cross(rot, target, axisa=1, axisb=1, axisc=1), axis=2)


def solve_ik(
    setup: CellSetup,
    tcp_target: np.ndarray,
    flange_rot_target: np.ndarray,
    q_seed: np.ndarray,
    iterations: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """Return joint angles (n, 6) reaching each TCP target and a bool ``converged`` (n,).

    Parameters
    ----------
    tcp_target : ndarray, shape (n, 3)
        Probe-centre targets, base frame [m].
    flange_rot_target : ndarray, shape (n, 3, 3)
        Flange orientations in the base frame.
    q_seed : ndarray, shape (n, 6)
        Starting joint angles [rad].
    """
    robot, tcp = setup.robot, setup.probe.tcp_in_flange
    q = q_seed.copy()
    error = np.full(len(q), np.inf)
    active = np.arange(len(q))  # rows still iterating: neither converged nor given up
    for iteration in range(iterations):
        pos, rot, jac = tcp_pose_jacobian(robot, q[active], tcp)
        err = np.concatenate(
            [tcp_target[active] - pos, _orientation_error(rot, flange_rot_target[active])], 1
        )
        norm = np.max(np.abs(err), axis=1)
        error[active] = norm
        # Converged rows stop; after 30 iterations so do rows still far off (a bad seed).
        going = (norm >= IK_TOLERANCE) & ((iteration < 30) | (norm < 1e-3))
        if not np.any(going):
            break
        active, err, jac, norm = active[going], err[going], jac[going], norm[going]
        damping = np.minimum(norm, 1e-2)[:, None, None] ** 2
        jjt = jac @ jac.transpose(0, 2, 1) + damping * np.eye(6)
        step = (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, err[..., None]))[..., 0]
        # Limit the step so that a far seed cannot spin a joint many turns.
        q[active] += np.clip(step, -0.5, 0.5)
    q = (q + np.pi) % (2 * np.pi) - np.pi
    return q, error < 1e-10


def standoff_solutions(
    setup: CellSetup, q_contact: np.ndarray, approach: np.ndarray, distance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Return stand-off model angles (n, 6) and a bool ``reached`` (n,) per contact pose.

    The TCP ``distance`` [m] back along ``-approach`` (n, 3, unit), the
    orientation the contact pose's; the solution is the branch next to
    ``q_contact`` (n, 6) [rad], unwrapped onto it. Rows not ``reached`` hold
    the last iterate.
    """
    q_contact = check_joints(q_contact, "q_contact")
    tcp, rot, _ = tcp_pose_jacobian(setup.robot, q_contact, setup.probe.tcp_in_flange)
    target = tcp - distance * np.asarray(approach, dtype=float)
    q, converged = solve_ik(setup, target, rot, q_contact, iterations=STANDOFF_ITERATIONS)
    q = q_contact + (q - q_contact + np.pi) % (2 * np.pi) - np.pi
    return q, converged & setup.robot.within_limits(q)


def standoff_joints(
    setup: CellSetup, q_contact: np.ndarray, approach: np.ndarray, distance: float
) -> np.ndarray:
    """Return model angles (n, 6) with the TCP ``distance`` [m] back along ``-approach``.

    See :func:`standoff_solutions`; this one insists on every row.

    Raises
    ------
    IKFailed
        When a stand-off cannot be reached from its contact pose.
    """
    q, reached = standoff_solutions(setup, q_contact, approach, distance)
    if not np.all(reached):
        bad = np.flatnonzero(~reached)
        raise IKFailed(f"no stand-off {distance * 1e3:.0f} mm above poses {bad.tolist()}")
    return q
