"""A model level's predicted posterior at given poses, and the pose design that minimises it.

The prediction (calibration.identify.prediction) is checked against the MAP
fit it predicts (calibration.identify.full_model) on synthetic contacts at
the same poses: the same identified count, the same TCP error. The design
(calibration.design.design.select with a level) is checked against random
poses and the offsets' design on the same candidates. Seeds are fixed.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.design import candidate_pool, select
from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.errors import InputError, PoorObservability
from calibration.identify.full_model import fit_level, tcp_error_prediction
from calibration.identify.kinematic import working_volume
from calibration.identify.levels import level
from calibration.identify.noise import NoiseModel
from calibration.identify.prediction import predict_posterior, tcp_jacobian, tcp_weight
from calibration.io.setup import load_setup
from tests.support.cells import EXAMPLES, THREE_PLATES, TILTED_OFF_AXIS, setup_from_text

Q_STD, P_STD = 1e-5, 2e-6  # [rad], [m]: a UR arm's readings and a stiff probe
NOISE = NoiseModel(q_std=Q_STD, p_std=P_STD)
THREE = EXAMPLES / "cell_three_plates.toml"
GAUGE = EXAMPLES / "cell_gauge.toml"


def _poses(setup, n, seed):
    return sample_contact_poses(setup, n, np.random.default_rng(seed), standoffs=())


@pytest.fixture(scope="module")
def three_plates():
    setup = setup_from_text(THREE_PLATES)
    return setup, candidate_pool(setup, 800, np.random.default_rng(3))


@pytest.mark.parametrize(("text", "identified"), [(TILTED_OFF_AXIS, 23), (THREE_PLATES, 26)])
def test_the_prediction_identifies_what_the_fit_of_contacts_at_those_poses_does(text, identified):
    """One known plate: 23 of the 42 geometric parameters; three: 26 (the issue's SVD)."""
    setup = setup_from_text(text)
    poses = _poses(setup, 200, seed=0)
    geometric = level(setup.robot, "geometric")
    predicted = predict_posterior(setup, geometric, poses.plate_index, poses.q, NOISE)
    samples = contacts_from_poses(
        setup,
        poses,
        np.zeros(6),
        np.random.default_rng(1),
        q_noise=Q_STD,
        p_noise=P_STD,
        noise="gauss",
    )
    fit = fit_level(setup, samples, geometric, noise=NOISE, start_offsets=np.zeros(6))
    assert predicted.n_identified == int(fit.identified.sum()) == identified
    assert len(predicted.held_by_prior) == 42 - identified
    # The fit inflates its covariance by the residual scale when it is above 1.
    measured, worst = tcp_error_prediction(fit, setup, working_volume(setup.robot))
    inflate = max(fit.sigma_scale, 1.0)
    assert predicted.tcp_error_m == pytest.approx(measured / inflate, rel=0.02)
    assert predicted.tcp_error_max_m == pytest.approx(worst / inflate, rel=0.02)


def test_the_tcp_weight_gives_the_rms_of_the_per_configuration_errors():
    setup = setup_from_text(THREE_PLATES)
    geometric = level(setup.robot, "geometric")
    poses = _poses(setup, 90, seed=2)
    predicted = predict_posterior(setup, geometric, poses.plate_index, poses.q, NOISE)
    workspace = working_volume(setup.robot)
    weight = tcp_weight(setup, geometric, workspace)
    assert np.sqrt(np.trace(weight @ predicted.covariance)) == pytest.approx(
        predicted.tcp_error_m, rel=1e-9
    )
    # The TCP's derivative against finite differences of the placement errors.
    from calibration.identify.levels import split_theta
    from calibration.models.frames import with_frame_errors
    from calibration.models.kinematics import tcp_positions

    jac = tcp_jacobian(setup, geometric, workspace[:5])
    step = 1e-7
    for column in (0, 7, 20, 41):
        phi = np.zeros(geometric.size)
        phi[column] = step
        offsets, frames = split_theta(geometric.basis @ phi)
        moved = tcp_positions(
            with_frame_errors(setup.robot, frames),
            workspace[:5] + offsets,
            setup.probe.tcp_in_flange,
        )
        still = tcp_positions(setup.robot, workspace[:5], setup.probe.tcp_in_flange)
        np.testing.assert_allclose((moved - still) / step, jac[:, :, column], atol=1e-5)


def test_a_known_distance_identifies_the_arms_scale():
    """Three known plates lose the scale about their common point; a gauge's length fixes it."""
    counts = []
    for path in (THREE, GAUGE):
        setup = load_setup(path)
        poses = _poses(setup, 250, seed=4)
        geometric = level(setup.robot, "geometric")
        counts.append(
            predict_posterior(setup, geometric, poses.plate_index, poses.q, NOISE).n_identified
        )
    assert counts == [26, 27]


def test_an_estimated_plate_the_contacts_leave_free_is_refused():
    """A gauge's faces are tied by their length and parallelism: one contact each is short."""
    setup = load_setup(GAUGE)
    poses = _poses(setup, 100, seed=5)
    faces = [setup.plate_index("gauge_low"), setup.plate_index("gauge_high")]
    on_faces = np.isin(poses.plate_index, faces)
    keep = np.concatenate(
        [np.flatnonzero(~on_faces), *(np.flatnonzero(poses.plate_index == k)[:1] for k in faces)]
    )
    geometric = level(setup.robot, "geometric")
    with pytest.raises(PoorObservability, match=r"plate 'gauge_\w+' is estimated, but its pose"):
        predict_posterior(setup, geometric, poses.plate_index[keep], poses.q[keep], NOISE)
    # Two on each are enough: the faces share their tilt and, by the length, their height.
    keep = np.concatenate(
        [np.flatnonzero(~on_faces), *(np.flatnonzero(poses.plate_index == k)[:2] for k in faces)]
    )
    predict_posterior(setup, geometric, poses.plate_index[keep], poses.q[keep], NOISE)
    with pytest.raises(InputError, match=r"must have shape \(n_poses, 6\)"):
        predict_posterior(setup, geometric, poses.plate_index[:3], poses.q[:3, :5], NOISE)


def test_the_level_design_beats_random_poses_and_the_offsets_design(three_plates):
    setup, pool = three_plates
    geometric = level(setup.robot, "geometric")
    design = select(setup, pool, 40, level=geometric, q_std=Q_STD, p_std=P_STD)
    assert design.prediction is not None
    assert design.prediction.n_contacts == len(design.poses) == 40
    assert design.poses.in_visiting_order
    rng = np.random.default_rng(4)
    random = [
        predict_posterior(setup, geometric, pool.plate_index[idx], pool.q[idx], NOISE).tcp_error_m
        for idx in (rng.choice(len(pool), 40, replace=False) for _ in range(8))
    ]
    assert design.prediction.tcp_error_m < min(random)
    offsets_design = select(setup, pool, 40, q_std=Q_STD, p_std=P_STD)
    offsets_poses = offsets_design.poses
    at_offsets = predict_posterior(
        setup, geometric, offsets_poses.plate_index, offsets_poses.q, NOISE
    )
    assert design.prediction.tcp_error_m < at_offsets.tcp_error_m
    # The offsets it reports are the level's, for the contacts it chose.
    assert design.identifiable.shape == (6,) and design.identifiable.all()
    np.testing.assert_allclose(design.covariance, design.prediction.covariance[:6, :6])


def test_the_level_design_does_not_depend_on_the_candidate_order(three_plates):
    setup, pool = three_plates
    geometric = level(setup.robot, "geometric")
    design = select(setup, pool, 30, level=geometric, q_std=Q_STD, p_std=P_STD)
    flipped = type(pool)(
        plate_index=pool.plate_index[::-1],
        q=pool.q[::-1],
        tcp=pool.tcp[::-1],
        approach=pool.approach[::-1],
    )
    again = select(setup, flipped, 30, level=geometric, q_std=Q_STD, p_std=P_STD)
    np.testing.assert_array_equal(np.sort(design.poses.q, axis=0), np.sort(again.poses.q, axis=0))


def test_estimated_plates_get_the_contacts_that_fix_them_in_either_design():
    """The gauge's faces: a single contact tells nothing, so the greedy alone skipped them."""
    setup = load_setup(GAUGE)
    pool = candidate_pool(setup, 600, np.random.default_rng(6))
    geometric = level(setup.robot, "geometric")
    estimated = [setup.plate_index("gauge_low"), setup.plate_index("gauge_high")]
    for design in (
        select(setup, pool, 40, level=geometric, q_std=Q_STD, p_std=P_STD),
        select(setup, pool, 40, q_std=Q_STD, p_std=P_STD),  # singular before
    ):
        counts = np.bincount(design.poses.plate_index, minlength=len(setup.plates))
        assert all(counts[k] >= 3 for k in estimated), counts
    assert design.identifiable.all()


def test_a_level_design_refuses_the_e_criterion_and_keeps_the_time_budget(three_plates):
    setup, pool = three_plates
    geometric = level(setup.robot, "geometric")
    with pytest.raises(InputError, match=r"E \(.*\) is for the offsets alone"):
        select(setup, pool, 30, level=geometric, criterion="E")
    budget = select(setup, pool, 120, level=geometric, q_std=Q_STD, p_std=P_STD, time_budget_s=60.0)
    assert budget.cell_time_s <= 60.0 and 0 < len(budget.poses) < 120
    assert budget.prediction is not None and budget.prediction.n_contacts == len(budget.poses)
    d_design = select(setup, pool, 30, level=geometric, criterion="D", q_std=Q_STD, p_std=P_STD)
    assert d_design.prediction is not None and d_design.criterion == "D"
