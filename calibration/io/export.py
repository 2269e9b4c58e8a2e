"""Export a calibrated model: a corrected URDF, the model as JSON, a UR arm's ``calibration.conf``.

The model is a :class:`~calibration.models.kinematic_model.KinematicModel`
(or the offsets alone, shape (6,) [rad], as before there were levels). In the
URDF each fixed placement becomes ``nominal @ exp(error row)`` (the model's
``frame_errors``), then a joint offset ``o`` (``q_model = q_read + o``) turns
the joint's origin about its own axis by ``o``: the URDF evaluated at the
controller's readings then gives the real pose. Rotations are composed as
matrices and only written as URDF roll-pitch-yaw at the end. Joint compliance
has no place in a URDF or a UR calibration: it is in the JSON only.

A UR controller's own model is standard DH with the deltas of its
``calibration.conf`` added (``[mounting]`` ``delta_theta``, ``delta_a``,
``delta_d``, ``delta_alpha``, six each, the family's nominal table the base;
what the primary interface reports as its kinematics and ``zerocal
ur-model`` reads). That cannot express every placement error (the base's
tilt and shift, most of the flange's), so :func:`ur_calibration` fits the
deltas by least squares of the flange pose over configurations within the
joint limits and reports how well they reproduce the corrected model.
"""

from __future__ import annotations

import json
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from calibration.errors import InputError, ModelError
from calibration.models.frames import twist_transform
from calibration.models.kinematic_model import KinematicModel
from calibration.models.kinematics import chain_state
from calibration.models.robots import N_JOINTS, DHTable, RobotModel, dh_model, from_dh
from calibration.models.ur_dh import BUILTIN_MODELS

Kinematics = KinematicModel | np.ndarray


def _kinematic_model(kinematics: Kinematics | list[float]) -> KinematicModel:
    """Return ``kinematics`` as a model: a model as given, offsets as a level-offsets model."""
    if isinstance(kinematics, KinematicModel):
        return kinematics
    return KinematicModel.offsets_only(np.asarray(kinematics, dtype=float))


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Return the rotation (3, 3) by ``angle`` [rad] about the unit ``axis``."""
    return np.asarray(pin.AngleAxis(angle, np.asarray(axis, float)).matrix())


def _origin_element(parent: ET.Element, transform: np.ndarray) -> None:
    origin = parent.find("origin")
    if origin is None:
        origin = ET.SubElement(parent, "origin")
    rpy = pin.rpy.matrixToRpy(transform[:3, :3])
    origin.set("xyz", " ".join(f"{v:.12g}" for v in transform[:3, 3]))
    origin.set("rpy", " ".join(f"{v:.12g}" for v in rpy))


def _read_origin(element: ET.Element) -> np.ndarray:
    transform = np.eye(4)
    origin = element.find("origin")
    if origin is not None:
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        transform[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
        transform[:3, 3] = xyz
    return transform


def _turned(
    placement: np.ndarray, error: np.ndarray, axis: np.ndarray, offset: float
) -> np.ndarray:
    """Return ``placement @ exp(error)`` turned by ``offset`` [rad] about the unit ``axis``."""
    moved = placement @ twist_transform(error) if np.any(error) else placement.copy()
    moved[:3, :3] = moved[:3, :3] @ _rotation(axis, offset)
    return moved


def calibrated_urdf(robot: RobotModel, kinematics: Kinematics) -> str:
    """Return URDF text of ``robot`` corrected by ``kinematics``.

    ``kinematics``: a :class:`KinematicModel`, or offsets, shape (6,) [rad]
    (ValueError when not 6 finite numbers). The URDF at the joint readings
    is the corrected model at ``q_read + offsets``: every joint origin and the
    origin of the fixed joint to the tip frame carry the frame errors.
    """
    model = _kinematic_model(kinematics)
    if robot.urdf_path is not None:
        return _patched_urdf(robot.urdf_path, robot, model)
    root = ET.Element("robot", name=f"{robot.name}_calibrated")
    links = ["base_link", *[f"{name.removesuffix('_joint')}_link" for name in robot.joint_names]]
    for link in [*links, robot.tip_frame]:
        ET.SubElement(root, "link", name=link)
    for i in range(N_JOINTS):
        joint = ET.SubElement(root, "joint", name=robot.joint_names[i], type="revolute")
        ET.SubElement(joint, "parent", link=links[i])
        ET.SubElement(joint, "child", link=links[i + 1])
        placement = _turned(
            robot.joint_in_parent[i], model.frame_errors[i], robot.joint_axes[i], model.offsets[i]
        )
        _origin_element(joint, placement)
        ET.SubElement(joint, "axis", xyz=" ".join(f"{v:.12g}" for v in robot.joint_axes[i]))
        ET.SubElement(
            joint,
            "limit",
            lower=f"{robot.lower[i]:.12g}",
            upper=f"{robot.upper[i]:.12g}",
            effort="150",
            velocity="3.15",
        )
    flange = ET.SubElement(root, "joint", name="flange_fixed", type="fixed")
    ET.SubElement(flange, "parent", link=links[-1])
    ET.SubElement(flange, "child", link=robot.tip_frame)
    _origin_element(flange, _turned(robot.flange_in_last, model.frame_errors[-1], np.ones(3), 0.0))
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _patched_urdf(urdf_path: Path, robot: RobotModel, model: KinematicModel) -> str:
    """Return the URDF file with its chain's joint origins (and the tip's) corrected.

    A placement is post-multiplied by its error, so only the last origin of
    the fixed joints that make it up changes: the revolute joint's own, and
    the fixed joint whose child is the tip frame.
    """
    tree = ET.parse(urdf_path)
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    for i, name in enumerate(robot.joint_names):
        element = joints[name]
        axis_el = element.find("axis")
        axis = np.array(
            [
                float(v)
                for v in (axis_el.get("xyz", "1 0 0") if axis_el is not None else "1 0 0").split()
            ]
        )
        placement = _turned(
            _read_origin(element),
            model.frame_errors[i],
            axis / np.linalg.norm(axis),
            model.offsets[i],
        )
        _origin_element(element, placement)
    flange_error = model.frame_errors[-1]
    if np.any(flange_error):
        tip = _tip_joint(tree.getroot(), robot, urdf_path)
        _origin_element(tip, _read_origin(tip) @ twist_transform(flange_error))
    ET.indent(tree.getroot())
    return '<?xml version="1.0"?>\n' + ET.tostring(tree.getroot(), encoding="unicode") + "\n"


def _tip_joint(root: ET.Element, robot: RobotModel, urdf_path: Path) -> ET.Element:
    """Return the fixed joint that places the tip frame (its child, or the joint so named)."""
    for joint in root.iter("joint"):
        child = joint.find("child")
        named = joint.get("name") == robot.tip_frame
        if named or (child is not None and child.get("link") == robot.tip_frame):
            if joint.get("type") == "fixed" and joint.get("name") not in robot.joint_names:
                return joint
    raise ModelError(
        urdf_path,
        f"the tip frame {robot.tip_frame!r} is joint 6's own link: the flange's frame error "
        "needs a fixed joint to it to correct (add one, e.g. a tool0 link)",
    )


def offsets_json(
    robot: RobotModel,
    kinematics: Kinematics,
    std: np.ndarray,
    identifiable: np.ndarray,
    *,
    ur: URCalibration | None = None,
) -> str:
    """Return the model as a JSON document: offsets, their std and identifiability, the rest.

    ``kinematics``: a :class:`KinematicModel` or offsets (6,) [rad]; ``std``
    (6,) [rad] of the offsets, reported null where not ``identifiable`` (6,).
    Beside the offsets keys it holds ``level``, ``frame_errors`` (7 rows
    ``[dx, dy, dz, rx, ry, rz]``, m and rad) and ``compliance`` [rad/(N m)];
    with ``ur``, the UR calibration's deltas and its fit.
    """
    model = _kinematic_model(kinematics)
    values = model.to_json()
    doc: dict[str, Any] = {
        "robot": robot.name,
        "convention": "q_model = q_read + offsets",
        "units": "rad",
        "joint_names": list(robot.joint_names),
        "offsets": [float(v) for v in model.offsets],
        "std": [float(s) if ok else None for s, ok in zip(std, identifiable, strict=True)],
        "identifiable": [bool(v) for v in identifiable],
        "level": model.level,
        "frame_errors": values["frame_errors"],
        "frame_errors_convention": (
            "rows: base to joint 1, joint i to joint i+1, joint 6 to the flange; "
            "[dx, dy, dz, rx, ry, rz] in m and rad; T = T_nominal exp(row)"
        ),
        "compliance": values["compliance"],
        "compliance_units": "rad/(N m)",
    }
    if ur is not None:
        doc["ur_calibration"] = ur.to_json()
    return json.dumps(doc, indent=2) + "\n"


# -- a UR arm's calibration.conf -------------------------------------------------------
FIT_CONFIGURATIONS = 200  # configurations the deltas are fitted over
CHECK_CONFIGURATIONS = 2000  # fresh configurations the reported fit error is measured at
POOL_SEED = 22  # the pools are fixed, so that the same model exports the same file
# An orientation error counts as the position error of a point this far from
# the flange (a tool's length): it weighs the fit's rotations against its positions.
ORIENTATION_LENGTH_M = 0.1
# A calibration moves a UR flange by millimetres; a family is recognised when
# the arm's nominal flange stays this close to the family's table everywhere
# (the smallest gap between two families' tables is 29 mm: UR3 and UR3e) ...
FAMILY_TOLERANCE_M = 0.02
# ... and turned by no more than this (a flange frame other than UR's tool0,
# such as ROS-Industrial's "flange", is a quarter turn off).
FAMILY_TOLERANCE_RAD = 0.05
MAX_ITERATIONS = 100
DELTA_NAMES = ("delta_theta", "delta_a", "delta_d", "delta_alpha")


@dataclass(frozen=True, kw_only=True, eq=False)
class URCalibration:
    """A UR controller's calibration deltas for a corrected model, and how well they fit it.

    Attributes
    ----------
    family : str
        The UR family whose nominal DH table the deltas are added to (``"ur5"``...).
    delta_theta, delta_a, delta_d, delta_alpha : ndarray, shape (6,)
        The ``calibration.conf`` deltas [rad, m, m, rad]; ``delta_theta``
        includes the joint offsets (the controller reads ``q`` as zerocal does).
    fit_rms_m, fit_max_m : float
        Flange position error of the controller's model against the corrected
        model over :data:`CHECK_CONFIGURATIONS` configurations within the
        joint limits (not those of the fit), RMS and max [m].
    fit_rms_rad, fit_max_rad : float
        The flange orientation error there, RMS and max [rad].
    """

    family: str
    delta_theta: np.ndarray
    delta_a: np.ndarray
    delta_d: np.ndarray
    delta_alpha: np.ndarray
    fit_rms_m: float
    fit_max_m: float
    fit_rms_rad: float
    fit_max_rad: float

    def fit_summary(self) -> str:
        """Return how well the DH deltas reproduce the model, in mm and mrad, in words."""
        return (
            f"UR calibration ({self.family} DH deltas) reproduces the model's flange to "
            f"{self.fit_rms_m * 1e3:.3f} mm RMS, {self.fit_max_m * 1e3:.3f} mm max "
            f"({self.fit_rms_rad * 1e3:.3f} mrad RMS, {self.fit_max_rad * 1e3:.3f} mrad max "
            "in orientation) within the joint limits"
        )

    def robot_model(self) -> RobotModel:
        """Return the controller's model with these deltas, at the joint readings."""
        return ur_controller_model(self.family, self.deltas())

    def deltas(self) -> dict[str, np.ndarray]:
        """Return the four deltas by their ``calibration.conf`` names."""
        return {name: getattr(self, name) for name in DELTA_NAMES}

    def conf_text(self) -> str:
        """Return the ``calibration.conf`` text: its ``[mounting]`` section, floats exact."""
        lines = [
            "# UR controller calibration written by zerocal: standard DH deltas added to the",
            f"# {self.family} nominal table ([mounting] as in the controller's calibration.conf).",
            "# The fit of the flange to the corrected model, within the joint limits:",
            f"# position RMS {self.fit_rms_m:.3g} m, max {self.fit_max_m:.3g} m; "
            f"orientation RMS {self.fit_rms_rad:.3g} rad, max {self.fit_max_rad:.3g} rad.",
            "[mounting]",
        ]
        for name, values in self.deltas().items():
            lines.append(f"{name} = [ {', '.join(repr(float(v)) for v in values)} ]")
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        """Return the family, the deltas and the fit's errors as JSON values (SI)."""
        return {
            "family": self.family,
            **{name: [float(v) for v in values] for name, values in self.deltas().items()},
            "fit_rms_m": self.fit_rms_m,
            "fit_max_m": self.fit_max_m,
            "fit_rms_rad": self.fit_rms_rad,
            "fit_max_rad": self.fit_max_rad,
        }


def ur_controller_model(family: str, deltas: dict[str, np.ndarray]) -> RobotModel:
    """Return the UR controller's model: ``family``'s DH table plus ``deltas`` (by conf name)."""
    nominal = dh_model(family)
    table = nominal.dh
    assert table is not None  # a built-in model is its DH table
    calibrated = DHTable(
        d=table.d + deltas["delta_d"],
        a=table.a + deltas["delta_a"],
        alpha=table.alpha + deltas["delta_alpha"],
        theta=np.asarray(deltas["delta_theta"], float),
    )
    return from_dh(
        f"{family}_calibrated", calibrated, nominal.lower, nominal.upper, nominal.joint_names
    )


def parse_ur_calibration(text: str, source: str | Path) -> dict[str, np.ndarray]:
    """Return the four ``[mounting]`` deltas of a ``calibration.conf`` text, shape (6,) each.

    Other keys (a controller's checksums, its calibration status) are left alone.

    Raises
    ------
    InputError
        Naming ``source``: not TOML, no ``[mounting]``, a delta missing or not
        six finite numbers.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"not a calibration.conf: {exc}") from exc
    mounting = doc.get("mounting")
    if not isinstance(mounting, dict):
        raise InputError(source, "no [mounting] section")
    deltas = {}
    for name in DELTA_NAMES:
        values = mounting.get(name)
        if (
            not isinstance(values, list)
            or len(values) != N_JOINTS
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
            or not np.all(np.isfinite(np.asarray(values, dtype=float)))
        ):
            raise InputError(source, f"[mounting] {name} must be 6 finite numbers, got {values!r}")
        deltas[name] = np.asarray(values, dtype=float)
    return deltas


def ur_family(robot: RobotModel) -> str:
    """Return the UR family ``robot`` is (``"ur5"``...), or raise ModelError naming the robot.

    A built-in model is its own family; any other (a URDF, say the one ``zerocal
    ur-model`` writes) is the family whose nominal flange it stays within
    :data:`FAMILY_TOLERANCE_M` and :data:`FAMILY_TOLERANCE_RAD` of at every
    configuration of a pool within its joint limits.
    """
    if robot.dh is not None and robot.name in BUILTIN_MODELS:
        return robot.name
    q = _pool(robot, FIT_CONFIGURATIONS, POOL_SEED)
    pose = chain_state(robot, q).flange2base
    closest = (np.inf, np.inf, "")
    for name in BUILTIN_MODELS:
        position, turn = _pose_errors(chain_state(dh_model(name), q).flange2base, pose)
        if np.max(position) < closest[0]:
            closest = (float(np.max(position)), float(np.max(turn)), name)
    distance, angle, family = closest
    if distance <= FAMILY_TOLERANCE_M and angle <= FAMILY_TOLERANCE_RAD:
        return family
    if distance <= FAMILY_TOLERANCE_M:
        raise ModelError(
            f"robot {robot.name!r}",
            f"its tip frame {robot.tip_frame!r} is turned up to {angle:.3g} rad from the "
            f"{family} flange (tool0): a UR calibration is written for UR's own flange frame",
        )
    raise ModelError(
        f"robot {robot.name!r}",
        "not a UR arm: its flange is "
        f"{distance * 1e3:.1f} mm or more from every UR family's nominal model "
        f"({', '.join(BUILTIN_MODELS)}; closest {family}); a calibration.conf is UR's own form",
    )


def ur_calibration(robot: RobotModel, kinematics: Kinematics) -> URCalibration:
    """Return the UR calibration deltas that best reproduce ``robot`` corrected by ``kinematics``.

    ``robot`` is the nominal model the calibration was identified on (a
    built-in UR table, or a URDF such as the controller's own from ``zerocal
    ur-model``); the deltas are relative to its family's nominal table, so
    that the controller, given them, evaluates the corrected model at its
    readings. They minimise the flange's position error plus its orientation
    error times :data:`ORIENTATION_LENGTH_M` over :data:`FIT_CONFIGURATIONS`
    configurations within the joint limits (Gauss-Newton, the minimum-norm
    step where the DH parameters are redundant, as d on parallel axes).

    Raises
    ------
    ModelError
        When ``robot`` is not a UR arm (see :func:`ur_family`).
    """
    model = _kinematic_model(kinematics)
    family = ur_family(robot)
    corrected = model.robot_model(robot)
    fit_q = _pool(robot, FIT_CONFIGURATIONS, POOL_SEED)
    target = chain_state(corrected, fit_q + model.offsets).flange2base
    deltas = _fit_deltas(family, fit_q, target)
    check_q = _pool(robot, CHECK_CONFIGURATIONS, POOL_SEED + 1)
    position, angle = _pose_errors(
        chain_state(ur_controller_model(family, deltas), check_q).flange2base,
        chain_state(corrected, check_q + model.offsets).flange2base,
    )
    return URCalibration(
        family=family,
        **deltas,
        fit_rms_m=float(np.sqrt(np.mean(position**2))),
        fit_max_m=float(np.max(position)),
        fit_rms_rad=float(np.sqrt(np.mean(angle**2))),
        fit_max_rad=float(np.max(angle)),
    )


def _pool(robot: RobotModel, count: int, seed: int) -> np.ndarray:
    """Return ``count`` configurations (count, 6) [rad] drawn uniformly within the limits.

    Within one turn either way: a joint's pose repeats beyond it.
    """
    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (count, 6))


def _pose_errors(poses: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the position [m] and rotation-angle [rad] distances of (n, 4, 4) poses, each (n,)."""
    position = np.linalg.norm(poses[:, :3, 3] - targets[:, :3, 3], axis=1)
    relative = np.einsum("nij,nkj->nik", poses[:, :3, :3], targets[:, :3, :3])
    return position, np.linalg.norm(_rotation_vectors(relative), axis=1)


def _vee(skew: np.ndarray) -> np.ndarray:
    """Return the vectors (n, 3) of skew-symmetric (n, 3, 3) matrices."""
    return np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)


def _fit_deltas(family: str, q: np.ndarray, target: np.ndarray) -> dict[str, np.ndarray]:
    """Return the deltas whose controller model best fits the flange ``target`` (n, 4, 4) at q."""
    x = np.zeros(4 * N_JOINTS)  # [delta_theta, delta_a, delta_d, delta_alpha]
    best, best_cost = x, np.inf
    for _ in range(MAX_ITERATIONS):
        residual, jacobian = _dh_residual(family, _split(x), q, target)
        cost = float(residual @ residual)
        if not cost < best_cost * (1 - 1e-9):
            break  # the step no longer lowers the cost: the last best is the fit
        best, best_cost = x, cost
        # Columns scaled to unit norm, so that the rank cut treats angles and
        # lengths alike; the minimum-norm step leaves redundant parameters at 0.
        scale = np.linalg.norm(jacobian, axis=0)
        scale[scale == 0] = 1.0
        step, *_ = np.linalg.lstsq(jacobian / scale, -residual, rcond=1e-10)
        x = best + step / scale
    return _split(best)


def _split(x: np.ndarray) -> dict[str, np.ndarray]:
    return {name: x[k * N_JOINTS : (k + 1) * N_JOINTS].copy() for k, name in enumerate(DELTA_NAMES)}


def _dh_residual(
    family: str, deltas: dict[str, np.ndarray], q: np.ndarray, target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return the flange pose residual (6n,) of the controller's model and its Jacobian (6n, 24).

    Per configuration: the position error [m], then the rotation vector of
    ``R_model R_target^T`` times :data:`ORIENTATION_LENGTH_M`. The Jacobian
    columns follow ``[delta_theta, delta_a, delta_d, delta_alpha]``: theta
    turns about the joint's z, d slides along it, a slides along the link's x,
    alpha turns about that x at the link's end.
    """
    table = dh_model(family).dh
    assert table is not None
    theta = deltas["delta_theta"]
    d, a = table.d + deltas["delta_d"], table.a + deltas["delta_a"]
    alpha = table.alpha + deltas["delta_alpha"]
    n = q.shape[0]
    frame = np.tile(np.eye(4), (n, 1, 1))
    before_z, before_o, after_x, after_o = [], [], [], []
    for i in range(N_JOINTS):
        before_z.append(frame[:, :3, 2].copy())
        before_o.append(frame[:, :3, 3].copy())
        angle = q[:, i] + theta[i]
        c, s = np.cos(angle), np.sin(angle)
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        link = np.zeros((n, 4, 4))
        link[:, 0] = np.stack([c, -s * ca, s * sa, a[i] * c], axis=1)
        link[:, 1] = np.stack([s, c * ca, -c * sa, a[i] * s], axis=1)
        link[:, 2] = np.array([0.0, sa, ca, d[i]])
        link[:, 3, 3] = 1.0
        frame = frame @ link
        after_x.append(frame[:, :3, 0].copy())
        after_o.append(frame[:, :3, 3].copy())
    position = frame[:, :3, 3]
    relative = np.einsum("nij,nkj->nik", frame[:, :3, :3], target[:, :3, :3])
    rotation = _rotation_vectors(relative)
    residual = np.concatenate(
        [position - target[:, :3, 3], ORIENTATION_LENGTH_M * rotation], axis=1
    )
    jac = np.zeros((n, 6, 4 * N_JOINTS))
    for i in range(N_JOINTS):
        z, x_axis = before_z[i], after_x[i]
        jac[:, :3, i] = np.cross(z, position - before_o[i])  # theta
        jac[:, 3:, i] = ORIENTATION_LENGTH_M * z
        jac[:, :3, N_JOINTS + i] = x_axis  # a
        jac[:, :3, 2 * N_JOINTS + i] = z  # d
        jac[:, :3, 3 * N_JOINTS + i] = np.cross(x_axis, position - after_o[i])  # alpha
        jac[:, 3:, 3 * N_JOINTS + i] = ORIENTATION_LENGTH_M * x_axis
    return residual.ravel(), jac.reshape(6 * n, 4 * N_JOINTS)


def _rotation_vectors(rotations: np.ndarray) -> np.ndarray:
    """Return the rotation vectors (n, 3) [rad] of rotations (n, 3, 3), angles below pi."""
    half_skew = _vee(rotations - rotations.transpose(0, 2, 1)) / 2  # axis * sin(angle)
    sine = np.linalg.norm(half_skew, axis=1)
    cosine = (np.trace(rotations, axis1=1, axis2=2) - 1) / 2
    angle = np.arctan2(sine, cosine)
    # angle / sin(angle), 1 in the limit of a zero angle
    factor = np.where(sine > 1e-300, angle / np.maximum(sine, 1e-300), 1.0)
    return half_skew * factor[:, None]
