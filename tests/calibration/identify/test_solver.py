"""Identification: Jacobian, exact recovery, identifiability, robustness, invariance."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import contacts_from_poses, lift_off_planes, sample_contact_poses
from calibration.design.synthetic import synthesize
from calibration.errors import InsufficientSamples, PoorObservability
from calibration.identify.noise import ENCODER_RESOLUTION_RAD, QUANTISATION_NOISE, NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.identify.problem import Planes, Problem
from calibration.identify.solver import SolveOptions, solve
from calibration.identify.verdict import MIN_PLATE_POSES, POSE_MARGIN
from calibration.io.samples import ContactSamples
from tests.support.cells import HORIZONTAL_AXIAL, THREE_PLATES, TILTED_OFF_AXIS, cell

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


def test_fewer_distinct_poses_than_the_free_parameters_plus_the_margin_is_an_error():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 6 + POSE_MARGIN, TRUE, np.random.default_rng(0))
    assert solve(setup, samples).identifiable.all()  # 10 distinct poses: enough
    short = samples.subset(np.arange(6 + POSE_MARGIN - 1))
    with pytest.raises(InsufficientSamples, match="9 usable contacts for 6 unknowns") as info:
        solve(setup, short)
    assert "9 contacts hold 9 distinct poses" in str(info.value)
    assert "need at least 10" in str(info.value)


def test_copies_of_one_contact_do_not_make_an_offset_identifiable():
    # Twelve copies of one row used to report "joint 1 identifiable, std 2.2e-13".
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 5, TRUE, np.random.default_rng(0))
    copies = samples.subset(np.zeros(12, dtype=int))
    for noise in (None, NoiseModel.uniform(5e-4, 1e-3)):
        with pytest.raises(InsufficientSamples, match="12 contacts hold 1 distinct poses"):
            solve(setup, copies, noise=noise)


def test_readings_within_the_encoder_resolution_are_one_pose():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 6, TRUE, np.random.default_rng(0))
    jitter = np.random.default_rng(1).uniform(-0.4, 0.4, (24, 6)) * ENCODER_RESOLUTION_RAD
    near = ContactSamples(
        plate_index=np.tile(samples.plate_index, 5),
        q_read=np.vstack([samples.q_read, np.repeat(samples.q_read, 4, axis=0) + jitter]),
    )
    with pytest.raises(InsufficientSamples, match="30 contacts hold 6 distinct poses"):
        solve(setup, near)


def test_an_estimated_plate_needs_seven_distinct_poses_on_it():
    setup = cell(THREE_PLATES, ramp={"estimate": True})
    samples, _ = synthesize(setup, 60, TRUE, np.random.default_rng(5))
    on_ramp = np.flatnonzero(samples.plate_index == 2)
    assert len(on_ramp) > MIN_PLATE_POSES
    others = np.setdiff1d(np.arange(len(samples)), on_ramp)
    enough = np.concatenate([others, on_ramp[:MIN_PLATE_POSES]])
    assert solve(setup, samples.subset(enough)).planes[2].estimated
    for count in (2, MIN_PLATE_POSES - 1):
        keep = np.concatenate([others, on_ramp[:count]])
        with pytest.raises(InsufficientSamples, match=f"'ramp' has {count} distinct poses"):
            solve(setup, samples.subset(keep))
    # Copies of the plate's contacts are not more poses on it.
    copied = np.concatenate([others, np.tile(on_ramp[:3], 4)])
    with pytest.raises(InsufficientSamples, match="'ramp' has 3 distinct poses among its"):
        solve(setup, samples.subset(copied))


def test_with_a_noise_model_the_std_never_falls_below_what_the_model_implies():
    # Exact data leave no residual at all; the std must still be the model's.
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 40, TRUE, np.random.default_rng(0))
    noise = NoiseModel(1e-4, 1e-4)
    result = solve(setup, samples, noise=noise)
    assert result.sigma_scale < 1e-6
    implied, _ = predicted_covariance(
        setup, samples.q_read + result.offsets, samples.plate_index, noise
    )
    np.testing.assert_allclose(result.std, np.sqrt(np.diag(implied)), rtol=1e-6)
    assert result.verdict.ok


def test_without_a_noise_model_an_exact_fit_reports_the_reading_resolution():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 40, TRUE, np.random.default_rng(0))
    result = solve(setup, samples)
    assert result.residual_rms_m < 1e-12
    # Unweighted least squares with the mean rounding variance: within 20% of
    # the weighted prediction (the rows' lever arms differ by less than that).
    implied, _ = predicted_covariance(
        setup, samples.q_read + result.offsets, samples.plate_index, QUANTISATION_NOISE
    )
    np.testing.assert_allclose(result.std, np.sqrt(np.diag(implied)), rtol=0.2)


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
    assert not result.verdict.ok
    assert "did not converge: the iteration limit of 1 was reached" in result.verdict.reasons[0]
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
    # The verdict says so for the optimistic model only.
    assert not any("times the noise model" in r for r in honest.verdict.reasons)
    assert not optimistic.verdict.ok
    assert any("times the noise model" in r for r in optimistic.verdict.reasons)
