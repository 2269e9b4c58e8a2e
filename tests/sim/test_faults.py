"""Every fault gives its documented error, leaves the arm retracted and records nothing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.design.sampler import ContactPoses
from calibration.errors import (
    ContactNotDetected,
    EarlyContact,
    ProtectiveStop,
    RobotConnectionLost,
    UnconfirmedContact,
)
from calibration.probing.procedure import ProbingConfig, probe_contacts
from calibration.probing.robot import ControllerState
from sim.emulator import Emulator
from sim.errors import SimulationUnstable
from sim.faults import (
    ConnectionLossFault,
    ForceSpikeFault,
    NumericalFault,
    ObstacleFault,
    PlateMissingFault,
    ProtectiveStopFault,
    obstacle_before_contact,
)
from tests.support.cells import OFFSETS, model_tcp, true_height

IN_ORDER = ProbingConfig(reorder=False)


def _plan(poses: ContactPoses, n: int) -> ContactPoses:
    return ContactPoses(poses.plate_index[:n], poses.q[:n], poses.tcp[:n], poses.approach[:n])


def _retracted(emu: Emulator, setup) -> bool:
    height = true_height(setup, emu.true_tcp(emu.read_joints()))[0]
    # At clearance in the nominal model; the hidden offsets move it by millimetres.
    return not emu.probe_in_contact() and height > IN_ORDER.clearance - 0.01


@pytest.fixture
def emu(cell):
    return Emulator(cell, OFFSETS, np.random.default_rng(0))


def test_without_faults_every_pose_gives_a_sample(cell, poses, emu):
    result = probe_contacts(emu, cell, _plan(poses, 3), config=IN_ORDER)
    assert len(result) == 3 and not result.failures and result.aborted is None
    assert _retracted(emu, cell)


def test_protective_stop_aborts_the_run_retracted(cell, poses, emu):
    emu.inject(ProtectiveStopFault(approach=0, after_travel=0.002))
    result = probe_contacts(emu, cell, _plan(poses, 3), config=IN_ORDER)
    assert isinstance(result.aborted, ProtectiveStop)
    assert [f.pose_index for f in result.failures] == [0] and len(result) == 0
    assert emu.state() is ControllerState.READY and _retracted(emu, cell)


def test_connection_loss_aborts_the_run_reconnected_and_retracted(cell, poses, emu):
    emu.inject(ConnectionLossFault(approach=3))  # pose 0: fast, slow, confirm; then pose 1
    result = probe_contacts(emu, cell, _plan(poses, 3), config=IN_ORDER)
    assert isinstance(result.aborted, RobotConnectionLost)
    assert list(result.pose_index) == [0]  # pose 0 was made before the loss
    assert [f.pose_index for f in result.failures] == [1]
    assert emu.state() is ControllerState.READY and _retracted(emu, cell)


def test_permanent_connection_loss_leaves_the_arm_halted_clear_of_the_plate(cell, poses, emu):
    emu.inject(ConnectionLossFault(approach=0, after_travel=0.0, permanent=True))
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert isinstance(result.aborted, RobotConnectionLost) and len(result) == 0
    assert emu.state() is ControllerState.DISCONNECTED
    assert not emu.probe_in_contact()  # halted at the stand-off, never reached the plate


def test_force_spike_is_not_taken_for_a_contact(cell, poses, emu):
    emu.inject(ForceSpikeFault(approach=0, after_travel=0.003, force=(0.0, 0.0, 40.0)))
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [UnconfirmedContact]
    assert result.failures[0].pose_index == 0 and list(result.pose_index) == [1]
    assert result.aborted is None and _retracted(emu, cell)


def test_missing_plate_gives_no_contact_on_any_pose(cell, poses, emu):
    emu.inject(PlateMissingFault(plate=0))
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [ContactNotDetected] * 2
    assert len(result) == 0 and result.aborted is None and _retracted(emu, cell)
    assert result.failures[0].error.max_force < 1.0


def test_obstacle_in_the_way_is_an_early_contact(cell, poses, emu):
    tcp = model_tcp(cell, poses.q[0])[0]
    emu.inject(obstacle_before_contact(tcp, poses.approach[0], cell.probe.radius, 0.010))
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [EarlyContact]
    error = result.failures[0].error
    assert error.pose_index == 0 and error.early_by > IN_ORDER.tolerance
    assert list(result.pose_index) == [1] and _retracted(emu, cell)


def test_an_obstacle_touched_from_the_side_is_refused_by_the_force_direction(cell, poses, emu):
    # A touch within the tolerance whose force points sideways is not the plate.
    tcp = model_tcp(cell, poses.q[0])[0]
    at = tcp - poses.approach[0] * 0.004  # the tip centre when it meets the cube
    assert poses.approach[0][1] > 0.3  # the probe moves towards +y: the cube waits there
    center = at + np.array([0.0, cell.probe.radius + 0.01, 0.0])
    emu.inject(ObstacleFault(center=(float(center[0]), float(center[1]), float(center[2]))))
    result = probe_contacts(emu, cell, _plan(poses, 1), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [EarlyContact]
    error = result.failures[0].error
    assert error.early_by < IN_ORDER.tolerance and error.force_angle > IN_ORDER.max_force_angle
    assert _retracted(emu, cell)


def test_unstable_physics_aborts_with_a_clear_error(cell, poses, emu):
    emu.inject(NumericalFault())
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert isinstance(result.aborted, SimulationUnstable) and len(result) == 0
    assert "NaN" in str(result.aborted) or "warning" in str(result.aborted)


def test_a_plate_nearer_than_the_tolerance_is_early(cell, poses):
    # The real plate 8 mm nearer than the setup says: beyond the 6 mm tolerance.
    moved = replace(cell.plates[0], point=cell.plates[0].point + 0.008 * cell.plates[0].normal)
    emu = Emulator(replace(cell, plates=(moved,)), OFFSETS, np.random.default_rng(0))
    result = probe_contacts(emu, cell, _plan(poses, 1), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [EarlyContact]


def test_a_plate_within_the_tolerance_is_touched(cell, poses):
    moved = replace(cell.plates[0], point=cell.plates[0].point + 0.003 * cell.plates[0].normal)
    emu = Emulator(replace(cell, plates=(moved,)), OFFSETS, np.random.default_rng(0))
    result = probe_contacts(emu, cell, _plan(poses, 2), config=IN_ORDER)
    assert len(result) == 2 and not result.failures
    assert np.all(np.abs(result.height - 0.003) < 0.004)  # offsets add millimetres


def test_a_plate_further_than_the_tolerance_is_missed(cell, poses):
    moved = replace(cell.plates[0], point=cell.plates[0].point - 0.009 * cell.plates[0].normal)
    emu = Emulator(replace(cell, plates=(moved,)), OFFSETS, np.random.default_rng(0))
    result = probe_contacts(emu, cell, _plan(poses, 1), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [ContactNotDetected]
