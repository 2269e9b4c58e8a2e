"""Optimal pose selection: better than random, order-invariant, honest prediction."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.design import CellTime, select
from calibration.design.sampler import ContactPoses, contacts_from_poses, sample_contact_poses
from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.identify.solver import solve
from tests.support.cells import TILTED_OFF_AXIS, cell

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
NOISE = NoiseModel.uniform(0.0005, 0.001)


@pytest.fixture(scope="module")
def pool():
    setup = cell(TILTED_OFF_AXIS)
    return setup, sample_contact_poses(setup, 1500, np.random.default_rng(99))


def _shuffled(poses: ContactPoses, order: np.ndarray) -> ContactPoses:
    return ContactPoses(
        poses.plate_index[order], poses.q[order], poses.tcp[order], poses.approach[order]
    )


@pytest.mark.parametrize("criterion", ["A", "D", "E"])
def test_selection_does_not_depend_on_the_candidate_order(pool, criterion):
    setup, candidates = pool
    order = np.random.default_rng(4).permutation(len(candidates))
    a = select(setup, candidates, 20, criterion=criterion)
    b = select(setup, _shuffled(candidates, order), 20, criterion=criterion)
    assert sorted(map(tuple, a.poses.q.round(12))) == sorted(map(tuple, b.poses.q.round(12)))
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-9, atol=1e-16)


@pytest.mark.parametrize("criterion", ["A", "D", "E"])
def test_chosen_poses_beat_random_ones_of_the_same_number(pool, criterion):
    setup, candidates = pool
    design = select(
        setup, candidates, 30, criterion=criterion, q_std=NOISE.q_std, p_std=NOISE.p_std
    )
    random = [
        predicted_covariance(setup, candidates.q[idx], candidates.plate_index[idx], NOISE)[0]
        for idx in (
            np.random.default_rng(k).choice(len(candidates), 30, replace=False) for k in range(10)
        )
    ]
    chosen = design.covariance
    if criterion == "A":
        assert np.trace(chosen) < min(np.trace(c) for c in random)
    elif criterion == "D":
        assert np.linalg.slogdet(chosen)[1] < min(np.linalg.slogdet(c)[1] for c in random)
    else:
        assert np.linalg.eigvalsh(chosen)[-1] < min(np.linalg.eigvalsh(c)[-1] for c in random)


def test_predicted_covariance_matches_the_spread_of_calibrations(pool):
    # 30 trials of 6 offsets: the RMS error's sampling spread is about
    # 1/sqrt(2 * 180) = 5%; the tolerance (20%) is the issue's.
    setup, candidates = pool
    design = select(setup, candidates, 30, q_std=NOISE.q_std, p_std=NOISE.p_std)
    rng = np.random.default_rng(17)
    errors = []
    for _ in range(30):
        samples = contacts_from_poses(setup, design.poses, TRUE, rng, q_noise=0.0005, p_noise=0.001)
        errors.append(solve(setup, samples, noise=NOISE).offsets - TRUE)
    empirical = np.sqrt(np.mean(np.square(errors)))
    assert abs(empirical / design.rms_error - 1.0) < 0.20, (empirical, design.rms_error)


def test_bad_arguments_are_rejected(pool):
    setup, candidates = pool
    with pytest.raises(ValueError, match="criterion"):
        select(setup, candidates, 10, criterion="X")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="3 contacts are fewer than the 6 unknowns"):
        select(setup, candidates, 3)
    with pytest.raises(InputError, match="pool size"):
        select(setup, _shuffled(candidates, np.arange(40)), 50)


def test_a_cell_time_budget_is_respected(pool):
    setup, candidates = pool
    design = select(setup, candidates, 200, time_budget_s=120.0)
    assert design.cell_time_s <= 120.0
    # The budget binds: with 0.3-1.5 rad of transit per contact (a designed
    # tour), 120 s holds this many contacts under the default cell-time model.
    timing = CellTime()
    room = 120.0 - timing.per_run_s
    fewest = room / (timing.per_contact_s + 1.5 * timing.per_radian_s)
    most = room / (timing.per_contact_s + 0.3 * timing.per_radian_s)
    assert fewest <= len(design.poses) <= most < 200
    unbounded = select(setup, candidates, len(design.poses))
    assert np.trace(design.covariance) <= 1.5 * np.trace(unbounded.covariance)
    # 14 s holds fewer contacts than the unknowns (how many depends on the tour).
    with pytest.raises(InputError, match=r"allows [0-5] contacts, fewer than the 6 unknowns"):
        select(setup, candidates, 30, time_budget_s=14.0)
