"""The contact-pose sampler: on the plane, in the cone, in the limits, clear, diverse."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design import sampler
from calibration.design.ik import DEFAULT_CLEARANCE, DEFAULT_STANDOFF, standoff_solutions
from calibration.design.sampler import SKIP_REASONS, contacts_from_poses, sample_contact_poses
from calibration.errors import IKFailed, InputError
from calibration.models.kinematics import chain_state
from tests.support.cells import HORIZONTAL_AXIAL, THREE_PLATES, TILTED_OFF_AXIS, cell

CONE_DEG = 25.0


@pytest.fixture(scope="module")
def three_plate_poses():
    setup = cell(THREE_PLATES)
    return setup, sample_contact_poses(setup, 90, np.random.default_rng(21), cone_deg=CONE_DEG)


def test_probe_centres_lie_on_the_calibration_planes(three_plate_poses):
    setup, poses = three_plate_poses
    state = chain_state(setup.robot, poses.q)
    tcp = state.point(setup.probe.tcp_in_flange)
    for i, k in enumerate(poses.plate_index):
        plate = setup.plates[k]
        height = plate.normal @ tcp[i] - plate.plane_height(setup.probe.radius)
        assert abs(height) < 1e-10
        u, v = plate.axes()
        rel = tcp[i] - plate.point
        assert abs(rel @ u) <= plate.size[0] / 2 and abs(rel @ v) <= plate.size[1] / 2
    np.testing.assert_allclose(tcp, poses.tcp, atol=1e-10)


def test_tool_axis_stays_in_the_cone_and_joints_in_their_limits(three_plate_poses):
    setup, poses = three_plate_poses
    tool_axis = chain_state(setup.robot, poses.q).flange2base[:, :3, 2]
    angle = np.degrees(np.arccos(np.clip(np.sum(tool_axis * poses.approach, axis=1), -1, 1)))
    assert np.all(angle <= CONE_DEG + 1e-6)
    assert np.all(setup.robot.within_limits(poses.q))


def test_plates_are_used_evenly(three_plate_poses):
    _, poses = three_plate_poses
    assert np.bincount(poses.plate_index).tolist() == [30, 30, 30]


def test_several_arm_branches_occur(three_plate_poses):
    _, poses = three_plate_poses
    elbow = np.sign(np.sin(poses.q[:, 2]))
    wrist = np.sign(np.sin(poses.q[:, 4]))
    branches = {(int(e), int(w)) for e, w in zip(elbow, wrist, strict=True)}
    assert len(branches) >= 3


def test_no_arm_point_reaches_into_a_plate(three_plate_poses):
    setup, poses = three_plate_poses
    origins = chain_state(setup.robot, poses.q).origins
    for plate in setup.plates:
        u, v = plate.axes()
        rel = origins - plate.point
        over = (np.abs(rel @ u) < plate.size[0] / 2) & (np.abs(rel @ v) < plate.size[1] / 2)
        assert not np.any(over & (rel @ plate.normal < 0.05))


def test_same_seed_same_poses_other_seed_other_poses():
    setup = cell(TILTED_OFF_AXIS)
    a = sample_contact_poses(setup, 10, np.random.default_rng(5))
    b = sample_contact_poses(setup, 10, np.random.default_rng(5))
    c = sample_contact_poses(setup, 10, np.random.default_rng(6))
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.allclose(a.q, c.q)


def test_noise_follows_the_papers_model():
    setup = cell(TILTED_OFF_AXIS)
    poses = sample_contact_poses(setup, 200, np.random.default_rng(1))
    true = np.array([0.01, -0.01, 0.0, 0.0, 0.0, 0.0])
    samples = contacts_from_poses(setup, poses, true, np.random.default_rng(2), q_noise=1e-3)
    deviation = samples.q_read - (poses.q - true)
    assert np.all(np.abs(deviation) <= 1e-3) and np.std(deviation) > 0.5e-3


def test_an_unreachable_plate_is_a_clear_error_naming_it():
    setup = cell(TILTED_OFF_AXIS, plate0={"point": [3.0, 0.0, 0.1]})
    with pytest.raises(IKFailed, match=r"plate 'plate0': none of its 5 .*out of reach 5"):
        sample_contact_poses(setup, 5, np.random.default_rng(0), max_rounds=2)


def test_one_unreachable_plate_among_reachable_ones_is_named():
    setup = cell(THREE_PLATES, wall={"point": [0.0, 1.2, 0.35]})
    with pytest.raises(IKFailed, match="plate 'wall'"):
        sample_contact_poses(setup, 9, np.random.default_rng(0), max_rounds=2)


@pytest.fixture(scope="module")
def half_out_of_reach():
    """A table whose far half (x 0.55..1.05 m) is mostly beyond a UR5's reach; one try each."""
    setup = cell(HORIZONTAL_AXIAL, table={"point": [0.8, 0.0, 0.05], "size": [0.5, 0.3]})
    return setup, sample_contact_poses(setup, 60, np.random.default_rng(3), max_rounds=1)


def test_poses_out_of_reach_are_skipped_and_counted_not_the_whole_plate(half_out_of_reach):
    setup, poses = half_out_of_reach
    assert set(poses.skipped) == {"table"}
    assert set(poses.skipped["table"]) <= set(SKIP_REASONS)
    assert poses.skipped["table"]["out of reach"] > 0
    assert len(poses) + poses.n_skipped == 60 and 0 < poses.n_skipped < 60
    summary = poses.skipped_summary()
    assert summary.startswith(f"skipped {poses.n_skipped} of 60 requested poses: table ")
    # What was placed is valid: on the plane, in the limits, with both stand-offs.
    tcp = chain_state(setup.robot, poses.q).point(setup.probe.tcp_in_flange)
    plate = setup.plates[0]
    assert np.max(np.abs(tcp @ plate.normal - plate.plane_height(setup.probe.radius))) < 1e-10
    assert np.all(setup.robot.within_limits(poses.q))
    for distance in (DEFAULT_STANDOFF, DEFAULT_CLEARANCE):
        _, reached = standoff_solutions(setup, poses.q, poses.approach, distance)
        assert np.all(reached)


def test_more_tries_place_what_one_try_skipped(half_out_of_reach):
    setup, _ = half_out_of_reach
    poses = sample_contact_poses(setup, 60, np.random.default_rng(3))  # 20 tries each
    assert len(poses) == 60 and poses.n_skipped == 0 and poses.skipped_summary() == ""


def test_a_pose_without_a_stand_off_is_skipped_with_that_reason():
    setup = cell(TILTED_OFF_AXIS)
    # 2 m above the plate is out of reach from every contact pose.
    with pytest.raises(IKFailed, match=r"no stand-off 4"):
        sample_contact_poses(setup, 4, np.random.default_rng(0), max_rounds=1, standoffs=(2.0,))
    poses = sample_contact_poses(setup, 4, np.random.default_rng(0), standoffs=())
    assert len(poses) == 4


def test_batches_cover_every_request_and_report_progress(monkeypatch):
    setup = cell(TILTED_OFF_AXIS)
    monkeypatch.setattr(sampler, "BATCH_TARGETS", 4)  # 10 requests: batches of 4, 4, 2
    seen: list[tuple[int, int]] = []
    poses = sample_contact_poses(
        setup, 10, np.random.default_rng(8), progress=lambda done, n: seen.append((done, n))
    )
    assert len(poses) == 10 and seen[:3] == [(4, 10), (8, 10), (10, 10)] and seen[-1] == (10, 10)


def test_bad_counts_and_cones_are_input_errors():
    setup = cell(TILTED_OFF_AXIS)
    with pytest.raises(InputError, match="count"):
        sample_contact_poses(setup, 0, np.random.default_rng(0))
    with pytest.raises(InputError, match="cone"):
        sample_contact_poses(setup, 3, np.random.default_rng(0), cone_deg=85.0)


def test_the_arm_stays_above_its_mounting_surface(three_plate_poses):
    setup, poses = three_plate_poses
    state = chain_state(setup.robot, poses.q)
    assert np.all(state.origins[:, 2:, 2] > 0.05)
    assert np.all(state.flange2base[:, 2, 3] > 0.05)


def test_approachable_drops_and_counts_poses_without_a_stand_off():
    setup = cell(TILTED_OFF_AXIS)
    poses = sample_contact_poses(setup, 6, np.random.default_rng(0), standoffs=())
    assert sampler.approachable(setup, poses) is poses  # all have their stand-offs
    with pytest.raises(IKFailed, match=r"plate 'plate0': none of its contact poses"):
        sampler.approachable(setup, poses, standoffs=(2.0,))


def test_approachable_keeps_the_count_of_what_the_sampler_skipped(half_out_of_reach):
    setup, _ = half_out_of_reach
    poses = sample_contact_poses(setup, 60, np.random.default_rng(3), max_rounds=1, standoffs=())
    kept = sampler.approachable(setup, poses)
    dropped = len(poses) - len(kept)
    assert dropped > 0  # near the edge of the reach some contacts cannot be backed off from
    assert kept.skipped["table"]["no stand-off"] == dropped
    assert kept.skipped["table"]["out of reach"] == poses.skipped["table"]["out of reach"]
    assert len(kept) + kept.n_skipped == 60
