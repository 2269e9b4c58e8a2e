"""The surface predictor: a Bayesian linear model of where the next contact will be."""

from __future__ import annotations

import numpy as np

from calibration.design.sampler import sample_contact_poses
from calibration.models.kinematics import tcp_pose_jacobian
from calibration.probing.surface_predictor import SurfacePredictor
from tests.support.cells import TILTED_OFF_AXIS, cell


def test_surface_predictor_learns_a_linear_model_error():
    setup = cell(TILTED_OFF_AXIS)
    rng = np.random.default_rng(4)
    poses = sample_contact_poses(setup, 30, rng)
    truth = SurfacePredictor(setup, 1.0, 1.0, 1.0)
    x = np.concatenate([rng.normal(0, 0.003, 6), [0.001]])
    heights = [truth.row(q, 0) @ x for q in poses.q]
    predictor = SurfacePredictor(setup, 0.005, 0.005, 1e-5)
    _, prior_spread = predictor.predict(poses.q[0], 0)
    assert prior_spread > 2e-3
    for q, h in zip(poses.q[:20], heights[:20], strict=True):
        predictor.add(q, 0, h)
    for q, h in zip(poses.q[20:], heights[20:], strict=True):
        mean, spread = predictor.predict(q, 0)
        assert abs(mean - h) < 1e-5 and spread < 5e-5


def test_the_row_is_the_height_change_per_offset_and_plate_shift():
    # d(height)/d(offset) by finite differences against the model's row.
    setup = cell(TILTED_OFF_AXIS)
    q = sample_contact_poses(setup, 1, np.random.default_rng(9)).q[0]
    row = SurfacePredictor(setup, 1.0, 1.0, 1.0).row(q, 0)
    normal, tcp = setup.plates[0].normal, setup.probe.tcp_in_flange

    def height(qq):
        return float(tcp_pose_jacobian(setup.robot, qq[None], tcp)[0][0] @ normal)

    step = 1e-6
    numeric = [(height(q + step * e) - height(q - step * e)) / (2 * step) for e in np.eye(6)]
    np.testing.assert_allclose(row[:6], numeric, atol=1e-8)
    assert row[6:].tolist() == [1.0]
