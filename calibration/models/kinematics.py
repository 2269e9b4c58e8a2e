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

from calibration.models.frames import twist_transform
from calibration.models.robots import N_JOINTS, RobotModel


@dataclass(frozen=True, eq=False)
class ChainState:
    """Frames along the chain for a batch of configurations (base frame, m).

    Stored with the batch axis last (contiguous per component), which keeps
    numpy's inner loops long; the properties give the usual batch-first views.
    """

    frames_last: np.ndarray  # (4, 4, n) flange pose in the base frame
    axes_last: np.ndarray  # (6, 3, n) joint axes in the base frame
    origins_last: np.ndarray  # (6, 3, n) a point on each joint axis [m]

    @property
    def flange2base(self) -> np.ndarray:
        """Flange poses in the base frame, shape (n, 4, 4) [m]."""
        return self.frames_last.transpose(2, 0, 1)

    @property
    def axes(self) -> np.ndarray:
        """Joint axes in the base frame, shape (n, 6, 3)."""
        return self.axes_last.transpose(2, 0, 1)

    @property
    def origins(self) -> np.ndarray:
        """A point on each joint axis in the base frame, shape (n, 6, 3) [m]."""
        return self.origins_last.transpose(2, 0, 1)

    def point_last(self, point_in_flange: np.ndarray) -> np.ndarray:
        """Return a flange-fixed point in the base frame, shape (3, n) [m]."""
        frames = self.frames_last
        return (
            frames[:3, 3]
            + frames[:3, 0] * point_in_flange[0]
            + frames[:3, 1] * point_in_flange[1]
            + frames[:3, 2] * point_in_flange[2]
        )

    def point(self, point_in_flange: np.ndarray) -> np.ndarray:
        """Return a flange-fixed point in the base frame, shape (n, 3) [m]."""
        return self.point_last(np.asarray(point_in_flange, float)).T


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
    chain = model.z_chain
    sin, cos = np.sin(q.T), np.cos(q.T)
    # Only the top three rows of each homogeneous frame change (the last stays
    # 0 0 0 1), and rows do not mix under a right-multiplication: carry three.
    frames = np.ascontiguousarray(np.broadcast_to(chain[0][:3, :, None], (3, 4, n)))
    axes = np.empty((N_JOINTS, 3, n))
    origins = np.empty((N_JOINTS, 3, n))
    turned = np.empty((3, 4, n))
    for i in range(N_JOINTS):
        axes[i] = frames[:, 2]
        origins[i] = frames[:, 3]
        # frames @ Rz(q_i): only the first two columns mix.
        turned[:, 0] = frames[:, 0] * cos[i] + frames[:, 1] * sin[i]
        turned[:, 1] = frames[:, 1] * cos[i] - frames[:, 0] * sin[i]
        turned[:, 2:] = frames[:, 2:]
        # ... @ placement: for every row r, new[r] = placement.T @ turned[r] (BLAS, n long).
        frames = np.matmul(chain[i + 1].T, turned)
    flange = np.empty((4, 4, n))
    flange[:3] = frames
    flange[3] = np.array([0.0, 0.0, 0.0, 1.0])[:, None]
    return ChainState(frames_last=flange, axes_last=axes, origins_last=origins)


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
    tcp = state.point_last(np.asarray(tcp_in_flange, float))  # (3, n)
    lever = tcp - state.origins_last  # (6, 3, n)
    # normal . (axis x lever) = axis . (lever x normal)
    nx, ny, nz = normals.T
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    ax, ay, az = state.axes_last[:, 0], state.axes_last[:, 1], state.axes_last[:, 2]
    rows = ax * (ly * nz - lz * ny) + ay * (lz * nx - lx * nz) + az * (lx * ny - ly * nx)
    return tcp.T, rows.T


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


def placement_frames(
    model: RobotModel, q: np.ndarray, frame_errors: np.ndarray | None = None
) -> np.ndarray:
    """Return the frame after each of the seven fixed placements, shape (n, 7, 4, 4) [m].

    Frame j (0-5) is joint j+1's own frame before it turns (the base
    placement for j = 0, then each link's); frame 6 is the flange. These are
    the frames in which the placement errors of :mod:`calibration.models.frames`
    act. The physical chain is walked (not the z-chain), so the frames are
    the model's own whatever its joint axes.

    Parameters
    ----------
    q : ndarray, shape (n, 6)
        Model joint angles [rad] (readings plus offsets).
    frame_errors : ndarray, shape (7, 6), optional
        Placement errors applied on the way (``calibration.models.frames``):
        the frames of ``with_frame_errors(model, frame_errors)``, without
        building that model (the identification's inner loop).
    """
    q = check_joints(q)
    n = q.shape[0]
    fixed = np.concatenate([model.joint_in_parent, model.flange_in_last[None]], axis=0)
    if frame_errors is not None:
        fixed = fixed @ np.array([twist_transform(e) for e in frame_errors])
    frames = np.empty((n, N_JOINTS + 1, 4, 4))
    current = np.broadcast_to(np.eye(4), (n, 4, 4))
    axes = model.joint_axes / np.linalg.norm(model.joint_axes, axis=1)[:, None]
    for j in range(N_JOINTS):
        current = current @ fixed[j]
        frames[:, j] = current
        x, y, z = axes[j]
        skew = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        sin, cos = np.sin(q[:, j])[:, None, None], np.cos(q[:, j])[:, None, None]
        turn = np.zeros((n, 4, 4))
        turn[:, :3, :3] = np.eye(3) + sin * skew + (1.0 - cos) * (skew @ skew)
        turn[:, 3, 3] = 1.0
        current = current @ turn
    frames[:, N_JOINTS] = current @ fixed[N_JOINTS]
    return frames


def point_along_normals_twist_rows(
    frames: np.ndarray, point: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """Return ``normal . d(point)/d(twist)`` per placement, shape (n, 7, 6) [m/m, m/rad].

    The derivative of each row's point (fixed to the flange, base frame) along
    its normal with respect to a twist ``[v, w]`` post-multiplied onto each
    placement (:func:`placement_frames`), at zero twist: ``dp = R (v + w x p_j)``
    with ``R`` the frame's rotation and ``p_j`` the point in that frame.

    Parameters
    ----------
    frames : ndarray, shape (n, 7, 4, 4)
    point : ndarray, shape (n, 3)
        The point in the base frame [m].
    normals : ndarray, shape (n, 3)
        A unit direction per row (the plane's normal), base frame.
    """
    rotation = frames[:, :, :3, :3]
    n_local = np.einsum("nkji,nj->nki", rotation, normals)  # R^T n
    lever = point[:, None, :] - frames[:, :, :3, 3]
    p_local = np.einsum("nkji,nkj->nki", rotation, lever)  # R^T (p - o)
    rows = np.empty((*frames.shape[:2], 6))
    rows[..., :3] = n_local
    rows[..., 3:] = np.cross(p_local, n_local)
    return rows
