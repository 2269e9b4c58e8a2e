"""Synthetic contacts: readings inside the joint limits (what solve checks), chunked generation."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.design.synthetic import synthesize, synthesize_chunks
from calibration.errors import IKFailed
from calibration.io.export import calibrated_urdf
from calibration.io.samples import load_samples, write_samples
from calibration.io.setup import CellSetup, load_setup
from calibration.models.kinematics import tcp_positions
from calibration.models.robots import dh_model
from tests.support.cells import TILTED_OFF_AXIS, cell
from tests.support.io_helpers import write

OFFSETS = np.full(6, 0.01)


@pytest.fixture
def pi_limited(tmp_path: Path) -> CellSetup:
    """The example cell on a UR5 URDF whose joints are limited to +-pi (as UR's packages allow)."""
    urdf = calibrated_urdf(dh_model("ur5"), np.zeros(6))
    urdf = re.sub(r'lower="[^"]*"', 'lower="-3.14159265"', urdf)
    urdf = re.sub(r'upper="[^"]*"', 'upper="3.14159265"', urdf)
    (tmp_path / "arm.urdf").write_text(urdf)
    return load_setup(
        write(tmp_path, TILTED_OFF_AXIS.replace('model = "ur5"', 'urdf = "arm.urdf"'))
    )


def heights(setup: CellSetup, samples, offsets: np.ndarray) -> np.ndarray:
    """Signed distance of each contact's probe centre from its calibration plane [m]."""
    tcp = tcp_positions(setup.robot, samples.q_read + offsets, setup.probe.tcp_in_flange)
    plates = [setup.plates[k] for k in samples.plate_index]
    normals = np.array([p.normal for p in plates])
    h = np.array([p.plane_height(setup.probe.radius) for p in plates])
    return np.einsum("ij,ij->i", normals, tcp) - h


def test_the_raw_readings_leave_the_limits_near_pi(pi_limited: CellSetup) -> None:
    """The control: wrapped IK angles near +-pi minus an offset fall outside +-pi."""
    rng = np.random.default_rng(0)
    poses = sample_contact_poses(pi_limited, 3000, rng)
    raw = contacts_from_poses(pi_limited, poses, OFFSETS, rng, q_noise=0.001)
    assert not np.all(pi_limited.robot.within_limits(raw.q_read))


def test_synthetic_readings_stay_inside_the_limits(pi_limited: CellSetup, tmp_path: Path) -> None:
    samples, poses = synthesize(pi_limited, 3000, OFFSETS, np.random.default_rng(0), q_noise=0.001)
    assert len(samples) == len(poses) == 3000
    assert np.all(pi_limited.robot.within_limits(samples.q_read))
    assert np.all(pi_limited.robot.within_limits(poses.q))
    # What solve would load: the file is accepted.
    write_samples(tmp_path / "s.csv", samples, pi_limited)
    assert len(load_samples(tmp_path / "s.csv", pi_limited)) == 3000


def test_a_reading_one_turn_on_is_the_same_contact() -> None:
    """Offsets of 4 rad push readings past +-2 pi: read one turn on, they still touch the plate."""
    setup = cell(TILTED_OFF_AXIS)
    offsets = np.array([4.0, 0.0, 0.0, -4.0, 4.0, 0.0])
    rng = np.random.default_rng(5)
    samples, _ = synthesize(setup, 300, offsets, rng)
    assert np.all(setup.robot.within_limits(samples.q_read))
    assert np.any(np.abs(samples.q_read[:, 0]) > np.pi)  # turned, not just lucky
    np.testing.assert_allclose(heights(setup, samples, offsets), 0.0, atol=1e-9)


def test_offsets_no_reading_can_absorb_are_refused() -> None:
    setup = cell(TILTED_OFF_AXIS)
    offsets = np.array([0.0, 0.0, 6.5, 0.0, 0.0, 0.0])  # the elbow is limited to +-pi
    with pytest.raises(IKFailed, match="readings inside the limits of ur5"):
        synthesize(setup, 10, offsets, np.random.default_rng(1), max_rounds=3)


def test_chunks_add_up_and_one_chunk_equals_synthesize() -> None:
    setup = cell(TILTED_OFF_AXIS)
    chunks = list(synthesize_chunks(setup, 20, OFFSETS, np.random.default_rng(3), chunk=7))
    assert [len(c) for c in chunks] == [7, 7, 6]
    (whole,) = synthesize_chunks(setup, 20, OFFSETS, np.random.default_rng(4), q_noise=1e-4)
    same, _ = synthesize(setup, 20, OFFSETS, np.random.default_rng(4), q_noise=1e-4)
    np.testing.assert_array_equal(whole.q_read, same.q_read)
    np.testing.assert_array_equal(whole.plate_index, same.plate_index)
