"""The verdict: hostile inputs end not ok with their reason, honest ones ok (API level).

The CLI side of the same cases is tests/calibration/test_verdict_cli.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.synthetic import synthesize
from calibration.errors import InputError, InsufficientSamples, SetupError, ZerocalError
from calibration.identify.noise import ENCODER_RESOLUTION_RAD, NoiseModel
from calibration.identify.repeats import find_repeats
from calibration.identify.solver import solve
from calibration.identify.verdict import (
    CHI2_LEVEL,
    MAX_OFFSET_STD_RAD,
    MAX_RESIDUAL_RMS_M,
    chi2_scale_limit,
    judge,
)
from calibration.io.samples import load_samples
from calibration.io.setup import load_setup
from tests.support.cells import TILTED_OFF_AXIS, cell
from tests.support.verdict_cases import EXAMPLES, SAMPLES, hostile_setups, twice

NOISE = NoiseModel.uniform(5e-4, 1e-3)  # the README's example noise
TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])


def test_the_example_is_trusted_with_and_without_its_noise_model():
    setup = load_setup(EXAMPLES / "cell.toml")
    samples = load_samples(SAMPLES, setup)
    for noise in (NOISE, None):
        verdict = solve(setup, samples, noise=noise).verdict
        assert verdict.ok and verdict.reasons == ()
        assert verdict.to_json() == {"ok": True, "reasons": []}


@pytest.mark.parametrize("noise", [NOISE, None], ids=["noise-model", "no-model"])
def test_a_plate_2_cm_off_the_contacts_is_not_trusted(tmp_path, noise):
    setup = load_setup(hostile_setups(tmp_path)["moved"])
    result = solve(setup, load_samples(SAMPLES, setup), noise=noise)
    reasons = " | ".join(result.verdict.reasons)
    assert not result.verdict.ok
    assert "std" in reasons and f"above the bound {MAX_OFFSET_STD_RAD:g} rad" in reasons
    if noise is None:
        assert f"above {MAX_RESIDUAL_RMS_M * 1e3:g} mm" in reasons
    else:
        assert "times the noise model" in reasons


def test_a_prior_of_3_rad_ends_in_an_honest_verdict():
    setup = load_setup(EXAMPLES / "cell.toml")
    samples = load_samples(SAMPLES, setup)
    for noise in (NOISE, None):
        result = solve(setup, samples, noise=noise, prior_offsets=np.full(6, 3.0))
        assert np.all(np.isfinite(result.offsets))
        assert not result.verdict.ok
        assert any("std" in r for r in result.verdict.reasons)


def test_a_normal_of_1e_8_is_refused_by_the_loader_not_normalised(tmp_path):
    # Normalising [0, 0, 1e-8] would make it a horizontal plate where the contacts
    # touched a tilted one; the setup loader refuses a normal that is no direction.
    with pytest.raises(SetupError, match=r"normal has length 1e-08"):
        load_setup(hostile_setups(tmp_path)["flat"])


def test_a_file_written_twice_names_the_repeated_rows(tmp_path):
    setup = load_setup(EXAMPLES / "cell.toml")
    samples = load_samples(twice(tmp_path), setup)
    result = solve(setup, samples, noise=NOISE)
    assert result.distinct_poses == 100 and len(samples) == 200
    assert not result.verdict.ok
    (reason,) = result.verdict.reasons
    assert reason.startswith("100 rows repeat earlier rows bit for bit (row 100 = row 0, ")
    assert "row 104 = row 4 and 95 more" in reason


def test_a_correct_noise_model_rarely_fails_the_chi_square_test():
    # At CHI2_LEVEL = 0.999 a correct model fails once in a thousand solves:
    # of 150, three or more fail with probability 5e-4.
    setup = cell(TILTED_OFF_AXIS)
    noise = NoiseModel(1e-4, 2e-4)
    failed = 0
    for seed in range(150):
        samples, _ = synthesize(
            setup, 40, TRUE, np.random.default_rng(seed), q_noise=1e-4, p_noise=2e-4, noise="gauss"
        )
        reasons = solve(setup, samples, noise=noise).verdict.reasons
        failed += any("times the noise model" in r for r in reasons)
    assert failed <= 2, failed


def test_the_chi_square_limit_is_the_quantile_of_the_stated_level():
    from scipy.stats import chi2

    for dof in (1, 4, 94, 1000):
        limit = chi2_scale_limit(dof)
        assert chi2.cdf(limit**2 * dof, dof) == pytest.approx(CHI2_LEVEL, abs=1e-9)


def test_judge_reports_each_threshold_with_its_numbers():
    base = dict(
        converged=True,
        stop="converged",
        n_rows=100,
        n_inliers=100,
        inlier_poses=100,
        n_free=6,
        o3=0.1,
        std=np.full(6, 1e-3),
        identifiable=np.ones(6, dtype=bool),
        noise_known=True,
        sigma_scale=1.0,
        residual_rms_m=1e-3,
        copies=(),
    )
    assert judge(**base).ok
    unconverged = judge(**{**base, "converged": False, "stop": "the iteration limit of 5"})
    assert unconverged.reasons == ("the fit did not converge: the iteration limit of 5",)
    no_model = judge(**{**base, "noise_known": False, "sigma_scale": 5.0, "residual_rms_m": 0.006})
    assert no_model.reasons[0].startswith("residual RMS 6 mm is above 5 mm")
    cases = {
        "inlier_poses": (9, "9 distinct inlier poses for 6 free parameters"),
        "o3": (0.005, "observability O3 = 0.005 m/rad is below the floor 0.01 m/rad"),
        "std": (np.array([1e-3, 0.02, 1e-3, 1e-3, 1e-3, 1e-3]), "joint 2: offset std 0.02 rad"),
        "sigma_scale": (2.0, "the residuals are 2 times the noise model"),
        "n_inliers": (70, "30 of 100 contacts were rejected as outliers (more than 25%)"),
        "copies": (((7, 2),), "1 rows repeat earlier rows bit for bit (row 7 = row 2;"),
    }
    for key, (value, words) in cases.items():
        verdict = judge(**{**base, key: value})
        assert not verdict.ok and len(verdict.reasons) == 1
        assert words in verdict.reasons[0], verdict.reasons
    # An offset held at its prior has no std to judge.
    held = judge(
        **{**base, "std": np.r_[np.nan, np.full(5, 1e-3)], "identifiable": np.r_[False, [True] * 5]}
    )
    assert held.ok


@pytest.mark.parametrize(
    ("q", "p", "source"),
    [
        (float("inf"), 1e-3, "q noise"),
        (1e300, 1e-3, "q noise"),
        (1e-300, 1e-3, "q noise"),
        (float("nan"), 1e-3, "q noise"),
        (-1e-4, 1e-3, "q noise"),
        (1e-4, float("inf"), "p noise"),
        (1e-4, 1e300, "p noise"),
        (1e-4, 1e-300, "p noise"),
        (1e-4, float("nan"), "p noise"),
        (0.0, 0.0, "q noise"),
    ],
)
def test_implausible_noise_levels_are_input_errors_naming_the_quantity(q, p, source):
    for make in (NoiseModel, NoiseModel.uniform):
        with pytest.raises(InputError) as info:
            make(q, p)
        assert info.value.source == source


def test_zero_for_one_noise_is_allowed():
    assert NoiseModel(0.0, 1e-3).variances(np.zeros((2, 6))).tolist() == [1e-6, 1e-6]
    assert NoiseModel.uniform(5e-4, 0.0).p_std == 0.0


def test_odd_but_valid_priors_end_in_a_result_or_a_domain_error():
    setup = cell(TILTED_OFF_AXIS)
    samples, _ = synthesize(setup, 30, TRUE, np.random.default_rng(2), q_noise=1e-4)
    for prior in (np.full(6, 3.0), np.full(6, -6.0), np.array([3.1, -3.1, 3.1, -3.1, 3.1, -3.1])):
        try:
            result = solve(setup, samples, prior_offsets=prior)
        except ZerocalError:
            continue
        assert np.all(np.isfinite(result.offsets))
    with pytest.raises(InputError, match="prior offsets"):
        solve(setup, samples, prior_offsets=np.full(6, 7.0))
    with pytest.raises(InputError, match="prior offsets"):
        solve(setup, samples, prior_offsets=np.zeros(5))


def test_too_few_distinct_poses_is_insufficient_samples_with_both_counts(tmp_path):
    setup = load_setup(EXAMPLES / "cell.toml")
    samples = load_samples(SAMPLES, setup).subset(np.arange(8).repeat(3))
    with pytest.raises(InsufficientSamples, match="24 contacts hold 8 distinct poses") as info:
        solve(setup, samples)
    assert info.value.n_samples == 8 and info.value.n_unknowns == 6


def test_repeats_tell_copies_from_near_poses_and_distinct_ones():
    rng = np.random.default_rng(0)
    q = rng.uniform(-3, 3, (5, 6))
    res = ENCODER_RESOLUTION_RAD
    rows = np.vstack([q, q[0], q[1] + 0.5 * res, q[2] + 2 * res])
    plates = np.array([0, 0, 0, 0, 0, 0, 0, 0])
    found = find_repeats(plates, rows)
    assert found.n_poses == 6  # row 6 is row 1's pose, row 7 a new one
    assert found.copies == ((5, 0),)
    other_plate = find_repeats(np.array([0, 0, 0, 0, 0, 1, 0, 0]), rows)
    assert other_plate.n_poses == 6 and other_plate.copies == ()
    assert find_repeats(plates[:5], q).n_poses_in(np.array([1, 1, 0, 0, 1], bool)) == 3
