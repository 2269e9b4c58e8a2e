"""Seeded statistical checks: the solver is as good as the data allow, and says so.

Setting (the paper's realistic case): 100 random contacts on the example cell,
uniform joint-reading noise +-0.0005 rad and contact noise +-0.001 m, 50 trials
with the poses fixed and the noise drawn anew. With 50 trials of 6 offsets the
RMS error has a relative sampling spread of about 1/sqrt(2 * 300) = 4%, and
one joint's spread about 1/sqrt(2 * 49) = 10%: the tolerances (15%, 20%) are
the issue's targets and lie beyond 3 and 2 of those spreads.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.identify.solver import solve
from tests.support.cells import TILTED_OFF_AXIS, cell

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
Q_HALF, P_HALF = 0.0005, 0.001
TRIALS = 50


@pytest.fixture(scope="module")
def trials():
    setup = cell(TILTED_OFF_AXIS)
    poses = sample_contact_poses(setup, 100, np.random.default_rng(2012))
    noise = NoiseModel.uniform(Q_HALF, P_HALF)
    rng = np.random.default_rng(7)
    estimates, stds = [], []
    for _ in range(TRIALS):
        samples = contacts_from_poses(setup, poses, TRUE, rng, q_noise=Q_HALF, p_noise=P_HALF)
        result = solve(setup, samples, noise=noise)
        assert result.identifiable.all() and result.converged
        estimates.append(result.offsets)
        stds.append(result.std)
    predicted, _ = predicted_covariance(setup, poses.q, poses.plate_index, noise)
    return np.array(estimates), np.array(stds), predicted


def test_rms_error_matches_the_linearised_prediction(trials):
    estimates, _, predicted = trials
    empirical = np.sqrt(np.mean((estimates - TRUE) ** 2))
    expected = np.sqrt(np.trace(predicted) / 6)
    assert abs(empirical / expected - 1.0) < 0.15, (empirical, expected)


def test_reported_std_matches_the_spread_of_the_trials(trials):
    estimates, stds, _ = trials
    spread = np.sqrt(np.mean((estimates - TRUE) ** 2, axis=0))
    reported = np.sqrt(np.mean(stds**2, axis=0))
    np.testing.assert_allclose(reported / spread, 1.0, atol=0.20)


def test_estimates_are_unbiased(trials):
    estimates, stds, _ = trials
    # The mean of 50 trials lies within 4 standard errors of the truth.
    bias = np.mean(estimates, axis=0) - TRUE
    assert np.all(np.abs(bias) < 4 * np.mean(stds, axis=0) / np.sqrt(TRIALS))
