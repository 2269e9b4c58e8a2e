"""Transit between poses: joint-space paths that stay clear of the plate."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from calibration.design.check import choose_check_poses
from calibration.design.design import CANDIDATE_CONE_DEG, candidate_pool
from calibration.design.ik import DEFAULT_CLEARANCE, standoff_joints, standoff_solutions
from calibration.design.sampler import sample_contact_poses
from calibration.design.transit import clear_configurations, path_is_clear, transit
from calibration.io.setup import load_setup
from service.config.robot import RobotConfig
from service.runs.operations import POOL
from tests.support.cells import EXAMPLE, TILTED_OFF_AXIS, cell


@pytest.fixture(scope="module")
def setup():
    return cell(TILTED_OFF_AXIS)


def test_transit_avoids_the_plate(setup):
    plan = sample_contact_poses(setup, 5, np.random.default_rng(21))
    q_clear = standoff_joints(setup, plan.q, plan.approach, 0.05)
    through = q_clear[0].copy()
    q_low = standoff_joints(setup, plan.q[:1], plan.approach[:1], -0.02)[0]  # 2 cm inside
    assert not path_is_clear(setup, through, q_low)
    for a in q_clear:
        for b in q_clear:
            waypoints = transit(setup, a, b)
            assert waypoints is not None
            legs = [a, *waypoints]
            assert all(path_is_clear(setup, x, y) for x, y in itertools.pairwise(legs))
            turns = (waypoints[-1] - b) / (2 * np.pi)
            assert np.allclose(turns, np.round(turns), atol=1e-12)  # the same pose


@pytest.fixture(scope="module")
def example_pools():
    """The example cell and the candidate pools the service draws for robots 1..3."""
    example = load_setup(EXAMPLE)
    # The service's check design: service.runs.operations.Operations._check_poses.
    return example, [
        candidate_pool(example, POOL, np.random.default_rng([robot_id, 0xC4EC]))
        for robot_id in (1, 2, 3)
    ]


def test_every_candidate_and_check_pose_of_the_example_cell_has_a_clear_clearance(example_pools):
    example, pools = example_pools
    sigma_m = RobotConfig().contact_sigma_m
    for pool in pools:
        q_clear = standoff_joints(example, pool.q, pool.approach, DEFAULT_CLEARANCE)
        assert np.all(clear_configurations(example, q_clear))
        chosen = choose_check_poses(example, pool, 6, sigma_m=sigma_m)
        # The probing transits from one pose's clearance to the next one's.
        for a, b in itertools.permutations(q_clear[chosen], 2):
            assert transit(example, a, b) is not None


def test_the_pool_counts_the_poses_whose_clearance_is_not_clear(example_pools):
    example, pools = example_pools
    # Control: the same draws before the stand-off filter do hold such poses.
    raw = sample_contact_poses(
        example,
        POOL,
        np.random.default_rng([2, 0xC4EC]),
        cone_deg=CANDIDATE_CONE_DEG,
        standoffs=(),
    )
    q_clear, reached = standoff_solutions(example, raw.q, raw.approach, DEFAULT_CLEARANCE)
    unclear = int(np.sum(reached & ~clear_configurations(example, q_clear)))
    assert unclear > 0
    counted = pools[1].skipped["plate0"]["clearance configuration not clear"]
    assert counted == unclear and len(pools[1]) + pools[1].n_skipped == POOL
    assert "clearance configuration not clear" in pools[1].skipped_summary()
