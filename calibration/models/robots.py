"""Serial-arm kinematic models: built-in UR DH tables and any 6-joint chain from URDF.

A model is stored as a chain: for each revolute joint its fixed placement in the
previous joint's frame (at zero angle) and its rotation axis in its own frame,
then the flange placement in the last joint's frame. Standard DH is one case of
this (joint i rotates about z_{i-1}; its placement is link i-1's fixed DH
transform), a URDF is another. Pinocchio builds the model and serves as the
oracle; the batched kernel in :mod:`calibration.models.kinematics` evaluates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from calibration.errors import ModelError
from calibration.models.ur_dh import BUILTIN_MODELS, UR_DH

N_JOINTS = 6
UR_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)

# Every UR joint turns +-360 deg; the elbow is limited to +-180 deg in UR's own
# description packages because the forearm would hit the upper arm beyond it.
_UR_LIMITS = (
    np.array([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi]),
    np.array([2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi]),
)
UR_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


@dataclass(frozen=True, eq=False)
class DHTable:
    """Standard Denavit-Hartenberg parameters, one entry per joint [m, rad]."""

    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    theta: np.ndarray | None = None  # joint angle at zero reading (a UR controller's own)

    def link_transform(self, i: int) -> np.ndarray:
        """Return the fixed part Tz(d) Tx(a) Rx(alpha) of link ``i``, shape (4, 4)."""
        ca, sa = np.cos(self.alpha[i]), np.sin(self.alpha[i])
        return np.array(
            [
                [1.0, 0.0, 0.0, self.a[i]],
                [0.0, ca, -sa, 0.0],
                [0.0, sa, ca, self.d[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A 6-revolute-joint serial arm as a chain of fixed placements and joint axes.

    Attributes
    ----------
    name : str
        ``"ur5"`` etc. for a built-in model, the URDF robot name otherwise.
    joint_in_parent : ndarray, shape (6, 4, 4)
        Placement of joint i's frame in joint i-1's frame (the base for i = 0)
        at zero joint angles [m].
    joint_axes : ndarray, shape (6, 3)
        Unit rotation axis of each joint in its own frame.
    flange_in_last : ndarray, shape (4, 4)
        Flange frame in the last joint's frame [m].
    lower, upper : ndarray, shape (6,)
        Joint position limits [rad].
    joint_names : tuple of str
    dh : DHTable or None
        The DH table when the model came from one.
    urdf_path : Path or None
        The URDF file when the model came from one.
    """

    name: str
    joint_in_parent: np.ndarray
    joint_axes: np.ndarray
    flange_in_last: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    joint_names: tuple[str, ...]
    dh: DHTable | None = None
    urdf_path: Path | None = None
    tip_frame: str = "tool0"
    _z_chain: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # The model is a value: its arrays are private read-only copies, so the
        # chain computed below cannot go stale under a caller's in-place edit.
        shapes = {
            "joint_in_parent": (N_JOINTS, 4, 4),
            "joint_axes": (N_JOINTS, 3),
            "flange_in_last": (4, 4),
            "lower": (N_JOINTS,),
            "upper": (N_JOINTS,),
        }
        for name, shape in shapes.items():
            array = np.array(getattr(self, name), dtype=float)
            if array.shape != shape or not np.all(np.isfinite(array)):
                raise ValueError(f"{name} must be finite with shape {shape}, got {array!r}")
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        lengths = np.linalg.norm(self.joint_axes, axis=1)
        if np.any(lengths < 1e-9):
            raise ValueError(f"joint axes must be non-zero, got {self.joint_axes!r}")
        # Re-express the chain so that every joint turns about its local z:
        # with A e_z = axis, R(axis, q) = A Rz(q) A^T, and A, A^T fold into the
        # fixed placements. The batched kernel then needs only Rz.
        turn = np.empty((N_JOINTS, 4, 4))
        for i, axis in enumerate(self.joint_axes):
            turn[i] = np.eye(4)
            turn[i][:3, :3] = _rotation_z_to(axis / lengths[i])
        chain = np.empty((N_JOINTS + 1, 4, 4))
        previous_inv = np.eye(4)
        for i in range(N_JOINTS):
            chain[i] = previous_inv @ self.joint_in_parent[i] @ turn[i]
            previous_inv = turn[i].T  # a pure rotation: its inverse is its transpose
        chain[N_JOINTS] = previous_inv @ self.flange_in_last
        chain.flags.writeable = False
        object.__setattr__(self, "_z_chain", chain)

    @property
    def z_chain(self) -> np.ndarray:
        """The chain with every joint turning about its local z, shape (7, 4, 4), read-only.

        Entry 0 is joint 1's frame in the base; entry i (1..5) is joint i+1's
        frame in joint i's frame after joint i's turn ``Rz(q_i)``; entry 6 is
        the flange in the last joint's turned frame [m]. The forward kinematics
        is ``chain[0] Rz(q_1) chain[1] ... Rz(q_6) chain[6]``.
        """
        return self._z_chain

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Return a bool per row of ``q`` (shape (n, 6), rad): inside the limits."""
        return np.all((q >= self.lower + margin) & (q <= self.upper - margin), axis=-1)

    def pinocchio_model(self, tcp_in_flange: np.ndarray | None = None) -> pin.Model:
        """Build the Pinocchio model with frames ``flange`` and ``tcp`` (the oracle)."""
        model = pin.Model()
        model.name = self.name
        parent = 0
        for i in range(N_JOINTS):
            placement = pin.SE3(self.joint_in_parent[i][:3, :3], self.joint_in_parent[i][:3, 3])
            joint = pin.JointModelRevoluteUnaligned(self.joint_axes[i])
            parent = model.addJoint(parent, joint, placement, self.joint_names[i])
            model.lowerPositionLimit[i] = self.lower[i]
            model.upperPositionLimit[i] = self.upper[i]
            model.appendBodyToJoint(parent, pin.Inertia.Random(), pin.SE3.Identity())
        flange = pin.SE3(self.flange_in_last[:3, :3], self.flange_in_last[:3, 3])
        fid = model.addFrame(pin.Frame("flange", parent, flange, pin.FrameType.OP_FRAME))
        tcp = np.zeros(3) if tcp_in_flange is None else np.asarray(tcp_in_flange, float)
        model.addFrame(
            pin.Frame("tcp", parent, fid, flange * pin.SE3(np.eye(3), tcp), pin.FrameType.OP_FRAME)
        )
        return model


def _rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """Return a rotation, shape (3, 3), that maps the z axis onto the unit ``axis``."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    c = float(z @ axis)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    skew = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + skew + skew @ skew / (1.0 + c)


def dh_model(name: str) -> RobotModel:
    """Return the built-in standard-DH model ``name`` (``"ur5"``, ``"ur10e"``, ...)."""
    key = name.lower()
    if key not in UR_DH:
        raise ModelError(
            "robot.model", f"unknown built-in model {name!r}; known: {', '.join(BUILTIN_MODELS)}"
        )
    d1, a2, a3, d4, d5, d6 = UR_DH[key]
    table = DHTable(
        d=np.array([d1, 0.0, 0.0, d4, d5, d6]),
        a=np.array([0.0, a2, a3, 0.0, 0.0, 0.0]),
        alpha=np.array(UR_ALPHA),
    )
    return from_dh(key, table, _UR_LIMITS[0], _UR_LIMITS[1], UR_JOINT_NAMES)


def from_dh(
    name: str, table: DHTable, lower: np.ndarray, upper: np.ndarray, joint_names: tuple[str, ...]
) -> RobotModel:
    """Return the chain model of a standard-DH table (6 joints)."""
    placements = np.empty((N_JOINTS, 4, 4))
    theta = np.zeros(N_JOINTS) if table.theta is None else np.asarray(table.theta, float)
    for i in range(N_JOINTS):
        # Joint i turns by q_i + theta_i about z: theta_i is a fixed turn before it.
        c, s = np.cos(theta[i]), np.sin(theta[i])
        turn = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        placements[i] = (np.eye(4) if i == 0 else table.link_transform(i - 1)) @ turn
    return RobotModel(
        name=name,
        joint_in_parent=placements,
        joint_axes=np.tile([0.0, 0.0, 1.0], (N_JOINTS, 1)),
        flange_in_last=table.link_transform(N_JOINTS - 1),
        lower=np.asarray(lower, float),
        upper=np.asarray(upper, float),
        joint_names=joint_names,
        dh=table,
    )


def _joint_axis(joint: pin.JointModel, where: str) -> np.ndarray:
    kind = joint.shortname()
    fixed_axes = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
    if kind in fixed_axes:
        axis = np.zeros(3)
        axis[fixed_axes[kind]] = 1.0
        return axis
    if kind == "JointModelRevoluteUnaligned":
        axis = np.asarray(joint.extract().axis, float)
        if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
            shown = " ".join(f"{v:g}" for v in axis)
            raise ModelError(where, f"has axis {shown}: a revolute joint needs a non-zero axis")
        return axis
    raise ModelError(where, f"joint type {kind} is not a bounded revolute joint")


# A placement further than this from its parent joint is a unit slip (mm for m).
MAX_LINK_LENGTH = 10.0  # [m]


def _read_urdf(urdf: Path) -> pin.Model:
    """Return the Pinocchio model of the URDF file, refusing what is not UTF-8 XML text."""
    if not urdf.is_file():
        raise ModelError(urdf, "URDF file not found")
    try:
        data = urdf.read_bytes()
    except OSError as exc:
        raise ModelError(urdf, f"cannot read: {exc.strerror}") from exc
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ModelError(
            urdf, f"not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}, line {line}"
        ) from exc
    if "\0" in text:
        raise ModelError(urdf, "not a URDF: the file holds NUL bytes")
    try:
        return pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(urdf, f"cannot parse URDF: {exc}") from exc


def _check_placement(placement: np.ndarray, where: str) -> None:
    if not np.all(np.isfinite(placement)):
        raise ModelError(where, "has a non-finite origin (xyz or rpy)")
    distance = math.hypot(*(float(v) for v in placement[:3, 3]))  # no overflow at 1e200
    if distance > MAX_LINK_LENGTH:
        raise ModelError(
            where,
            f"lies {distance:.4g} m from its parent, more than {MAX_LINK_LENGTH} m "
            "(URDF lengths are in metres)",
        )


def from_urdf(path: str | Path, tip_frame: str = "tool0") -> RobotModel:
    """Return the chain from the URDF root to ``tip_frame``; it must hold 6 revolute joints.

    Raises
    ------
    ModelError
        Naming the file (and the joint): not found, not UTF-8, not a URDF,
        no such tip frame, not 6 revolute joints, a zero or non-finite joint
        axis, a non-finite or implausible placement, missing limits.
    """
    urdf = Path(path)
    model = _read_urdf(urdf)
    if not model.existFrame(tip_frame):
        names = ", ".join(f.name for f in model.frames)
        raise ModelError(urdf, f"tip frame {tip_frame!r} not in the URDF (frames: {names})")
    frame = model.frames[model.getFrameId(tip_frame)]
    chain = []
    joint_id = frame.parentJoint
    while joint_id != 0:
        chain.append(joint_id)
        joint_id = model.parents[joint_id]
    chain.reverse()
    if len(chain) != N_JOINTS:
        raise ModelError(
            urdf, f"the chain to {tip_frame!r} has {len(chain)} moving joints, zerocal needs 6"
        )
    placements = np.empty((N_JOINTS, 4, 4))
    axes = np.empty((N_JOINTS, 3))
    lower = np.empty(N_JOINTS)
    upper = np.empty(N_JOINTS)
    for i, jid in enumerate(chain):
        joint = model.joints[jid]
        where = f"{urdf} joint {model.names[jid]!r}"
        axes[i] = _joint_axis(joint, where)
        placements[i] = model.jointPlacements[jid].homogeneous
        _check_placement(placements[i], where)
        lower[i] = model.lowerPositionLimit[joint.idx_q]
        upper[i] = model.upperPositionLimit[joint.idx_q]
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower < upper)):
        raise ModelError(urdf, "every joint of the chain needs finite limits with lower < upper")
    _check_placement(frame.placement.homogeneous, f"{urdf} frame {tip_frame!r}")
    return RobotModel(
        name=model.name,
        joint_in_parent=placements,
        joint_axes=axes,
        flange_in_last=frame.placement.homogeneous,
        lower=lower,
        upper=upper,
        joint_names=tuple(model.names[j] for j in chain),
        urdf_path=urdf.resolve(),
        tip_frame=tip_frame,
    )
