"""Identification: Jacobian, exact recovery, identifiability, robustness, invariance."""

from __future__ import annotations

import numpy as np
import pytest
from cells import HORIZONTAL_AXIAL, THREE_PLATES, TILTED_OFF_AXIS, cell

from calibration.errors import InsufficientSamples, PoorObservability
from calibration.problem import Planes, Problem
from calibration.sampler import (
    contacts_from_poses,
    lift_off_planes,
    sample_contact_poses,
    synthesize,
)
from calibration.samples import ContactSamples
from calibration.solver import NoiseModel, SolveOptions, solve

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
ALL = [True] * 6


def test_residual_jacobian_matches_finite_differences_including_plane_parameters():
    setup = cell(THREE_PLATES, wall={"estimate": True}, ramp={"estimate": True})
    samples, _ = synthesize(setup, 30, TRUE, np.random.default_rng(4), q_noise=1e-3)
    problem = Problem(setup, samples, (1, 2))
    offsets = np.array([0.01, -0.02, 0.005, 0.0, 0.01, -0.01])
    planes = Planes.from_setup(setup).moved(1, 0.01, -0.02, 0.003)
    _, jac, _ = problem.evaluate(offsets, planes)
    h = 1e-7
    for col in range(problem.n_params):
        step = np.zeros(problem.n_params)
        step[col] = h
        plus = problem.evaluate(
            *problem.step(offsets, planes, step),
        )[0]
        minus = problem.evaluate(*problem.step(offsets, planes, -step))[0]
        np.testing.assert_allclose(jac[:, col], (plus - minus) / (2 * h), atol=1e-7, err_msg=col)


@pytest.mark.parametrize(
    ("text", "overrides", "expected"),
    [
        (TILTED_OFF_AXIS, {}, ALL),
        (HORIZONTAL_AXIAL, {}, [False, True, True, True, True, False]),
        (THREE_PLATES, {}, ALL),
        (THREE_PLATES, {"wall": {"estimate": True}}, ALL),
        # An estimated plate absorbs a rotation of the cell about joint 1.
        (TILTED_OFF_AXIS, {"plate0": {"estimate": True}}, [False, *ALL[1:]]),
        (HORIZONTAL_AXIAL, {"table": {"estimate": True}}, [False, True, True, True, True, False]),
    ],
    ids=[
        "tilted-offaxis",
        "horizontal-axial",
        "three-plates",
        "three-one-estimated",
        "tilted-estimated",
        "horizontal-estimated",
    ],
)
def test_exact_data_recovers_every_identifiable_offset(text, overrides, expected):
    setup = cell(text, **overrides)
    samples, _ = synthesize(setup, 60, TRUE, np.random.default_rng(0))
    result = solve(setup, samples)
    assert result.identifiable.tolist() == expected
    free = result.identifiable
    np.testing.assert_allclose(result.offsets[free], TRUE[free], atol=1e-9)
    np.testing.assert_array_equal(result.offsets[~free], 0.0)  # held at the prior
    assert np.all(np.isnan(result.std[~free]))
    assert len(result.reasons) == int((~free).sum())
    assert result.converged
    assert result.to_json()["std"].count(None) == int((~free).sum())
    # Holding joint 1 at 0 instead of its true offset turns the estimated plates
    # about the base z axis by minus that offset (the gauge); otherwise they are exact.
    turn = 0.0 if free[0] else -TRUE[0]
    about_z = np.array(
        [[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]]
    )
    for plane in result.planes:
        if plane.estimated:
            truth = setup.plates[setup.plate_index(plane.name)]
            np.testing.assert_allclose(plane.normal, about_z @ truth.normal, atol=1e-9)


def test_unidentifiable_joints_are_explained_in_words():
    setup = cell(HORIZONTAL_AXIAL)
    samples, _ = synthesize(setup, 30, TRUE, np.random.default_rng(1))
    result = solve(setup, samples)
    assert "joint 1: rotating about a vertical axis" in result.reasons[0]
    assert "add a non-parallel plate" in result.reasons[0]
    assert "joint 6: the probe centre lies on its axis" in result.reasons[1]


def test_prior_is_kept_for_unidentifiable_offsets():
    setup = cell(HORIZONTAL_AXIAL)
    samples, _ = synthesize(setup, 30, TRUE, np.random.default_rng(2))
    prior = np.array([0.02, 0.0, 0.0, 0.0, 0.0, -0.01])
    result = solve(setup, samples, prior_offsets=prior)
    assert result.offsets[0] == 0.02 and result.offsets[5] == -0.01
    np.testing.assert_allclose(result.offsets[1:5], TRUE[1:5], atol=1e-9)


def _with_false_contacts(setup, n, n_bad, seed):
    """Return clean and corrupted samples: ``n_bad`` contacts registered 4-10 mm early.

    At the realistic noise a residual's std is about 0.7 mm, so these are gross.
    """
    rng = np.random.default_rng(seed)
    poses = sample_contact_poses(setup, n, rng)
    clean = contacts_from_poses(setup, poses, TRUE, rng, q_noise=5e-4, p_noise=1e-3)
    bad = np.sort(rng.choice(n, n_bad, replace=False))
    early = np.zeros(n)
    early[bad] = rng.uniform(0.004, 0.010, n_bad)
    # The arm stopped early: its true pose is lifted off the plane, the reading follows.
    q_read = clean.q_read + lift_off_planes(setup, poses, early) - poses.q
    return clean, ContactSamples(plate_index=clean.plate_index, q_read=q_read), bad


def test_false_contacts_do_not_wreck_the_result():
    setup = cell(TILTED_OFF_AXIS)
    noise = NoiseModel.uniform(5e-4, 1e-3)
    clean_err, robust_err, linear_err = [], [], []
    for seed in range(8):
        clean, corrupted, bad = _with_false_contacts(setup, 100, 6, seed)
        reference = solve(setup, clean, noise=noise)
        robust = solve(setup, corrupted, noise=noise)
        linear = solve(setup, corrupted, noise=noise, options=SolveOptions(loss="linear"))
        assert set(bad.tolist()) <= set(robust.outliers.tolist())
        assert len(robust.outliers) <= 8
        clean_err.append(np.sqrt(np.mean((reference.offsets - TRUE) ** 2)))
        robust_err.append(np.sqrt(np.mean((robust.offsets - TRUE) ** 2)))
        linear_err.append(np.sqrt(np.mean((linear.offsets - TRUE) ** 2)))
    ratio = np.sqrt(np.mean(np.square(robust_err)) / np.mean(np.square(clean_err)))
    assert ratio < 2.0
    # The same data without the robust loss is wrecked: the test has teeth.
    assert np.sqrt(np.mean(np.square(linear_err)) / np.mean(np.square(clean_err))) > 2.0


def test_false_contacts_are_found_without_a_noise_model():
    setup = cell(TILTED_OFF_AXIS)
    _, corrupted, bad = _with_false_contacts(setup, 100, 6, 42)
    result = solve(setup, corrupted)
    assert set(bad.tolist()) <= set(result.outliers.tolist())


def test_shuffling_the_rows_changes_nothing():
    setup = cell(THREE_PLATES, ramp={"estimate": True})
    _, corrupted, _ = _with_false_contacts(setup, 80, 4, 9)
    order = np.random.default_rng(3).permutation(len(corrupted))
    a = solve(setup, corrupted)
    b = solve(setup, corrupted.subset(order))
    np.testing.assert_allclose(a.offsets, b.offsets, atol=1e-12)
    np.testing.assert_allclose(a.std, b.std, rtol=1e-9)
    assert sorted(order[b.outliers].tolist()) == a.outliers.tolist()


def test_weights_from_the_noise_model_give_unit_variance_scale():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(
        setup, 200, TRUE, np.random.default_rng(8), q_noise=5e-4, p_noise=1e-3, noise="gauss"
    )
    result = solve(setup, samples, noise=NoiseModel(5e-4, 1e-3))
    # sigma_scale^2 is chi^2 / dof with ~194 dof: within 4 of its std (sqrt(2/194)).
    assert abs(result.sigma_scale**2 - 1.0) < 4 * np.sqrt(2 / 194)


def test_too_few_contacts_is_an_error():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 6, TRUE, np.random.default_rng(0))
    with pytest.raises(InsufficientSamples, match="6 usable contacts for 6 unknowns"):
        solve(setup, samples)


def test_an_estimated_plate_with_too_few_contacts_is_poor_observability():
    setup = cell(THREE_PLATES, ramp={"estimate": True})
    samples, _ = synthesize(setup, 40, TRUE, np.random.default_rng(5))
    on_ramp = np.flatnonzero(samples.plate_index == 2)
    keep = np.setdiff1d(np.arange(len(samples)), on_ramp[2:])
    with pytest.raises(PoorObservability, match="pose of ramp is not determined"):
        solve(setup, samples.subset(keep))


def test_a_minimum_singular_value_threshold_is_enforced():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 20, TRUE, np.random.default_rng(5))
    with pytest.raises(PoorObservability) as info:
        solve(setup, samples, options=SolveOptions(min_singular_value=10.0))
    assert info.value.threshold == 10.0 and info.value.sigma_min < 10.0


def test_an_unconverged_solve_says_so_and_returns_the_last_iterate():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 40, TRUE * 10, np.random.default_rng(6))
    result = solve(setup, samples, options=SolveOptions(max_iterations=1, loss="linear"))
    assert not result.converged and result.iterations == 1
    assert np.all(np.isfinite(result.offsets))
    assert np.linalg.norm(result.offsets - TRUE * 10) < np.linalg.norm(TRUE * 10)


def test_a_noise_model_that_claims_too_little_noise_rejects_no_good_contact():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(
        setup, 100, TRUE, np.random.default_rng(12), q_noise=5e-4, p_noise=1e-3, noise="gauss"
    )
    honest = solve(setup, samples, noise=NoiseModel(5e-4, 1e-3))
    optimistic = solve(setup, samples, noise=NoiseModel(1e-4, 2e-4))
    assert len(optimistic.outliers) <= 1
    # The std follow the residuals, not the claim: within 20% of the honest solve's.
    np.testing.assert_allclose(optimistic.std, honest.std, rtol=0.2)
    assert optimistic.sigma_scale > 3
