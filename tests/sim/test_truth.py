"""The emulated cell's hidden truth: frame and link errors, joint springs, plates not where said."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.errors import UnconfirmedContact
from calibration.models.frames import with_frame_errors
from calibration.models.kinematics import tcp_positions
from calibration.probing.procedure import probe_contacts
from sim import mjcf
from sim.config import emulator_config
from sim.emulator import Emulator, EmulatorConfig
from sim.mjcf import PlateError, SceneOptions
from tests.support.cells import OFFSETS, TILTED_OFF_AXIS, setup_from_text, true_height
from tests.support.paths import ROOT

# Of the size the example cells use: 0.1-0.25 mm and 0.3-0.45 mrad, mixed signs.
FRAME_ERRORS = np.array(
    [
        [1.5e-4, -2.0e-4, 1.0e-4, 3.0e-4, -4.0e-4, 3.5e-4],
        [-1.0e-4, 2.5e-4, -1.5e-4, -3.5e-4, 3.0e-4, -4.5e-4],
        [2.0e-4, -1.0e-4, 1.5e-4, 4.0e-4, -3.0e-4, 3.0e-4],
        [-2.5e-4, 1.5e-4, -1.0e-4, -3.0e-4, 4.5e-4, -3.5e-4],
        [1.0e-4, -1.5e-4, 2.5e-4, 3.5e-4, -3.5e-4, 4.0e-4],
        [-1.5e-4, 1.0e-4, -2.0e-4, -4.5e-4, 3.0e-4, -3.0e-4],
        [2.0e-4, -2.5e-4, 1.0e-4, 3.0e-4, -4.0e-4, 4.5e-4],
    ]
)
LINK_ERRORS = (2e-4, 1e-4, -1e-4, 1e-4, -2e-4, -1.3e-4)
Q_READ = np.array(
    [
        [0.3, -1.2, 1.5, -1.9, -1.57, 0.2],
        [-1.0, -0.8, 1.1, -2.2, 1.2, 2.5],
        [2.4, -2.0, -1.3, 0.4, -0.6, -3.0],
        [0.0, -1.57, 0.0, -1.57, 0.0, 0.0],
    ]
)


def _rows(errors: np.ndarray) -> str:
    return (
        "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in errors) + "]"
    )


def _lengthened(model, link_errors):
    """The nominal model with each link longer along itself (what link_errors always meant)."""
    chain = np.concatenate([model.joint_in_parent, model.flange_in_last[None]]).copy()
    for i, error in enumerate(link_errors):
        offset = chain[i + 1][:3, 3]
        chain[i + 1][:3, 3] = offset + error * offset / np.linalg.norm(offset)
    return replace(model, joint_in_parent=chain[:6], flange_in_last=chain[6], dh=None)


def test_the_true_tcp_is_the_nominal_model_with_the_frame_errors():
    setup = setup_from_text(TILTED_OFF_AXIS + f"\n[sim]\nframe_errors = {_rows(FRAME_ERRORS)}\n")
    config = emulator_config(setup)
    assert np.array_equal(config.scene.frame_errors, FRAME_ERRORS)
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0), config)
    truth = with_frame_errors(setup.robot, FRAME_ERRORS)
    expected = tcp_positions(truth, Q_READ + OFFSETS, setup.probe.tcp_in_flange)
    assert np.max(np.abs(emulator.true_tcp(Q_READ) - expected)) < 1e-9
    # and the errors are there to find: the nominal model is a millimetre off
    nominal = tcp_positions(setup.robot, Q_READ + OFFSETS, setup.probe.tcp_in_flange)
    assert np.min(np.linalg.norm(emulator.true_tcp(Q_READ) - nominal, axis=1)) > 3e-4


def test_link_errors_alone_still_lengthen_the_links():
    setup = setup_from_text(TILTED_OFF_AXIS + f"\n[sim]\nlink_errors = {list(LINK_ERRORS)}\n")
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0), emulator_config(setup))
    truth = _lengthened(setup.robot, LINK_ERRORS)
    expected = tcp_positions(truth, Q_READ + OFFSETS, setup.probe.tcp_in_flange)
    assert np.max(np.abs(emulator.true_tcp(Q_READ) - expected)) < 1e-9
    assert np.allclose(
        mjcf.true_placements(setup.robot, LINK_ERRORS),
        np.concatenate([truth.joint_in_parent, truth.flange_in_last[None]]),
        atol=1e-15,
    )


def test_frame_errors_come_after_the_link_errors(cell):
    both = mjcf.true_model(cell.robot, LINK_ERRORS, tuple(map(tuple, FRAME_ERRORS)))
    expected = with_frame_errors(_lengthened(cell.robot, LINK_ERRORS), FRAME_ERRORS)
    q = Q_READ + OFFSETS
    tcp = cell.probe.tcp_in_flange
    assert np.max(np.abs(tcp_positions(both, q, tcp) - tcp_positions(expected, q, tcp))) < 1e-12
    assert mjcf.true_model(cell.robot, None, None) is cell.robot


def _compliance_joints(model: mujoco.MjModel, setup) -> list[int]:
    return [model.joint(n + mjcf.COMPLIANCE_SUFFIX).id for n in setup.robot.joint_names]


def test_joint_stiffness_sets_the_springs_and_keeps_their_time_constant(cell):
    stiffness = (1e6, 5e5, 2e5, 5e3, 5e3, 1e3)
    model = mjcf.build_model(cell, SceneOptions(compliance=True, joint_stiffness=stiffness))
    ids = _compliance_joints(model, cell)
    assert np.allclose(model.jnt_stiffness[ids], stiffness)
    dofs = [model.jnt_dofadr[i] for i in ids]
    time_constant = np.array(mjcf.COMPLIANCE_DAMPING) / np.array(mjcf.COMPLIANCE_STIFFNESS)
    assert np.allclose(model.dof_damping[dofs] / np.array(stiffness), time_constant)
    default = mjcf.build_model(cell, SceneOptions(compliance=True))
    assert np.allclose(default.jnt_stiffness[ids], mjcf.COMPLIANCE_STIFFNESS)


@pytest.mark.parametrize("stiffness", [1e3, 1e7])
def test_the_springs_at_either_end_of_their_range_are_stable_in_contact(cell, stiffness):
    # A MuJoCo warning or a runaway speed would abort the run (SimulationUnstable).
    scene = SceneOptions(compliance=True, joint_stiffness=(stiffness,) * 6)
    emulator = Emulator(cell, OFFSETS, np.random.default_rng(0), EmulatorConfig(scene=scene))
    plan = sample_contact_poses(cell, 2, np.random.default_rng(21))
    result = probe_contacts(emulator, cell, plan)
    assert result.aborted is None
    if stiffness == 1e7:  # nearly rigid: on the true surface
        assert len(result) == 2
        assert np.max(np.abs(true_height(cell, emulator.true_tcp(result.q_read)))) < 1e-5
    else:
        # 1e3 N m/rad at the base gives way by about a millimetre under 5 N at
        # half a metre: more than the confirming touch allows, so it refuses.
        assert [type(f.error) for f in result.failures] == [UnconfirmedContact] * 2


# 2 mm up, 5 mrad of tilt: the true and the said planes are 0.9-3.1 mm apart over
# the plate (0.15 m either side of its point, 0.21 m to a corner).
SHIFTED = PlateError(name="plate0", shift=0.002, tilt=(0.004, -0.003))


def test_a_shifted_and_tilted_plate_is_where_its_error_says(cell):
    (plate,) = cell.plates
    (true,) = mjcf.true_plates(cell, SceneOptions(plate_errors=(SHIFTED,)))
    assert np.allclose(true.point, plate.point + 0.002 * plate.normal, atol=1e-15)
    u, v = plate.axes()
    # turning by 0.004 about u and -0.003 about v tips the normal by -0.004 v - 0.003 u
    assert np.allclose(true.normal - plate.normal, -0.004 * v - 0.003 * u, atol=2e-5)
    assert np.linalg.norm(true.normal) == pytest.approx(1.0, abs=1e-15)
    assert np.arccos(true.normal @ plate.normal) == pytest.approx(0.005, rel=1e-6)
    model = mjcf.build_model(cell, SceneOptions(plate_errors=(SHIFTED,)))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom = data.geom(mjcf.plate_geom_name(plate.name))
    rot = geom.xmat.reshape(3, 3)
    assert np.allclose(rot[:, 2], true.normal, atol=1e-12)
    top = geom.xpos + rot[:, 2] * model.geom(mjcf.plate_geom_name(plate.name)).size[2]
    assert np.allclose(top, true.point, atol=1e-12)


def test_a_plate_error_must_name_a_plate_of_the_setup(cell):
    with pytest.raises(ValueError, match=r"plates the setup does not have: \['wall'\]"):
        mjcf.build_model(cell, SceneOptions(plate_errors=(PlateError(name="wall"),)))


def test_a_contact_on_a_shifted_plate_lands_on_the_true_plane(cell):
    text = TILTED_OFF_AXIS + "\n[sim.plates.plate0]\nshift = 0.002\ntilt = [0.004, -0.003]\n"
    setup = setup_from_text(text)
    config = replace(EmulatorConfig(), scene=emulator_config(setup).scene)  # noise off
    assert config.scene.plate_errors == (SHIFTED,)
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0), config)
    (true,) = emulator.true_plates()
    assert not true.point.flags.writeable
    plan = sample_contact_poses(setup, 4, np.random.default_rng(21))
    result = probe_contacts(emulator, setup, plan)
    assert len(result) == 4
    tcp = emulator.true_tcp(result.q_read)
    on_true = tcp @ true.normal - true.plane_height(setup.probe.radius)
    on_said = true_height(setup, tcp)
    assert np.max(np.abs(on_true)) < 20e-6
    assert np.min(np.abs(on_said)) > 9e-4  # see SHIFTED


def test_nothing_outside_the_emulator_reads_the_hidden_truth():
    # The identification, the monitors and the service see the setup's robot,
    # probe, plates and distances; [sim] is read by sim.config alone (and the
    # setup loader keeps it raw for it).
    readers = sorted(
        str(path.relative_to(ROOT))
        for package in ("calibration", "monitors", "service")
        for path in (ROOT / package).rglob("*.py")
        if "sim_table" in path.read_text(encoding="utf-8")
    )
    assert readers == ["calibration/io/setup.py"]
