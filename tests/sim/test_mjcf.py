"""The generated MJCF: compiles, steps without warnings, and matches the kinematic model."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from calibration.io.export import calibrated_urdf
from calibration.io.setup import CellSetup, load_setup
from calibration.models.kinematics import tcp_positions
from calibration.models.robots import from_urdf
from sim import mjcf
from sim.config import emulator_config
from sim.mjcf import Obstacle, SceneOptions
from tests.support.cells import EXAMPLE, EXAMPLES, setup_from_text

SCENES = {
    "stiff": SceneOptions(),
    "soft": SceneOptions(contact_solref=(0.02, 1.0)),
    "compliant": SceneOptions(compliance=True),
    "link-errors": SceneOptions(link_errors=(2e-4, -3e-4, 1e-4, 5e-5, -5e-5, 1e-4)),
    "obstacle": SceneOptions(
        obstacles=(Obstacle("fixture", (0.3, 0.3, 0.05), (0.05, 0.05, 0.05)),)
    ),
    # every placement off by a small rigid motion, on softer springs
    "frame-errors": SceneOptions(
        frame_errors=tuple((2e-4, -1e-4, 1e-4, 4e-4, -3e-4, 3e-4) for _ in range(7)),
        compliance=True,
        joint_stiffness=(5e4, 5e4, 3e4, 5e3, 5e3, 5e3),
    ),
    # examples/cell_realistic.toml's: compliance and link errors together.
    "realistic": emulator_config(load_setup(EXAMPLES / "cell_realistic.toml")).scene,
}


def _hold_and_step(model: mujoco.MjModel, q: np.ndarray, steps: int) -> mujoco.MjData:
    data = mujoco.MjData(model)
    names = [model.joint(i).name for i in range(model.njnt)]
    for k, name in enumerate(n for n in names if not n.endswith(mjcf.COMPLIANCE_SUFFIX)):
        data.qpos[model.joint(name).qposadr[0]] = q[k]
        data.ctrl[model.actuator(f"{name}_servo").id] = q[k]
    mujoco.mj_step(model, data, steps)
    return data


@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("which", ["cell", "three_plates"])
def test_every_scene_compiles_and_steps_without_warnings(request, which, scene):
    setup: CellSetup = request.getfixturevalue(which)
    model = mjcf.build_model(setup, SCENES[scene])
    data = _hold_and_step(model, np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2]), 500)
    assert model.opt.timestep == 0.001
    assert data.warning.number.sum() == 0, {
        mujoco.mjtWarning(i).name: int(n) for i, n in enumerate(data.warning.number) if n
    }
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qacc))
    assert np.max(np.abs(data.qvel)) < 1e-3  # gravity compensated and held


def test_everything_is_named_after_the_robot_model(cell):
    model = mjcf.build_model(cell, SceneOptions(compliance=True))
    for name in cell.robot.joint_names:
        assert model.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE
        assert model.joint(name + mjcf.COMPLIANCE_SUFFIX).type == mujoco.mjtJoint.mjJNT_HINGE
        assert model.actuator(name + "_servo").trntype == mujoco.mjtTrn.mjTRN_JOINT
    for site in (mjcf.FT_SITE, mjcf.TCP_SITE, mjcf.FLANGE_SITE):
        model.site(site)
    assert model.sensor(mjcf.FT_FORCE).dim == 3
    assert model.sensor(mjcf.FT_TORQUE).dim == 3
    assert model.geom("probe_tip").size[0] == pytest.approx(cell.probe.radius)
    assert model.geom(mjcf.plate_geom_name("plate0")).type == mujoco.mjtGeom.mjGEOM_BOX


def test_the_robot_builds_alone_without_the_scene(cell):
    robot = mjcf.robot_spec(cell.robot, cell.probe, SceneOptions()).compile()
    names = {robot.geom(i).name for i in range(robot.ngeom)}
    assert "probe_tip" in names and "table" not in names
    assert not any(n.startswith(mjcf.PLATE_PREFIX) for n in names)
    assert robot.nu == 6 and robot.nsensor == 2


HOSTILE_NAME = "a\"b<&'>/ </mujoco>"


def test_a_plate_name_with_markup_characters_builds_steps_and_is_found(cell):
    text = EXAMPLE.read_text(encoding="utf-8")
    setup = setup_from_text(text.replace('name = "plate0"', f"name = {json.dumps(HOSTILE_NAME)}"))
    assert setup.plates[0].name == HOSTILE_NAME
    model = mjcf.build_model(setup, SceneOptions())
    geom = model.geom(mjcf.plate_geom_name(HOSTILE_NAME))
    assert geom.type == mujoco.mjtGeom.mjGEOM_BOX
    assert 2 * geom.size[:2] == pytest.approx(setup.plates[0].size)
    data = _hold_and_step(model, np.array([0.3, -1.2, 1.5, -1.9, -1.57, 0.2]), 200)
    assert data.warning.number.sum() == 0 and np.all(np.isfinite(data.qpos))
    # The MJCF the spec writes escapes it: it reads back with the same plate geom.
    xml = mjcf.cell_spec(setup, SceneOptions()).to_xml()
    reread = mujoco.MjModel.from_xml_string(xml)
    assert reread.geom(mjcf.plate_geom_name(HOSTILE_NAME)).id == geom.id


def test_link_masses_are_a_ur5s(cell):
    model = mjcf.build_model(cell, SceneOptions())
    masses = [model.body(f"link{i + 1}").mass[0] for i in range(6)]
    assert masses == pytest.approx(mjcf.LINK_MASSES)
    assert model.body(mjcf.PROBE_BODY).mass[0] == pytest.approx(0.15)


def _tcp_in_mujoco(model: mujoco.MjModel, setup: CellSetup, q: np.ndarray) -> np.ndarray:
    data = mujoco.MjData(model)
    out = np.empty((len(q), 3))
    for row, angles in enumerate(q):
        for name, value in zip(setup.robot.joint_names, angles, strict=True):
            data.qpos[model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        out[row] = data.site(mjcf.TCP_SITE).xpos
    return out


def test_tip_equals_the_kinematic_model_at_the_same_angles(cell, three_plates):
    rng = np.random.default_rng(3)
    for setup in (cell, three_plates):
        q = rng.uniform(-np.pi, np.pi, (50, 6))
        model = mjcf.build_model(setup, SceneOptions())
        expected = tcp_positions(setup.robot, q, setup.probe.tcp_in_flange)
        assert np.max(np.abs(_tcp_in_mujoco(model, setup, q) - expected)) < 1e-9


def test_tip_matches_a_urdf_model_too(cell, tmp_path: Path):
    # A non-DH chain (URDF placements, rotated axes) goes through the same path.
    urdf = tmp_path / "ur5.urdf"
    urdf.write_text(calibrated_urdf(cell.robot, np.zeros(6)), encoding="utf-8")
    setup = replace(cell, robot=from_urdf(urdf))
    q = np.random.default_rng(4).uniform(-np.pi, np.pi, (30, 6))
    model = mjcf.build_model(setup, SceneOptions())
    expected = tcp_positions(setup.robot, q, setup.probe.tcp_in_flange)
    assert np.max(np.abs(_tcp_in_mujoco(model, setup, q) - expected)) < 1e-9


def test_link_errors_lengthen_the_links(cell):
    errors = (0.0, 1e-3, 0.0, 0.0, 0.0, 0.0)  # upper arm 1 mm longer
    placements = mjcf.true_placements(cell.robot, errors)
    nominal = mjcf.true_placements(cell.robot, None)
    grown = np.linalg.norm(placements[2][:3, 3]) - np.linalg.norm(nominal[2][:3, 3])
    assert grown == pytest.approx(1e-3, abs=1e-15)
    q = np.array([[0.3, -1.2, 1.5, -1.9, -1.57, 0.2]])
    moved = _tcp_in_mujoco(mjcf.build_model(cell, SceneOptions(link_errors=errors)), cell, q)
    shift = np.linalg.norm(moved - tcp_positions(cell.robot, q, cell.probe.tcp_in_flange))
    assert shift == pytest.approx(1e-3, rel=1e-9)  # a pure translation of the far chain


def test_link_errors_need_six_values(cell):
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        mjcf.true_placements(cell.robot, (0.1, 0.2))


def test_plates_are_boxes_whose_top_face_is_the_plate(three_plates):
    model = mjcf.build_model(three_plates, SceneOptions())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for plate in three_plates.plates:
        name = mjcf.plate_geom_name(plate.name)
        geom = data.geom(name)
        rot = geom.xmat.reshape(3, 3)
        top_center = geom.xpos + rot[:, 2] * model.geom(name).size[2]
        assert np.allclose(rot[:, 2], plate.normal, atol=1e-12)
        assert np.allclose(top_center, plate.point, atol=1e-12)
        assert 2 * model.geom(name).size[:2] == pytest.approx(plate.size)


def test_other_builtin_arms_build_and_hold():
    setup = setup_from_text(
        '[robot]\nmodel = "ur10"\n[probe]\ntcp = [0.0, 0.0, 0.1]\nradius = 0.005\n'
        '[[planes]]\nname = "p"\npoint = [0.6, 0.0, 0.05]\nnormal = [0.0, 0.0, 1.0]\n'
    )
    data = _hold_and_step(mjcf.build_model(setup, SceneOptions()), np.zeros(6), 100)
    assert data.warning.number.sum() == 0
