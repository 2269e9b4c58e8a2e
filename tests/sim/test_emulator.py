"""The emulated cell behind the Robot protocol: readings, tare, guarded approach, guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.errors import ProtectiveStop
from calibration.probing.robot import ControllerState
from sim import mjcf
from sim.drift import DriftConfig
from sim.emulator import HOME, Emulator, EmulatorConfig
from sim.errors import SimulationUnstable
from sim.faults import NumericalFault
from sim.mjcf import SceneOptions
from tests.support.cells import OFFSETS, go_above, model_tcp, true_height


def _emulator(setup, config=None, offsets=OFFSETS, seed=0):
    return Emulator(setup, offsets, np.random.default_rng(seed), config)


def test_readings_are_true_angles_minus_the_hidden_offsets(cell):
    emu = _emulator(cell)
    assert np.allclose(emu.read_joints() + OFFSETS, emu.true_joint_angles(), atol=1e-12)
    assert np.allclose(emu.read_joints(), HOME, atol=1e-6)  # held where it started


def test_the_hidden_truth_cannot_be_changed_through_what_accessors_return(cell):
    drift = DriftConfig(initial=tuple(OFFSETS), thermal_plateau=(1e-3,) * 6)
    for offsets in (OFFSETS.copy(), drift):  # fixed and drifting truth
        emu = _emulator(cell, offsets=offsets)
        q_read = emu.read_joints()
        truth, tcp_before = emu.true_offsets().copy(), emu.true_tcp(q_read)
        returned = [
            emu.true_offsets(),
            emu.true_joint_angles(),
            emu.true_tcp(q_read),
            emu.live_tcp(),
            emu.commanded_joints(),
            emu.step().q_read,
            emu.step().wrench,
        ]
        for array in returned:
            with pytest.raises(ValueError, match="read-only"):
                array[0] = 1.0
        for array in returned:  # and a writable view or copy of them is detached
            detached = np.array(array)
            detached[:] = 1.0
        with pytest.raises(AttributeError):
            emu.config = EmulatorConfig(encoder_noise=1.0)  # type: ignore[misc]
        with pytest.raises(AttributeError):
            emu.drift = DriftConfig()  # type: ignore[misc]
        assert np.array_equal(emu.true_offsets(), truth)
        assert np.array_equal(emu.true_tcp(q_read), tcp_before)


def test_a_caller_changing_its_offsets_array_does_not_move_the_truth(cell):
    offsets = OFFSETS.copy()
    emu = _emulator(cell, offsets=offsets)
    offsets[:] = 0.0
    assert np.array_equal(emu.true_offsets(), OFFSETS)


def test_the_controller_front_end_interface(cell):
    emu = _emulator(cell, EmulatorConfig(sensing_rate=125.0))
    assert emu.period == pytest.approx(0.008)
    target = np.add(HOME, [0.2, 0.0, 0.0, 0.0, 0.0, 0.0])
    emu.begin_joint_move(target)
    emu.step()
    assert 0.0 < emu.commanded_joints()[0] - HOME[0] < 0.2  # the set-point ramps to the target
    while emu.moving:
        emu.step()
    assert np.allclose(emu.commanded_joints(), target, atol=1e-12)
    assert np.linalg.norm(emu.read_wrench()[:3]) > 1.0  # the probe's weight, untared
    emu.zero_ft_sensor()  # instantaneous: tared at the latest sample
    assert np.linalg.norm(emu.read_wrench()) < 1e-9


def test_tip_equals_the_kinematic_model_at_q_true(cell):
    emu = _emulator(cell)
    q_read = np.random.default_rng(5).uniform(-3, 3, (40, 6))
    expected = model_tcp(cell, q_read + OFFSETS)
    assert np.max(np.abs(emu.true_tcp(q_read) - expected)) < 1e-9
    # and the live arm, at rest after a move:
    emu.move_joints(np.array([0.5, -1.3, 1.4, -1.7, -1.5, 0.4]))
    live = emu.live_tcp()
    assert np.max(np.abs(live - model_tcp(cell, emu.read_joints() + OFFSETS)[0])) < 1e-6


def test_true_tcp_error_is_zero_with_the_true_offsets_only(cell):
    emu = _emulator(cell)
    q_read = np.random.default_rng(6).uniform(-3, 3, (40, 6))
    assert emu.true_tcp_error(OFFSETS, q_read) < 1e-12
    assert emu.true_tcp_error(np.zeros(6), q_read) > 1e-3


def test_link_errors_show_in_the_true_tcp_error(cell):
    config = EmulatorConfig(scene=SceneOptions(link_errors=(0.0, 2e-4, 0.0, 0.0, 0.0, 0.0)))
    emu = _emulator(cell, config)
    q_read = np.random.default_rng(6).uniform(-3, 3, (40, 6))
    assert emu.true_tcp_error(OFFSETS, q_read) == pytest.approx(2e-4, rel=1e-6)


def test_untared_sensor_reads_the_probe_weight_and_tare_removes_it(cell):
    emu = _emulator(cell)
    weight = mjcf.build_model(cell, SceneOptions()).body(mjcf.PROBE_BODY).mass[0] * 9.81
    assert np.allclose(emu.read_wrench()[:3], [0.0, 0.0, -weight], atol=1e-3)
    emu.tare()
    assert np.linalg.norm(emu.read_wrench()) < 1e-3
    emu.move_joints(np.add(HOME, [0.5, 0, 0, 0, 0, 0]))  # base turn: same load on the sensor
    assert np.linalg.norm(emu.read_wrench()[:3]) < 0.02
    emu.move_joints(np.add(HOME, [0.5, 0, 0, 0.3, 0, 0]))  # wrist tilt: tare again
    assert np.linalg.norm(emu.read_wrench()[:3]) == pytest.approx(
        2 * weight * np.sin(0.15), rel=0.05
    )


def test_encoder_noise_and_quantisation(cell):
    quantum = 2 * np.pi / 2**20
    emu = _emulator(cell, EmulatorConfig(encoder_noise=1e-5, encoder_quantum=quantum), seed=9)
    reads = np.array([emu.read_joints() for _ in range(2000)])
    assert np.allclose(reads / quantum, np.round(reads / quantum), atol=1e-6)
    std = reads.std(axis=0)
    assert np.all((std > 0.9e-5) & (std < 1.1e-5))  # 2000 draws: std within 5 %
    assert np.allclose(reads.mean(axis=0), HOME, atol=1e-6)


@pytest.mark.parametrize(
    ("label", "config", "limit"),
    [
        ("default 500 Hz stiff", EmulatorConfig(), 5e-6),
        ("CB-series 125 Hz", EmulatorConfig(sensing_rate=125.0), 5e-6),
        ("joint compliance", EmulatorConfig(scene=SceneOptions(compliance=True)), 50e-6),
    ],
)
def test_guarded_approach_stops_at_the_true_surface(cell, poses, label, config, limit):
    emu = _emulator(cell, config)
    errors, peaks = [], []
    for k in range(3):
        go_above(emu, cell, poses.q[k], poses.approach[k], 0.004)
        emu.tare()
        reading = emu.approach(
            poses.approach[k], speed=0.002, force_threshold=5.0, max_travel=0.012
        )
        assert reading.contacted, label
        errors.append(true_height(cell, emu.true_tcp(reading.q_read))[0])
        peaks.append(reading.max_force)
        assert 5.0 < np.linalg.norm(reading.wrench[:3]) < 20.0
        emu.retract(-poses.approach[k] * 0.05, speed=0.25)
    assert np.max(np.abs(errors)) < limit, (label, errors)
    assert max(peaks) < 20.0, (label, peaks)


def test_a_sample_pairs_the_sensors_with_the_pre_step_joints(cell):
    # MuJoCo computes a step's sensors and site frames from the state before
    # the step's integration: the sample keeps those joints, not the ones after.
    emu = _emulator(cell)
    emu.begin_joint_move(np.add(HOME, [0.8, 0.0, 0.0, 0.0, 0.0, 0.0]), speed=1.5)
    for _ in range(100):
        sample = emu.step()
    assert sample.moving
    site_at_sensing = emu.live_tcp()
    assert np.linalg.norm(emu.true_tcp(sample.q_read)[0] - site_at_sensing) < 1e-12
    after_step = emu.true_joint_angles() - emu.true_offsets()
    assert np.linalg.norm(emu.true_tcp(after_step)[0] - site_at_sensing) > 1e-4


def test_the_contact_reading_is_on_the_surface(cell, poses):
    emu = _emulator(cell)
    go_above(emu, cell, poses.q[0], poses.approach[0], 0.003)
    emu.tare()
    reading = emu.approach(poses.approach[0], max_travel=0.01)
    depth = -true_height(cell, emu.true_tcp(reading.q_read))[0]
    assert 0.0 < depth < 5e-6
    assert reading.t < emu.time()


def test_soft_contact_penetrates_further(cell, poses):
    emu = _emulator(cell, EmulatorConfig(scene=SceneOptions(contact_solref=(0.02, 1.0))))
    go_above(emu, cell, poses.q[0], poses.approach[0], 0.003)
    emu.tare()
    reading = emu.approach(poses.approach[0], speed=0.002, force_threshold=5.0, max_travel=0.01)
    depth = -true_height(cell, emu.true_tcp(reading.q_read))[0]
    assert 10e-6 < depth < 100e-6


def test_a_missed_surface_reports_no_contact_and_the_travel(cell, poses):
    emu = _emulator(cell)
    go_above(emu, cell, poses.q[0], poses.approach[0], 0.02)
    emu.tare()
    reading = emu.approach(-poses.approach[0], speed=0.01, force_threshold=5.0, max_travel=0.01)
    assert not reading.contacted and reading.travel == 0.01 and reading.max_force < 1.0


def test_hitting_at_speed_trips_the_force_limit(cell, poses):
    emu = _emulator(cell)
    go_above(emu, cell, poses.q[0], poses.approach[0], 0.01)
    emu.tare()
    with pytest.raises(ProtectiveStop, match="limit"):
        emu.approach(poses.approach[0], speed=0.1, force_threshold=1000.0, max_travel=0.02)
    assert emu.state() is ControllerState.PROTECTIVE_STOP
    with pytest.raises(ProtectiveStop, match="unlock"):
        emu.move_joints(HOME)
    emu.unlock_protective_stop()
    emu.retract(-poses.approach[0] * 0.03, speed=0.05)
    assert not emu.probe_in_contact()


def test_invalid_joint_targets_are_refused_before_any_motion(cell):
    emu = _emulator(cell)
    t = emu.time()
    for bad in ([0.0, -134.0, 0.0, 0.0, 0.0, 0.0], [np.nan] * 6, [0.0] * 5):
        with pytest.raises(ValueError):
            emu.move_joints(np.array(bad))
    assert emu.time() == t


def test_numerical_blow_up_raises_and_stays_failed(cell):
    emu = _emulator(cell)
    emu.inject(NumericalFault())
    with pytest.raises(SimulationUnstable):
        emu.move_joints(np.array(HOME) + 0.01)
    assert emu.state() is ControllerState.FAULT
    with pytest.raises(SimulationUnstable):
        emu.read_joints()


def test_every_step_of_a_long_run_is_free_of_mujoco_warnings(cell, poses):
    # Every tick checks MuJoCo's warning counters and raises SimulationUnstable
    # on any (test_numerical_blow_up_raises_and_stays_failed shows the guard fires).
    emu = _emulator(cell, EmulatorConfig(scene=SceneOptions(compliance=True)))
    for k in range(len(poses)):
        go_above(emu, cell, poses.q[k], poses.approach[k], 0.01)
    assert emu.state() is ControllerState.READY
    assert np.all(np.isfinite(emu.true_joint_angles()))


def test_drifting_offsets_move_the_readings_at_rest(cell):
    drift = DriftConfig(
        initial=tuple(OFFSETS), thermal_plateau=(1e-3,) * 6, thermal_time_constant=1.0
    )
    emu = Emulator(cell, drift, np.random.default_rng(0))
    before = emu.read_joints()
    emu.advance(5.0)  # the cell idles while the arm warms up
    assert emu.time() == pytest.approx(5.0 + 0.002 * 2, abs=0.05)
    offsets = emu.true_offsets()
    assert np.allclose(offsets - OFFSETS, 1e-3 * (1 - math.exp(-emu.time())), atol=1e-7)
    # The controller holds the readings; the true angles moved with the offsets.
    assert np.allclose(emu.read_joints(), before, atol=1e-7)
    assert emu.true_tcp_error(OFFSETS, before[None]) > 5e-4
    assert emu.true_tcp_error(offsets, before[None]) < 1e-12
