"""Export a calibrated model: a URDF with the offsets applied, and the offsets as JSON.

A joint offset ``o`` (``q_model = q_read + o``) is applied by turning the
joint's origin about its own axis by ``o``: the URDF evaluated at the
controller's readings then gives the real pose. Rotations are composed as
matrices and only written as URDF roll-pitch-yaw at the end.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from calibration.models.robots import N_JOINTS, RobotModel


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


def calibrated_urdf(robot: RobotModel, offsets: np.ndarray) -> str:
    """Return URDF text of ``robot`` with ``offsets`` (shape (6,), rad) applied."""
    offsets = np.asarray(offsets, float)
    if offsets.shape != (N_JOINTS,) or not np.all(np.isfinite(offsets)):
        raise ValueError(f"offsets must be 6 finite numbers, got {offsets!r}")
    if robot.urdf_path is not None:
        return _patched_urdf(robot.urdf_path, robot, offsets)
    root = ET.Element("robot", name=f"{robot.name}_calibrated")
    links = ["base_link", *[f"{name.removesuffix('_joint')}_link" for name in robot.joint_names]]
    for link in [*links, robot.tip_frame]:
        ET.SubElement(root, "link", name=link)
    for i in range(N_JOINTS):
        joint = ET.SubElement(root, "joint", name=robot.joint_names[i], type="revolute")
        ET.SubElement(joint, "parent", link=links[i])
        ET.SubElement(joint, "child", link=links[i + 1])
        placement = robot.joint_in_parent[i].copy()
        placement[:3, :3] = placement[:3, :3] @ _rotation(robot.joint_axes[i], offsets[i])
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
    _origin_element(flange, robot.flange_in_last)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _patched_urdf(urdf_path: Path, robot: RobotModel, offsets: np.ndarray) -> str:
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
        placement = _read_origin(element)
        placement[:3, :3] = placement[:3, :3] @ _rotation(axis / np.linalg.norm(axis), offsets[i])
        _origin_element(element, placement)
    ET.indent(tree.getroot())
    return '<?xml version="1.0"?>\n' + ET.tostring(tree.getroot(), encoding="unicode") + "\n"


def offsets_json(
    robot: RobotModel, offsets: np.ndarray, std: np.ndarray, identifiable: np.ndarray
) -> str:
    """Return the offsets, their std and identifiability as a JSON document."""
    doc = {
        "robot": robot.name,
        "convention": "q_model = q_read + offsets",
        "units": "rad",
        "joint_names": list(robot.joint_names),
        "offsets": [float(v) for v in offsets],
        "std": [float(s) if ok else None for s, ok in zip(std, identifiable, strict=True)],
        "identifiable": [bool(v) for v in identifiable],
    }
    return json.dumps(doc, indent=2) + "\n"
