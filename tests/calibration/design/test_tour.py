"""The visiting order: nearest neighbour shortened by 2-opt, one tour for design and probing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from calibration.design.design import CellTime, select
from calibration.design.sampler import sample_contact_poses
from calibration.design.tour import (
    in_visiting_order,
    move_costs,
    nearest_neighbour,
    nearest_neighbour_route,
    path_length,
    two_opt,
    visiting_order,
)
from tests.support.cells import TILTED_OFF_AXIS, cell


def _on_joint_1(*values: float) -> np.ndarray:
    """Return configurations (n, 6) that differ only in joint 1 [rad]."""
    q = np.zeros((len(values), 6))
    q[:, 0] = values
    return q


# From 0, poses at 1, -2, -1, -3, 3 (joint 1 only, so a move costs |a - b|).
# Nearest neighbour takes 1 first (the nearest), sweeps left to -3 and then has
# to cross the whole range back to 3: 1 + 2 + 1 + 1 + 6 = 11 rad. Going left
# first and sweeping right once is 1 + 1 + 1 + 4 + 2 = 9 rad: NN is not optimal.
START = 0.0
POSES = (1.0, -2.0, -1.0, -3.0, 3.0)


def _brute_force_shortest(cost: np.ndarray) -> float:
    rest = range(1, len(cost))
    return min(path_length(cost, np.array((0, *p))) for p in itertools.permutations(rest))


def test_two_opt_shortens_the_nearest_neighbour_route_where_that_is_not_optimal():
    cost = move_costs(_on_joint_1(START, *POSES))
    nn = nearest_neighbour(cost, 0)
    assert nn.tolist() == [0, 1, 3, 2, 4, 5]
    assert path_length(cost, nn) == pytest.approx(11.0)
    assert _brute_force_shortest(cost) == pytest.approx(9.0)  # NN is provably not optimal
    shortened = two_opt(cost, nn)
    assert shortened[0] == 0 and sorted(shortened.tolist()) == list(range(6))
    assert path_length(cost, shortened) == pytest.approx(9.0)


def test_visiting_order_from_a_start_includes_the_move_from_it():
    order, length = visiting_order(_on_joint_1(*POSES), np.zeros(6))
    assert sorted(order.tolist()) == list(range(5))
    assert length == pytest.approx(9.0)
    nn_order, nn_length = nearest_neighbour_route(_on_joint_1(*POSES), np.zeros(6))
    assert nn_order.tolist() == [0, 2, 1, 3, 4] and nn_length == pytest.approx(11.0)
    route = [START, *np.array(POSES)[order]]
    assert length == pytest.approx(float(np.sum(np.abs(np.diff(route)))))


def test_visiting_order_without_a_start_starts_at_the_canonical_first_pose():
    order, length = visiting_order(_on_joint_1(*POSES))
    assert POSES[order[0]] == min(POSES)  # lexicographic first: the smallest joint 1
    assert length == pytest.approx(6.0)  # -3 to 3, one sweep
    shuffled = np.array(POSES)[[3, 0, 4, 1, 2]]
    again, _ = visiting_order(_on_joint_1(*shuffled))
    assert shuffled[again].tolist() == np.array(POSES)[order].tolist()  # order-independent


@pytest.mark.parametrize("n", [0, 1, 2])
def test_tiny_tours(n):
    q = _on_joint_1(*POSES[:n])
    order, length = visiting_order(q)
    assert sorted(order.tolist()) == list(range(n))
    assert length == pytest.approx(float(np.sum(np.abs(np.diff(q[order, 0])))))


@pytest.fixture(scope="module")
def example_poses():
    setup = cell(TILTED_OFF_AXIS)
    return setup, sample_contact_poses(setup, 400, np.random.default_rng(99))


def test_on_real_poses_2_opt_is_never_longer_than_nearest_neighbour(example_poses):
    _, poses = example_poses
    for lo in range(0, 400, 50):
        cost = move_costs(poses.q[lo : lo + 50])
        nn = nearest_neighbour(cost, 0)
        assert path_length(cost, two_opt(cost, nn)) <= path_length(cost, nn)


def test_in_visiting_order_reorders_every_field_together(example_poses):
    _, poses = example_poses
    subset = poses.q[:20]
    start = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    ordered = in_visiting_order(
        type(poses)(poses.plate_index[:20], subset, poses.tcp[:20], poses.approach[:20]), start
    )
    order, _ = visiting_order(subset, start)
    assert ordered.in_visiting_order
    np.testing.assert_array_equal(ordered.q, subset[order])
    np.testing.assert_array_equal(ordered.tcp, poses.tcp[:20][order])


def test_the_designs_estimate_is_the_route_it_returns(example_poses):
    setup, poses = example_poses
    start = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    timing = CellTime()
    for q_start in (None, start):
        design = select(setup, poses, 25, q_start=q_start)
        assert design.poses.in_visiting_order
        route = design.poses.q if q_start is None else np.vstack([q_start, design.poses.q])
        driven = float(np.sum(np.max(np.abs(np.diff(route, axis=0)), axis=1)))
        assert design.transit_rad == pytest.approx(driven, rel=1e-12)
        assert design.cell_time_s == pytest.approx(
            timing.per_run_s + 25 * timing.per_contact_s + driven * timing.per_radian_s, rel=1e-12
        )
        assert timing.of(design.poses.q, q_start) == pytest.approx(design.cell_time_s)


def test_the_budget_check_agrees_with_the_estimate(example_poses):
    _, poses = example_poses
    timing = CellTime()
    for n in (5, 20, 40):
        q = poses.q[:n]
        estimate = timing.of(q)
        floor = timing.per_run_s + n * timing.per_contact_s  # no transit: never enough
        for budget in (estimate - 1e-6, estimate, estimate + 30.0, floor):
            assert timing.within(q, budget) == (estimate <= budget)
