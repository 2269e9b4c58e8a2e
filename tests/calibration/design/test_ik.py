"""Inverse kinematics of the probe: targets reached, stand-offs straight back, failures named."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.ik import solve_ik, standoff_joints, standoff_solutions
from calibration.design.sampler import sample_contact_poses
from calibration.errors import IKFailed
from calibration.models.kinematics import tcp_pose_jacobian
from tests.support.cells import TILTED_OFF_AXIS, cell


@pytest.fixture(scope="module")
def setup():
    return cell(TILTED_OFF_AXIS)


@pytest.fixture(scope="module")
def plan(setup):
    return sample_contact_poses(setup, 5, np.random.default_rng(21))


def test_solve_ik_reaches_poses_of_known_configurations(setup):
    rng = np.random.default_rng(7)
    q_true = rng.uniform(-2.5, 2.5, (50, 6))
    tcp, rot, _ = tcp_pose_jacobian(setup.robot, q_true, setup.probe.tcp_in_flange)
    q, converged = solve_ik(setup, tcp, rot, q_true + rng.normal(0, 0.05, q_true.shape))
    assert np.all(converged)
    tcp_ik, rot_ik, _ = tcp_pose_jacobian(setup.robot, q, setup.probe.tcp_in_flange)
    np.testing.assert_allclose(tcp_ik, tcp, atol=1e-10)
    np.testing.assert_allclose(rot_ik, rot, atol=1e-10)
    assert np.all(np.abs(q) <= np.pi)  # wrapped


def test_an_unreachable_target_does_not_converge(setup):
    rot = np.eye(3)[None]
    _, converged = solve_ik(setup, np.array([[3.0, 0.0, 0.5]]), rot, np.zeros((1, 6)))
    assert not converged[0]


def test_standoff_is_straight_back_with_the_same_orientation(setup, plan):
    q = standoff_joints(setup, plan.q, plan.approach, 0.02)
    tcp0, rot0, _ = tcp_pose_jacobian(setup.robot, plan.q, setup.probe.tcp_in_flange)
    tcp1, rot1, _ = tcp_pose_jacobian(setup.robot, q, setup.probe.tcp_in_flange)
    np.testing.assert_allclose(tcp1 - tcp0, -0.02 * plan.approach, atol=1e-10)
    np.testing.assert_allclose(rot1, rot0, atol=1e-10)
    assert np.max(np.abs(q - plan.q)) < 0.2  # the same branch, unwrapped onto it


def test_an_unreachable_standoff_is_reported_per_pose_or_raised(setup, plan):
    _, near = standoff_solutions(setup, plan.q, plan.approach, 0.05)
    _, far = standoff_solutions(setup, plan.q, plan.approach, 2.0)  # 2 m up: out of reach
    assert near.all() and not far.any()
    with pytest.raises(IKFailed, match=r"no stand-off 2000 mm above poses \[0\]"):
        standoff_joints(setup, plan.q[:1], plan.approach[:1], 2.0)
