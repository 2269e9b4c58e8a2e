"""A UR arm's calibration.conf: DH deltas fitted to the corrected model, and the fit they report.

The controller's model is standard DH with the deltas added; the tests read
the written text back (:func:`parse_ur_calibration`) and evaluate that model
at the joint readings against the corrected model at ``q_read + offsets``.
Where the model's errors are DH deltas, the fit is exact (1e-9 m, and 1e-9
rad); where they are not (a tilted base, most of a flange error), the
controller's model agrees within the reported fit, which is measured at 2000
configurations other than the fit's: over another 300 drawn the same way the
largest error may exceed the largest of those 2000 only by chance, and the
25 % margin allowed here is far wider than such a sample maximum moves.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from calibration.errors import InputError, ModelError
from calibration.io.export import (
    DELTA_NAMES,
    calibrated_urdf,
    parse_ur_calibration,
    ur_calibration,
    ur_controller_model,
    ur_family,
)
from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel
from calibration.models.kinematics import chain_state
from calibration.models.robots import RobotModel, dh_model, from_urdf
from tests.calibration.io.test_export import HAND_URDF, geometric_model
from tests.support.kinematics import dh_frame_errors

MARGIN = 1.25


def _model(offsets: np.ndarray, frame_errors: np.ndarray) -> KinematicModel:
    return KinematicModel(
        level="geometric",
        offsets=offsets,
        frame_errors=frame_errors,
        compliance=np.zeros(6),
        covariance=None,
        prior_std=np.full(N_PARAMETERS, 2.5e-4),
    )


def _controller(text: str) -> RobotModel:
    return ur_controller_model("ur5", parse_ur_calibration(text, "calibration.conf"))


def _q(robot: RobotModel, seed: int, n: int = 300) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (n, 6))


def _errors(controller: RobotModel, robot: RobotModel, model: KinematicModel, q: np.ndarray):
    """Return the flange position [m] and orientation [rad] errors at readings ``q``."""
    got = chain_state(controller, q).flange2base
    want = chain_state(model.robot_model(robot), q + model.offsets).flange2base
    position = np.linalg.norm(got[:, :3, 3] - want[:, :3, 3], axis=1)
    relative = np.einsum("nij,nkj->nik", got[:, :3, :3], want[:, :3, :3])
    angle = np.array([np.linalg.norm(pin.log3(r)) for r in relative])
    return position, angle


def test_dh_expressible_errors_round_trip_exactly():
    nominal = dh_model("ur5")
    rng = np.random.default_rng(0)
    deltas = np.vstack(
        [rng.normal(0, 5e-4, (1, 6)), rng.normal(0, 3e-4, (2, 6)), rng.normal(0, 5e-4, (1, 6))]
    )
    perturbed, frame_errors = dh_frame_errors(nominal, deltas)
    model = _model(rng.normal(0, 2e-3, 6), frame_errors)
    q = _q(nominal, 1)
    # The construction: the nominal with these errors is the perturbed table.
    np.testing.assert_allclose(
        chain_state(model.robot_model(nominal), q).flange2base,
        chain_state(perturbed, q).flange2base,
        atol=1e-12,
    )
    ur = ur_calibration(nominal, model)
    assert ur.family == "ur5"
    assert ur.fit_max_m < 1e-9 and ur.fit_max_rad < 1e-9
    position, angle = _errors(_controller(ur.conf_text()), nominal, model, q)
    assert np.max(position) < 1e-9 and np.max(angle) < 1e-9
    # The offsets are in delta_theta: the controller reads q as zerocal does. Parameters
    # off the parallel axes are unique, so the fit finds them as they were made.
    np.testing.assert_allclose(
        ur.delta_theta[[0, 4, 5]], (deltas[0] + model.offsets)[[0, 4, 5]], atol=1e-9
    )
    np.testing.assert_allclose(ur.delta_alpha, deltas[3], atol=1e-9)


def test_a_general_model_agrees_within_the_reported_fit():
    nominal = dh_model("ur5")
    model = geometric_model(np.random.default_rng(3))
    ur = ur_calibration(nominal, model)
    position, angle = _errors(_controller(ur.conf_text()), nominal, model, _q(nominal, 4))
    assert np.sqrt(np.mean(position**2)) <= MARGIN * ur.fit_rms_m
    assert np.max(position) <= MARGIN * ur.fit_max_m
    assert np.max(angle) <= MARGIN * ur.fit_max_rad
    # The deltas are worth writing: the nominal table with the offsets alone is far worse.
    bare = ur_controller_model("ur5", {name: np.zeros(6) for name in DELTA_NAMES})
    offsets_only = ur_controller_model(
        "ur5", {**{name: np.zeros(6) for name in DELTA_NAMES}, "delta_theta": model.offsets}
    )
    worse, _ = _errors(offsets_only, nominal, model, _q(nominal, 4))
    assert np.sqrt(np.mean(worse**2)) > 1.5 * ur.fit_rms_m
    assert _errors(bare, nominal, model, _q(nominal, 4))[0].max() > ur.fit_max_m


def test_a_base_tilt_is_not_a_dh_delta_and_the_fit_says_so():
    """The controller's base is joint 1's frame: a tilt of the arm on its base stays unfitted."""
    nominal = dh_model("ur5")
    tilted = np.zeros((7, 6))
    tilted[0, 3] = 5e-4  # 0.5 mrad about the base's x
    model = _model(np.zeros(6), tilted)
    ur = ur_calibration(nominal, model)
    # Some of it is taken up by the links, not all: a UR5 reaches about 0.9 m.
    assert 2e-5 < ur.fit_rms_m < 5e-4 and ur.fit_max_rad > 1e-4
    position, _ = _errors(_controller(ur.conf_text()), nominal, model, _q(nominal, 5))
    assert np.max(position) <= MARGIN * ur.fit_max_m


def test_a_urdf_of_the_controller_kinematics_is_its_family_and_round_trips(tmp_path: Path):
    """The setup's model is the controller's own (``zerocal ur-model``), a URDF: deltas add up."""
    nominal = dh_model("ur5")
    rng = np.random.default_rng(6)
    factory = np.vstack(
        [rng.normal(0, 4e-4, (1, 6)), rng.normal(0, 2e-4, (2, 6)), rng.normal(0, 4e-4, (1, 6))]
    )
    controller, _ = dh_frame_errors(nominal, factory)
    path = tmp_path / "controller.urdf"
    path.write_text(calibrated_urdf(controller, np.zeros(6)), encoding="utf-8")
    robot = from_urdf(path, "tool0")
    assert ur_family(robot) == "ur5"
    model = KinematicModel.offsets_only(rng.normal(0, 2e-3, 6))
    ur = ur_calibration(robot, model)
    assert ur.fit_max_m < 1e-9
    position, angle = _errors(_controller(ur.conf_text()), robot, model, _q(robot, 7))
    assert np.max(position) < 1e-9 and np.max(angle) < 1e-9


def test_the_conf_is_the_mounting_section_with_exact_floats():
    ur = ur_calibration(dh_model("ur5"), geometric_model(np.random.default_rng(8)))
    text = ur.conf_text()
    doc = tomllib.loads(text)
    assert set(doc) == {"mounting"} and set(doc["mounting"]) == set(DELTA_NAMES)
    read = parse_ur_calibration(text, "calibration.conf")
    for name in DELTA_NAMES:
        np.testing.assert_array_equal(read[name], getattr(ur, name))
    assert f"max {ur.fit_max_m:.3g} m" in text
    json_doc = ur.to_json()
    assert json_doc["family"] == "ur5" and json_doc["fit_max_m"] == ur.fit_max_m
    assert (
        ur_calibration(dh_model("ur5"), geometric_model(np.random.default_rng(8))).conf_text()
        == text
    )


def test_a_controller_file_with_more_keys_is_read(tmp_path: Path):
    text = (
        "[mounting]\n"
        "delta_theta = [ 1e-05, -0.4, 4.9, 1.7, -2e-05, 1e-07]\n"
        "delta_a = [ 0.0001, 0.006, 0.0008, 2e-05, 3e-05, 0]\n"
        "delta_d = [ 0.0001, 31.5, -53.4, 21.8, -1e-05, 0.0003]\n"
        "delta_alpha = [ -0.0003, 0.0016, 0.0055, -0.0002, -0.0013, 0]\n"
        "joint_checksum = [ 1, 2, 3, 4, 5, 6]\n"
        "calibration_status = 2\n"
    )
    read = parse_ur_calibration(text, "calibration.conf")
    assert read["delta_d"][1] == 31.5 and read["delta_a"][5] == 0.0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[mounting\n", "not a calibration.conf"),
        ("delta_a = [0, 0, 0, 0, 0, 0]\n", r"no \[mounting\] section"),
        ("[mounting]\ndelta_theta = [0, 0, 0]\n", r"\[mounting\] delta_theta must be 6 finite"),
        ("[mounting]\ndelta_theta = [0, 0, 0, 0, 0, nan]\n", "delta_theta must be 6 finite"),
        ("[mounting]\ndelta_theta = [0, 0, 0, 0, 0, true]\n", "delta_theta must be 6 finite"),
    ],
)
def test_a_bad_conf_is_refused_naming_the_file(text: str, message: str):
    with pytest.raises(InputError, match=message) as caught:
        parse_ur_calibration(text, "cell/calibration.conf")
    assert "cell/calibration.conf" in str(caught.value)


def test_an_arm_that_is_not_a_ur_is_refused(tmp_path: Path):
    path = tmp_path / "odd.urdf"
    path.write_text(HAND_URDF, encoding="utf-8")
    with pytest.raises(ModelError, match=r"not a UR arm: its flange is .* mm or more from every"):
        ur_calibration(from_urdf(path, "tool0"), KinematicModel.offsets_only(np.zeros(6)))


def test_a_tip_frame_turned_from_the_ur_flange_is_refused(tmp_path: Path):
    text = calibrated_urdf(dh_model("ur5"), np.zeros(6)).replace(
        "</robot>",
        '  <link name="flange"/>\n'
        '  <joint name="ros_flange" type="fixed"><parent link="tool0"/><child link="flange"/>'
        '<origin xyz="0 0 0" rpy="0 -1.5707963267948966 -1.5707963267948966"/></joint>\n'
        "</robot>",
    )
    path = tmp_path / "ros.urdf"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(
        ModelError, match=r"tip frame 'flange' is turned up to [0-9.]+ rad from the ur5 flange"
    ):
        ur_calibration(from_urdf(path, "flange"), KinematicModel.offsets_only(np.zeros(6)))
