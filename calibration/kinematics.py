"""Batched forward kinematics and Jacobians over ``(n, 6)`` joint arrays.

No per-sample Python loop: each joint is one batched 4x4 product over all
configurations. Pinocchio (``RobotModel.pinocchio_model``) is the oracle these
are tested against. Because an offset adds to the joint angle, the derivative
of a point with respect to the offsets is the position Jacobian at
``q_read + offsets``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.robots import N_JOINTS, RobotModel


@dataclass(frozen=True, eq=False)
class ChainState:
    """Frames along the chain for a batch of configurations (base frame, m)."""

    flange2base: np.ndarray  # (n, 4, 4) flange pose in the base frame
    axes: np.ndarray  # (n, 6, 3) joint axes in the base frame
    origins: np.ndarray  # (n, 6, 3) a point on each joint axis, base frame [m]

    def point(self, point_in_flange: np.ndarray) -> np.ndarray:
        """Return a flange-fixed point in the base frame, shape (n, 3) [m]."""
        return self.flange2base[:, :3, 3] + self.flange2base[:, :3, :3] @ point_in_flange


def check_joints(q: np.ndarray, name: str = "q") -> np.ndarray:
    """Return ``q`` as a float array of shape (n, 6), or raise ``ValueError``."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        raise ValueError(f"{name} must have shape (n, 6), got {q.shape}")
    return q


def chain_state(model: RobotModel, q: np.ndarray) -> ChainState:
    """Return the joint axes, joint origins and flange pose for each row of ``q``.

    Parameters
    ----------
    model : RobotModel
    q : ndarray, shape (n, 6)
        Model joint angles [rad] (readings plus offsets).
    """
    q = check_joints(q)
    n = q.shape[0]
    chain = model._z_chain
    following = chain[1:]  # (6, 4, 4): placement after each joint
    sin, cos = np.sin(q)[:, :, None], np.cos(q)[:, :, None]
    # step[:, i] = Rz(q_i) @ following[i], built for all joints at once.
    step = np.empty((n, N_JOINTS, 4, 4))
    step[:, :, 0] = cos * following[:, 0] - sin * following[:, 1]
    step[:, :, 1] = sin * following[:, 0] + cos * following[:, 1]
    step[:, :, 2:] = following[:, 2:]
    axes = np.empty((n, N_JOINTS, 3))
    origins = np.empty((n, N_JOINTS, 3))
    frame2base = np.broadcast_to(chain[0], (n, 4, 4))
    for i in range(N_JOINTS):
        axes[:, i] = frame2base[:, :3, 2]
        origins[:, i] = frame2base[:, :3, 3]
        frame2base = frame2base @ step[:, i]
    return ChainState(flange2base=frame2base, axes=axes, origins=origins)


def point_jacobian(state: ChainState, point_in_base: np.ndarray) -> np.ndarray:
    """Return d(point)/d(q), shape (n, 3, 6) [m/rad], for a point fixed to the flange."""
    lever = point_in_base[:, None, :] - state.origins  # (n, 6, 3)
    return np.cross(state.axes, lever).transpose(0, 2, 1)


def tcp_positions(model: RobotModel, q: np.ndarray, tcp_in_flange: np.ndarray) -> np.ndarray:
    """Return the TCP in the base frame, shape (n, 3) [m], for ``q`` of shape (n, 6)."""
    return chain_state(model, q).point(np.asarray(tcp_in_flange, float))


def tcp_position_jacobian(
    model: RobotModel, q: np.ndarray, tcp_in_flange: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return the TCP positions (n, 3) [m] and their Jacobians (n, 3, 6) [m/rad].

    Parameters
    ----------
    q : ndarray, shape (n, 6)
        Model joint angles [rad].
    tcp_in_flange : ndarray, shape (3,)
        Probe-centre position in the flange frame [m].
    """
    state = chain_state(model, q)
    tcp = state.point(np.asarray(tcp_in_flange, float))
    return tcp, point_jacobian(state, tcp)


def tcp_along_normals(
    model: RobotModel, q: np.ndarray, tcp_in_flange: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return the TCP (n, 3) [m] and ``normal . dTCP/dq`` per row, shape (n, 6) [m/rad].

    The solver's inner kernel: the derivative of each contact's height above
    its plane, without forming the full (n, 3, 6) Jacobian.

    Parameters
    ----------
    q : ndarray, shape (n, 6)
        Model joint angles [rad].
    normals : ndarray, shape (n, 3)
        Unit plane normal of each row's plate, base frame.
    """
    state = chain_state(model, q)
    tcp = state.point(np.asarray(tcp_in_flange, float))
    lever = tcp[:, None, :] - state.origins
    # normal . (axis x lever) = axis . (lever x normal)
    nx, ny, nz = normals[:, None, 0], normals[:, None, 1], normals[:, None, 2]
    lx, ly, lz = lever[..., 0], lever[..., 1], lever[..., 2]
    axes = state.axes
    rows = (
        axes[..., 0] * (ly * nz - lz * ny)
        + axes[..., 1] * (lz * nx - lx * nz)
        + axes[..., 2] * (lx * ny - ly * nx)
    )
    return tcp, rows


def tcp_pose_jacobian(
    model: RobotModel, q: np.ndarray, tcp_in_flange: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the TCP position (n, 3), the flange rotation (n, 3, 3) and the 6x6 Jacobian.

    The Jacobian, shape (n, 6, 6), stacks the TCP linear velocity over the
    angular velocity, both in the base frame, per unit joint rate.
    """
    state = chain_state(model, q)
    tcp = state.point(np.asarray(tcp_in_flange, float))
    jac = np.empty((tcp.shape[0], 6, N_JOINTS))
    jac[:, :3] = point_jacobian(state, tcp)
    jac[:, 3:] = state.axes.transpose(0, 2, 1)
    return tcp, state.flange2base[:, :3, :3], jac
