"""Model levels beyond the offsets: what they identify, their MAP solve, the choice, the bound.

Contacts are synthetic with a known truth: poses touching the plates on the
*true* arm (the nominal one with placement errors), read as
``q_true - offsets + noise``, then solved on the nominal setup. Tolerances are
derived from the noise; the seeds are fixed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.errors import InputError
from calibration.identify.full_model import fit_level
from calibration.identify.kinematic import solve_model, working_volume
from calibration.identify.levels import N_THETA, Prior, level
from calibration.identify.noise import NoiseModel
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.frames import N_PLACEMENTS, placements, with_frame_errors
from calibration.models.kinematics import tcp_positions
from tests.support.cells import OFFSETS, THREE_PLATES, TILTED_OFF_AXIS, setup_from_text

Q_STD, P_STD = 1e-5, 2e-6  # [rad], [m]: a UR arm's readings and a stiff probe
NOISE = NoiseModel(q_std=Q_STD, p_std=P_STD)


def _link_errors(setup: CellSetup, lengths: np.ndarray) -> np.ndarray:
    """Return frame errors that lengthen each placement with a length (rows 1-6) by ``lengths``."""
    errors = np.zeros((N_PLACEMENTS, 6))
    for k, placement in enumerate(placements(setup.robot)[1:], start=1):
        direction = placement[:3, :3].T @ placement[:3, 3] / np.linalg.norm(placement[:3, 3])
        errors[k, :3] = lengths[k - 1] * direction
    return errors


def _contacts(
    setup: CellSetup, errors: np.ndarray, n: int, seed: int
) -> tuple[ContactSamples, CellSetup]:
    """Return ``n`` noisy contacts of the true arm (nominal + ``errors``) and the true setup."""
    rng = np.random.default_rng(seed)
    truth = replace(setup, robot=with_frame_errors(setup.robot, errors))
    poses = sample_contact_poses(truth, n, rng, standoffs=())
    samples = contacts_from_poses(
        truth, poses, OFFSETS, rng, q_noise=Q_STD, p_noise=P_STD, noise="gauss"
    )
    return samples, truth


def _tcp_error(
    truth: CellSetup, setup: CellSetup, offsets: np.ndarray, errors: np.ndarray
) -> float:
    """Return the RMS TCP error [m] of the identified model over the working volume."""
    q_read = working_volume(setup.robot)
    real = tcp_positions(truth.robot, q_read + OFFSETS, setup.probe.tcp_in_flange)
    model = tcp_positions(
        with_frame_errors(setup.robot, errors), q_read + offsets, setup.probe.tcp_in_flange
    )
    return float(np.sqrt(np.mean(np.sum((real - model) ** 2, axis=1))))


def test_the_levels_hold_the_parameters_the_docstring_names():
    robot = setup_from_text(TILTED_OFF_AXIS).robot
    assert level(robot, "offsets").size == 6
    lengths = level(robot, "lengths")
    assert lengths.size == 12  # a UR arm: d1, a2, a3, d4, d5, d6
    geometric = level(robot, "geometric")
    # 7 placements x 6, less the turn about each joint's axis (that joint's offset), + 6 offsets.
    assert geometric.size == 6 + 7 * 6 - 6 == 42
    assert geometric.basis.shape == (N_THETA, 42)
    np.testing.assert_allclose(np.linalg.norm(geometric.basis, axis=0), 1.0)
    with pytest.raises(InputError, match="'full' is not one of offsets, lengths, geometric"):
        level(robot, "full")


def test_one_known_plate_identifies_23_of_the_42_geometric_parameters():
    """The pivoted QR counts the rank the issue's SVD found (200 contacts, one plate)."""
    setup = setup_from_text(TILTED_OFF_AXIS)
    samples, _ = _contacts(setup, np.zeros((N_PLACEMENTS, 6)), 200, seed=0)
    fit = fit_level(
        setup, samples, level(setup.robot, "geometric"), noise=NOISE, start_offsets=np.zeros(6)
    )
    assert int(fit.identified.sum()) == 23
    assert len(fit.held_by_prior) == 42 - 23


def test_the_lengths_level_recovers_link_errors_that_the_offsets_cannot_model():
    setup = setup_from_text(TILTED_OFF_AXIS)
    lengths = np.array([2e-4, 1e-4, -1e-4, 1e-4, -2e-4, -1.3e-4])
    errors = _link_errors(setup, lengths)
    samples, truth = _contacts(setup, errors, 60, seed=1)
    offsets_only = solve_model(setup, samples, model="offsets", noise=NOISE)
    with_lengths = solve_model(setup, samples, model="lengths", noise=NOISE)
    before = _tcp_error(truth, setup, offsets_only.offsets, np.zeros((N_PLACEMENTS, 6)))
    assert with_lengths.model is not None
    after = _tcp_error(truth, setup, with_lengths.offsets, with_lengths.model.frame_errors)
    assert before > 2e-4  # the links cost the offsets-only model tenths of a millimetre ...
    assert after < before / 5  # ... which the lengths remove
    assert not offsets_only.verdict.ok and "times the noise model" in " ".join(
        offsets_only.verdict.reasons
    )
    assert with_lengths.verdict.ok, with_lengths.verdict.reasons


def test_auto_keeps_the_offsets_on_an_exact_arm_and_takes_a_larger_model_on_a_real_one():
    setup = setup_from_text(TILTED_OFF_AXIS)
    exact, _ = _contacts(setup, np.zeros((N_PLACEMENTS, 6)), 40, seed=2)
    kept = solve_model(setup, exact, noise=NOISE)
    assert kept.model is not None and kept.model.level == "offsets"
    assert [s.level for s in kept.model.scores] == ["offsets", "lengths", "geometric"]
    errors = _link_errors(setup, np.array([2e-4, 1e-4, -1e-4, 1e-4, -2e-4, -1.3e-4]))
    real, _ = _contacts(setup, errors, 40, seed=3)
    taken = solve_model(setup, real, noise=NOISE)
    assert taken.model is not None and taken.model.level in ("lengths", "geometric")
    assert taken.model.chosen_by == "auto"
    out = taken.to_json()
    assert out["level"] == taken.model.level
    assert out["tcp_error_predicted_mm"] == pytest.approx(taken.model.tcp_error_predicted_m * 1e3)


def test_the_predicted_tcp_error_matches_the_measured_over_seeds():
    """The prediction from the covariance (prior included) against the truth, on three plates.

    Placement errors are drawn from the prior itself, so the prediction is
    right in expectation; the mean ratio over the seeds must lie in [0.5, 2].
    """
    setup = setup_from_text(THREE_PLATES)
    prior = Prior()
    ratios = []
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        std = prior.theta_std()[6:].reshape(N_PLACEMENTS, 6)
        errors = rng.normal(0.0, std)
        errors[:6, 5] = 0.0  # a turn about a joint's axis is that joint's offset
        samples, truth = _contacts(setup, errors, 90, seed=seed)
        result = solve_model(setup, samples, model="geometric", noise=NOISE, prior=prior)
        assert result.model is not None
        measured = _tcp_error(truth, setup, result.offsets, result.model.frame_errors)
        ratios.append(result.model.tcp_error_predicted_m / measured)
    assert 0.5 <= float(np.mean(ratios)) <= 2.0, ratios


def test_a_prediction_above_the_bound_says_the_workspace_is_not_covered():
    setup = setup_from_text(TILTED_OFF_AXIS)
    samples, _ = _contacts(setup, np.zeros((N_PLACEMENTS, 6)), 40, seed=4)
    result = solve_model(setup, samples, model="geometric", noise=NOISE, max_tcp_error_m=1e-5)
    assert not result.verdict.ok
    (reason,) = [r for r in result.verdict.reasons if "working volume" in r]
    assert "do not cover the workspace" in reason and "the prior, not the contacts, holds" in reason


def test_an_unknown_model_level_is_refused_by_name():
    setup = setup_from_text(TILTED_OFF_AXIS)
    samples, _ = _contacts(setup, np.zeros((N_PLACEMENTS, 6)), 20, seed=5)
    with pytest.raises(InputError, match=r"--model.*'elastic2' is not one of auto, offsets"):
        solve_model(setup, samples, model="elastic2")


def test_the_setup_s_stated_prior_is_the_one_the_solve_holds_with():
    setup = setup_from_text(
        TILTED_OFF_AXIS + "\n[prior]\ntranslation_m = 1e-3\nrotation_rad = 2e-3\n"
    )
    samples, _ = _contacts(setup, np.zeros((N_PLACEMENTS, 6)), 30, seed=6)
    result = solve_model(setup, samples, model="geometric", noise=NOISE)
    assert result.model is not None
    std = result.model.prior_std.reshape(-1)[6:].reshape(N_PLACEMENTS, 6)
    np.testing.assert_array_equal(std[:, :3], 1e-3)
    np.testing.assert_array_equal(std[:, 3:], 2e-3)
