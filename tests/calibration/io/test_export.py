"""Exported calibrated URDF and offsets JSON: the URDF at the readings is the real arm."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from calibration.io.export import calibrated_urdf, offsets_json
from calibration.models.kinematics import chain_state
from calibration.models.robots import RobotModel, dh_model, from_urdf


def tool0_in_base(urdf_text: str, q: np.ndarray) -> np.ndarray:
    """Return the tool0 frame (n, 4, 4) of the URDF at each row of ``q`` (n, 6), by Pinocchio."""
    model = pin.buildModelFromXML(urdf_text)
    assert model.nq == 6
    data = model.createData()
    frame = model.getFrameId("tool0")
    assert frame < len(model.frames)
    out = np.empty((len(q), 4, 4))
    for k, qk in enumerate(q):
        pin.framesForwardKinematics(model, data, qk)
        out[k] = data.oMf[frame].homogeneous
    return out


def random_q(robot: RobotModel, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (n, 6))


def check_calibrated(robot: RobotModel, rng: np.random.Generator, trials: int = 5) -> None:
    for _ in range(trials):
        offsets = rng.uniform(-0.05, 0.05, 6)
        q_read = random_q(robot, rng, 20)
        text = calibrated_urdf(robot, offsets)
        expected = chain_state(robot, q_read + offsets).flange2base
        np.testing.assert_allclose(tool0_in_base(text, q_read), expected, rtol=0, atol=1e-9)
        # Not trivially equal: the offsets move the flange by more than the tolerance.
        moved = chain_state(robot, q_read).flange2base
        assert np.max(np.abs(moved - expected)) > 1e-4


@pytest.mark.parametrize(("name", "seed"), [("ur5", 1), ("ur10e", 2)])
def test_dh_model_urdf_at_readings_is_nominal_at_model_angles(name: str, seed: int) -> None:
    check_calibrated(dh_model(name), np.random.default_rng(seed))


@pytest.mark.parametrize("name", ["ur5", "ur10e"])
def test_zero_offsets_reproduce_the_nominal_model(name: str) -> None:
    robot = dh_model(name)
    q = random_q(robot, np.random.default_rng(7), 20)
    np.testing.assert_allclose(
        tool0_in_base(calibrated_urdf(robot, np.zeros(6)), q),
        chain_state(robot, q).flange2base,
        rtol=0,
        atol=1e-9,
    )


def test_dh_export_keeps_names_and_limits() -> None:
    robot = dh_model("ur5")
    model = pin.buildModelFromXML(calibrated_urdf(robot, np.full(6, 0.01)))
    assert tuple(model.names[1:]) == robot.joint_names
    np.testing.assert_allclose(model.lowerPositionLimit, robot.lower, atol=1e-9)
    np.testing.assert_allclose(model.upperPositionLimit, robot.upper, atol=1e-9)


def test_export_does_not_change_the_model() -> None:
    robot = dh_model("ur5")
    before = robot.joint_in_parent.copy(), robot.flange_in_last.copy(), robot.joint_axes.copy()
    calibrated_urdf(robot, np.full(6, 0.03))
    np.testing.assert_array_equal(robot.joint_in_parent, before[0])
    np.testing.assert_array_equal(robot.flange_in_last, before[1])
    np.testing.assert_array_equal(robot.joint_axes, before[2])
    first = calibrated_urdf(robot, np.zeros(6))
    assert calibrated_urdf(robot, np.zeros(6)) == first


def test_urdf_sourced_model_is_patched(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(calibrated_urdf(dh_model("ur5"), np.zeros(6)), encoding="utf-8")
    original = path.read_bytes()
    robot = from_urdf(path, "tool0")
    assert robot.urdf_path is not None
    check_calibrated(robot, np.random.default_rng(3))
    assert path.read_bytes() == original  # the source URDF is left alone


# A hand-written arm with what real URDFs have and DH tables do not: axes
# along x and y and negative z, an <axis> and an <origin> left out (URDF
# defaults: x axis, identity), origins with roll-pitch-yaw (one at pitch pi/2,
# where roll and yaw are not unique), fixed joints inside the chain and after
# the flange, and a link that is not on the chain to tool0.
HAND_URDF = """\
<?xml version="1.0"?>
<robot name="odd_arm">
  <link name="world"/>
  <link name="base"/>
  <link name="l1"/><link name="l2"/><link name="l2b"/><link name="l3"/>
  <link name="l4"/><link name="l5"/><link name="l6"/><link name="flange"/>
  <link name="tool0"/><link name="camera"/>
  <joint name="mount" type="fixed">
    <parent link="world"/><child link="base"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.1 0.2 -0.3"/>
  </joint>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.15" rpy="0 0 0.4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.05 0.1 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="spacer" type="fixed">
    <parent link="l2"/><child link="l2b"/>
    <origin xyz="0.4 0 0.03" rpy="-0.2 0.3 0.1"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l2b"/><child link="l3"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0.35 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j5" type="revolute">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0 0.1 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="j6" type="revolute">
    <parent link="l5"/><child link="l6"/>
    <origin xyz="0 0 0.09" rpy="0.5 -0.4 0.3"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="l6"/><child link="flange"/>
    <origin xyz="0 0.08 0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0.02" rpy="0 0 0.7"/>
  </joint>
  <joint name="camera_joint" type="fixed">
    <parent link="l3"/><child link="camera"/>
    <origin xyz="0.1 0 0.05"/>
  </joint>
</robot>
"""


def test_hand_written_urdf_is_patched(tmp_path: Path) -> None:
    path = tmp_path / "odd.urdf"
    path.write_text(HAND_URDF, encoding="utf-8")
    robot = from_urdf(path, "tool0")
    assert robot.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")
    # The model read by zerocal agrees with Pinocchio on the unpatched file.
    q = random_q(robot, np.random.default_rng(9), 10)
    np.testing.assert_allclose(
        chain_state(robot, q).flange2base, tool0_in_base(HAND_URDF, q), rtol=0, atol=1e-12
    )
    check_calibrated(robot, np.random.default_rng(4))
    # Only the six joint origins change; every other element survives.
    patched = ET.fromstring(calibrated_urdf(robot, np.full(6, 0.02)))
    assert patched.get("name") == "odd_arm"
    assert {j.get("name") for j in patched.iter("joint")} == {
        j.get("name") for j in ET.fromstring(HAND_URDF).iter("joint")
    }
    assert len(list(patched.iter("link"))) == len(list(ET.fromstring(HAND_URDF).iter("link")))
    assert patched.find("joint[@name='j3']/axis") is None


def test_offsets_json() -> None:
    robot = dh_model("ur5")
    offsets = np.array([0.01, -0.02, 0.0, 0.005, 0.0, 0.0])
    std = np.array([1e-4, 2e-4, 3e-4, 4e-4, 5e-4, np.nan])
    identifiable = np.array([True, True, True, True, True, False])
    doc = json.loads(offsets_json(robot, offsets, std, identifiable))
    assert doc["convention"] == "q_model = q_read + offsets"
    assert doc["robot"] == "ur5"
    assert doc["units"] == "rad"
    assert doc["joint_names"] == list(robot.joint_names)
    assert doc["offsets"] == offsets.tolist()
    assert doc["std"] == [1e-4, 2e-4, 3e-4, 4e-4, 5e-4, None]
    assert doc["identifiable"] == identifiable.tolist()


@pytest.mark.parametrize(
    "offsets",
    [
        np.zeros(5),
        np.zeros(7),
        np.zeros((6, 1)),
        np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.inf]),
    ],
    ids=["shape5", "shape7", "shape6x1", "nan", "inf"],
)
def test_bad_offsets_raise_value_error(tmp_path: Path, offsets: np.ndarray) -> None:
    with pytest.raises(ValueError, match="offsets must be 6 finite numbers"):
        calibrated_urdf(dh_model("ur5"), offsets)
    path = tmp_path / "arm.urdf"
    path.write_text(calibrated_urdf(dh_model("ur5"), np.zeros(6)), encoding="utf-8")
    with pytest.raises(ValueError, match="offsets must be 6 finite numbers"):
        calibrated_urdf(from_urdf(path), offsets)
