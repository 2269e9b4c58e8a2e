"""The batched kernel against Pinocchio's forward kinematics and frame Jacobian."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from calibration.io.export import calibrated_urdf
from calibration.models.kinematics import (
    tcp_along_normals,
    tcp_pose_jacobian,
    tcp_position_jacobian,
    tcp_positions,
)
from calibration.models.robots import BUILTIN_MODELS, RobotModel, dh_model, from_urdf

TCP = np.array([0.03, -0.02, 0.11])


def _oracle(model: RobotModel, q: np.ndarray, tcp: np.ndarray, pin_model=None, frame="tcp"):
    pm = pin_model if pin_model is not None else model.pinocchio_model(tcp)
    data = pm.createData()
    fid = pm.getFrameId(frame)
    positions, jacobians, rotations = [], [], []
    for row in q:
        pin.forwardKinematics(pm, data, row)
        pin.updateFramePlacements(pm, data)
        jac = pin.computeFrameJacobian(pm, data, row, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        positions.append(data.oMf[fid].translation.copy())
        rotations.append(data.oMf[fid].rotation.copy())
        jacobians.append(jac.copy())
    return np.array(positions), np.array(rotations), np.array(jacobians)


@pytest.mark.parametrize("name", BUILTIN_MODELS)
def test_kernel_matches_pinocchio_for_every_builtin_model(name):
    model = dh_model(name)
    q = np.random.default_rng(7).uniform(model.lower, model.upper, (25, 6))
    p, rot, jac6 = tcp_pose_jacobian(model, q, TCP)
    p_ref, rot_ref, jac_ref = _oracle(model, q, TCP)
    np.testing.assert_allclose(p, p_ref, atol=1e-10)
    np.testing.assert_allclose(rot, rot_ref, atol=1e-10)
    np.testing.assert_allclose(jac6, jac_ref, atol=1e-10)
    p2, jac3 = tcp_position_jacobian(model, q, TCP)
    np.testing.assert_allclose(p2, p_ref, atol=1e-10)
    np.testing.assert_allclose(jac3, jac_ref[:, :3], atol=1e-10)


def test_ur5_matches_the_published_dh_values():
    model = dh_model("ur5")
    # By hand from the DH table at zero angles: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
    flange = tcp_positions(model, np.zeros((1, 6)), np.zeros(3))[0]
    expected = [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465]
    np.testing.assert_allclose(flange, expected, atol=1e-12)


def test_kernel_matches_pinocchio_on_a_urdf_with_mixed_axes(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_mixed_axis_urdf())
    model = from_urdf(urdf, "tool0")
    pm = pin.buildModelFromUrdf(str(urdf))
    # The oracle is Pinocchio's own URDF model; a TCP frame is added on tool0.
    tool = pm.frames[pm.getFrameId("tool0")]
    pm.addFrame(
        pin.Frame(
            "tcp",
            tool.parentJoint,
            tool.placement * pin.SE3(np.eye(3), TCP),
            pin.FrameType.OP_FRAME,
        )
    )
    q = np.random.default_rng(3).uniform(-2.5, 2.5, (20, 6))
    p, rot, jac6 = tcp_pose_jacobian(model, q, TCP)
    p_ref, rot_ref, jac_ref = _oracle(model, q, TCP, pin_model=pm)
    np.testing.assert_allclose(rot, rot_ref, atol=1e-10)
    np.testing.assert_allclose(p, p_ref, atol=1e-10)
    np.testing.assert_allclose(jac6, jac_ref, atol=1e-10)


def test_urdf_export_of_a_dh_model_reloads_to_the_same_kinematics(tmp_path):
    path = tmp_path / "ur10e.urdf"
    path.write_text(calibrated_urdf(dh_model("ur10e"), np.zeros(6)))
    model = from_urdf(path, "tool0")
    q = np.random.default_rng(1).uniform(-3, 3, (10, 6))
    np.testing.assert_allclose(
        tcp_positions(model, q, TCP), tcp_positions(dh_model("ur10e"), q, TCP), atol=1e-10
    )


def test_height_rows_equal_normal_times_jacobian():
    model = dh_model("ur5e")
    rng = np.random.default_rng(11)
    q = rng.uniform(-3, 3, (30, 6))
    normals = rng.normal(size=(30, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tcp, rows = tcp_along_normals(model, q, TCP, normals)
    p, jac = tcp_position_jacobian(model, q, TCP)
    np.testing.assert_allclose(tcp, p, atol=1e-14)
    np.testing.assert_allclose(rows, np.einsum("nk,nkj->nj", normals, jac), atol=1e-14)


def test_jacobian_matches_finite_differences():
    model = dh_model("ur5")
    q = np.random.default_rng(5).uniform(-3, 3, (8, 6))
    _, jac = tcp_position_jacobian(model, q, TCP)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        fd = (tcp_positions(model, q + dq, TCP) - tcp_positions(model, q - dq, TCP)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-8)


def test_bad_joint_array_shape_is_rejected():
    with pytest.raises(ValueError, match=r"shape \(n, 6\)"):
        tcp_positions(dh_model("ur5"), np.zeros((4, 5)), TCP)


def _mixed_axis_urdf() -> str:
    """Return a 6-joint arm whose axes are x, y, z and unaligned, with a fixed joint."""
    joints = [
        ("j1", "0 0 0.1", "0 0 0", "0 0 1"),
        ("j2", "0 0.05 0.08", "0.1 0 0", "0 1 0"),
        ("j3", "0.3 0 0", "0 0.2 0", "0 1 0"),
        ("j4", "0.25 0 0.02", "0 0 0.3", "1 0 0"),
        ("j5", "0.05 0 0", "0 0 0", "0 0.6 0.8"),
        ("j6", "0.04 0.01 0", "0.1 0.2 0.3", "1 0 0"),
    ]
    links = "".join(f'<link name="l{i}"/>' for i in range(7)) + '<link name="tool0"/>'
    body = "".join(
        f'<joint name="{n}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
        f'<limit lower="-3.14" upper="3.14" effort="10" velocity="1"/></joint>'
        for i, (n, xyz, rpy, axis) in enumerate(joints)
    )
    tool = (
        '<joint name="flange" type="fixed"><parent link="l6"/><child link="tool0"/>'
        '<origin xyz="0.02 0 0.05" rpy="0 -1.5707963 0"/></joint>'
    )
    return f'<?xml version="1.0"?><robot name="mixed">{links}{body}{tool}</robot>'


def test_the_z_chain_is_public_and_read_only():
    model = dh_model("ur5")
    chain = model.z_chain
    assert chain.shape == (7, 4, 4)
    with pytest.raises(ValueError, match="read-only"):
        chain[0, 0, 3] = 1.0
    # chain[0] Rz(q1) chain[1] ... Rz(q6) chain[6] is the flange pose.
    q = np.random.default_rng(2).uniform(-np.pi, np.pi, 6)
    flange = chain[0]
    for i in range(6):
        c, s = np.cos(q[i]), np.sin(q[i])
        turn = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        flange = flange @ turn @ chain[i + 1]
    pm = model.pinocchio_model()
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, q)
    np.testing.assert_allclose(flange, data.oMf[pm.getFrameId("flange")].homogeneous, atol=1e-12)


@pytest.mark.parametrize("name", ["joint_in_parent", "joint_axes", "flange_in_last", "lower"])
def test_a_model_cannot_be_changed_under_its_chain(name):
    source = np.array(getattr(dh_model("ur5"), name))
    model = dh_model("ur5")
    with pytest.raises(ValueError, match="read-only"):
        getattr(model, name)[...] = 0.0
    np.testing.assert_array_equal(getattr(model, name), source)


def test_a_model_copies_the_arrays_it_is_given():
    nominal = dh_model("ur5")
    placements = np.array(nominal.joint_in_parent)
    model = RobotModel(
        name="copy",
        joint_in_parent=placements,
        joint_axes=np.array(nominal.joint_axes),
        flange_in_last=np.array(nominal.flange_in_last),
        lower=np.array(nominal.lower),
        upper=np.array(nominal.upper),
        joint_names=nominal.joint_names,
    )
    placements[1, 0, 3] += 1.0  # the caller's array changes; the model does not
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, (5, 6))
    np.testing.assert_array_equal(tcp_positions(model, q, TCP), tcp_positions(nominal, q, TCP))
