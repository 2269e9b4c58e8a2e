"""The placement errors of calibration.models.frames against Pinocchio and the joint offsets."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from calibration.models.frames import N_PLACEMENTS, check_frame_errors, with_frame_errors
from calibration.models.kinematics import tcp_positions
from calibration.models.robots import dh_model

TCP = np.array([0.03, 0.0, 0.10])


def _configurations(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, (n, 6))


def test_a_turn_of_a_joint_placement_about_its_z_is_that_joints_offset():
    nominal = dh_model("ur5")
    q = _configurations(20)
    for row in range(6):
        errors = np.zeros((N_PLACEMENTS, 6))
        errors[row, 5] = 0.01
        turned = q.copy()
        turned[:, row] += 0.01
        moved = tcp_positions(with_frame_errors(nominal, errors), q, TCP)
        np.testing.assert_allclose(moved, tcp_positions(nominal, turned, TCP), atol=1e-12)


def test_the_errors_are_post_multiplied_in_each_placements_own_frame():
    nominal = dh_model("ur10e")
    errors = np.random.default_rng(1).normal(0.0, [1e-3] * 3 + [1e-2] * 3, (N_PLACEMENTS, 6))
    model = with_frame_errors(nominal, errors)
    oracle = nominal.pinocchio_model(TCP)
    for i in range(6):
        placement = oracle.jointPlacements[i + 1] * pin.exp6(pin.Motion(errors[i]))
        oracle.jointPlacements[i + 1] = placement
    flange = oracle.getFrameId("flange")
    tcp_frame = oracle.getFrameId("tcp")
    oracle.frames[flange].placement = oracle.frames[flange].placement * pin.exp6(
        pin.Motion(errors[6])
    )
    oracle.frames[tcp_frame].placement = oracle.frames[flange].placement * pin.SE3(np.eye(3), TCP)
    data = oracle.createData()
    for q in _configurations(10, seed=2):
        pin.framesForwardKinematics(oracle, data, q)
        expected = data.oMf[tcp_frame].translation
        np.testing.assert_allclose(tcp_positions(model, q[None], TCP)[0], expected, atol=1e-12)
    assert model.dh is None  # no longer the nominal DH table


def test_zero_errors_leave_the_model_as_it_is_and_bad_shapes_are_refused():
    nominal = dh_model("ur5")
    assert with_frame_errors(nominal, np.zeros((7, 6))) is nominal
    with pytest.raises(ValueError, match="7 rows of 6"):
        check_frame_errors(np.zeros((6, 6)))
    with pytest.raises(ValueError, match="finite"):
        check_frame_errors(np.full((7, 6), np.nan))
