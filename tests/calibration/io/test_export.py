"""Exported calibrated URDF and model JSON: the URDF at the readings is the corrected arm."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from calibration.errors import ModelError
from calibration.io.export import calibrated_urdf, offsets_json
from calibration.models.frames import with_frame_errors
from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel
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


# -- the whole model: frame errors in the joint origins ------------------------------
def geometric_model(rng: np.random.Generator, level: str = "geometric") -> KinematicModel:
    """Return a model with offsets of mrad, frame errors of 0.3 mm and 0.5 mrad (rows random)."""
    return KinematicModel(
        level=level,  # type: ignore[arg-type]
        offsets=rng.uniform(-3e-3, 3e-3, 6),
        frame_errors=np.hstack(
            [rng.uniform(-3e-4, 3e-4, (7, 3)), rng.uniform(-5e-4, 5e-4, (7, 3))]
        ),
        compliance=np.full(6, 2e-6) if level == "elastic" else np.zeros(6),
        covariance=None,
        prior_std=np.full(N_PARAMETERS, 2.5e-4),
    )


def check_corrected(robot: RobotModel, rng: np.random.Generator, trials: int = 3) -> None:
    """Check Pinocchio on the exported URDF against the frame errors plus the offsets (1e-9)."""
    for _ in range(trials):
        model = geometric_model(rng)
        q_read = random_q(robot, rng, 20)
        expected = chain_state(with_frame_errors(robot, model.frame_errors), q_read + model.offsets)
        got = tool0_in_base(calibrated_urdf(robot, model), q_read)
        np.testing.assert_allclose(got, expected.flange2base, rtol=0, atol=1e-9)
        # Not trivially equal: the frame errors alone move the flange by far more.
        offsets_only = chain_state(robot, q_read + model.offsets).flange2base
        assert np.max(np.abs(offsets_only - expected.flange2base)) > 1e-4


@pytest.mark.parametrize(("name", "seed"), [("ur5", 11), ("ur10e", 12)])
def test_a_dh_model_exports_its_frame_errors_in_the_joint_origins(name: str, seed: int) -> None:
    check_corrected(dh_model(name), np.random.default_rng(seed))


def test_a_urdf_model_exports_its_frame_errors_in_the_joint_origins(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(calibrated_urdf(dh_model("ur5"), np.zeros(6)), encoding="utf-8")
    check_corrected(from_urdf(path, "tool0"), np.random.default_rng(13))
    # Fixed joints inside the chain and after the flange, axes along x, y and -z.
    odd = tmp_path / "odd.urdf"
    odd.write_text(HAND_URDF, encoding="utf-8")
    check_corrected(from_urdf(odd, "tool0"), np.random.default_rng(14))
    # Every link and joint survives; only the chain's origins and the tip's change.
    patched = ET.fromstring(
        calibrated_urdf(from_urdf(odd, "tool0"), geometric_model(np.random.default_rng(1)))
    )
    original = ET.fromstring(HAND_URDF)
    assert [j.get("name") for j in patched.iter("joint")] == [
        j.get("name") for j in original.iter("joint")
    ]
    for name in ("mount", "spacer", "flange_joint", "camera_joint"):
        assert ET.tostring(patched.find(f"joint[@name='{name}']/origin")) == ET.tostring(
            original.find(f"joint[@name='{name}']/origin")
        ), name


def test_a_level_offsets_model_exports_as_its_offsets() -> None:
    robot = dh_model("ur5")
    offsets = np.array([0.01, -0.02, 0.0, 0.005, 0.0, 0.003])
    assert calibrated_urdf(robot, KinematicModel.offsets_only(offsets)) == calibrated_urdf(
        robot, offsets
    )


def test_a_flange_error_on_a_tip_without_a_fixed_joint_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(calibrated_urdf(dh_model("ur5"), np.zeros(6)), encoding="utf-8")
    robot = from_urdf(path, "wrist_3_link")  # the tip is joint 6's own link
    model = geometric_model(np.random.default_rng(2))
    with pytest.raises(ModelError, match="tip frame 'wrist_3_link' is joint 6's own link"):
        calibrated_urdf(robot, model)
    frames = model.frame_errors.copy()
    frames[6] = 0.0  # without a flange error there is nothing to put there
    calibrated_urdf(robot, KinematicModel(**{**_fields(model), "frame_errors": frames}))


def _fields(model: KinematicModel) -> dict:
    names = ("level", "offsets", "frame_errors", "compliance", "covariance", "prior_std")
    return {name: getattr(model, name) for name in names}


def test_the_json_carries_the_level_frame_errors_and_compliance() -> None:
    robot = dh_model("ur5")
    model = geometric_model(np.random.default_rng(5), "elastic")
    std = np.array([1e-4, 2e-4, 3e-4, 4e-4, 5e-4, np.nan])
    doc = json.loads(offsets_json(robot, model, std, np.isfinite(std)))
    assert doc["offsets"] == model.offsets.tolist()
    assert doc["std"] == [1e-4, 2e-4, 3e-4, 4e-4, 5e-4, None]
    assert doc["convention"] == "q_model = q_read + offsets" and doc["units"] == "rad"
    assert doc["level"] == "elastic"
    assert doc["frame_errors"] == model.frame_errors.tolist()
    assert doc["compliance"] == model.compliance.tolist() and doc["compliance_units"] == "rad/(N m)"
    assert "T = T_nominal exp(row)" in doc["frame_errors_convention"]
    offsets_only = json.loads(offsets_json(robot, model.offsets, std, np.isfinite(std)))
    assert offsets_only["level"] == "offsets" and offsets_only["frame_errors"] == [[0.0] * 6] * 7
    assert "ur_calibration" not in offsets_only
