"""Joint moves outside the joint limits: the pose is skipped and counted, the run goes on."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.errors import OutsideJointLimits
from calibration.io.setup import load_setup
from calibration.probing.procedure import probe_contacts
from calibration.probing.result import NoContactRecorded
from service.commands.cell import calibrate_sim
from sim.emulator import Emulator
from tests.support.cells import EXAMPLE, OFFSETS

# The three-plate cell on the ideal emulated controller: with 40
# designed contacts and seed 1 the transit to pose 19 turns wrist 1 a whole
# turn (from -0.13 to 6.15 rad at clearance), which carries its stand-off to
# 6.52 rad, past the 2 pi limit. It used to end the run with a ValueError.
THREE_PLATES = """
[robot]
model = "ur5"
[probe]
tcp = [0.03, 0.0, 0.10]
radius = 0.01
[[planes]]
name = "tilted_y"
point = [0.0, -0.45, 0.1]
normal = [0.0, -0.479, 0.878]
size = [0.30, 0.30]
[[planes]]
name = "tilted_x"
point = [0.45, 0.0, 0.1]
normal = [0.479, 0.0, 0.878]
size = [0.30, 0.30]
[[planes]]
name = "flat"
point = [-0.3, 0.3, 0.0]
normal = [0.0, 0.0, 1.0]
size = [0.30, 0.30]
"""


def test_the_three_plate_run_skips_the_pose_that_would_leave_the_limits(tmp_path):
    path = tmp_path / "three.toml"
    path.write_text(THREE_PLATES, encoding="utf-8")
    # The offsets' pose design, which chose the pose that the issue saw crash.
    outcome = calibrate_sim(path, n=40, seed=1, model="offsets")
    result = outcome.probe.result
    assert result.aborted is None
    assert len(result) == 39 and [f.pose_index for f in result.failures] == [19]
    error = result.failures[0].error
    assert isinstance(error, OutsideJointLimits) and error.pose_index == 19
    assert error.joint == "wrist_1_joint" and error.value > error.upper == pytest.approx(2 * np.pi)
    assert "pose 19: the move down to the stand-off would command wrist_1_joint to 6.5" in str(
        error
    )
    # the other 39 contacts calibrate the arm as well as ever
    assert outcome.calibration.verdict.ok
    assert outcome.tcp_error_after_m < 2e-5


def test_every_joint_move_is_checked_before_the_arm_moves():
    # An offset estimate of two whole turns on wrist 3 is the same arm, but it
    # commands readings 4 pi below the model angles: every transit target is
    # outside the limits, so no pose may move the arm at all.
    setup = load_setup(EXAMPLE)
    plan = sample_contact_poses(setup, 3, np.random.default_rng(21))
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0))
    start, time = emulator.read_joints(), emulator.time()
    offsets = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 4 * np.pi])
    result = probe_contacts(emulator, setup, plan, offsets=offsets)
    assert len(result) == 0 and result.aborted is None
    assert len(result.failures) == 3
    for failure in result.failures:
        assert isinstance(failure.error, OutsideJointLimits)
        assert failure.error.joint == "wrist_3_joint" and failure.error.move == "transit"
        assert failure.error.value < failure.error.lower
    assert emulator.time() == time
    assert np.allclose(emulator.read_joints(), start, atol=1e-4)  # encoder noise only
    with pytest.raises(NoContactRecorded, match=r"all 3 poses failed \(OutsideJointLimits 3\)"):
        result.raise_for_failure()
