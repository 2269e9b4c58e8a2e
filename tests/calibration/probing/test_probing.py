"""Contact probing on the emulated cell: the procedure, its result, the plan helpers."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest

from calibration.design.design import candidate_pool, select
from calibration.design.sampler import ContactPoses, sample_contact_poses
from calibration.design.tour import visiting_order
from calibration.errors import ContactNotDetected, IKFailed, ProtectiveStop
from calibration.io.setup import load_setup
from calibration.models.kinematics import tcp_pose_jacobian
from calibration.probing.procedure import ProbingConfig, probe_contacts
from calibration.probing.result import NoContactRecorded, ProbingProgress
from calibration.probing.robot import ControllerState
from sim.emulator import Emulator, EmulatorConfig
from sim.faults import PlateMissingFault, ProtectiveStopFault
from tests.support.cells import EXAMPLE, OFFSETS, model_tcp, true_height


@pytest.fixture(scope="module")
def cell():
    return load_setup(EXAMPLE)


@pytest.fixture(scope="module")
def plan(cell):
    return sample_contact_poses(cell, 5, np.random.default_rng(21))


@pytest.fixture(scope="module")
def run(cell, plan):
    """One probing run of the five poses with noise off, and its emulator afterwards."""
    emu = Emulator(cell, OFFSETS, np.random.default_rng(1))
    seen: list[ProbingProgress] = []
    start = emu.time()
    result = probe_contacts(emu, cell, plan, progress=seen.append)
    return result, emu, seen, emu.time() - start


def test_every_planned_pose_gives_one_sample(run, plan):
    result, _, _, _ = run
    assert not result.failures and result.aborted is None
    assert sorted(result.pose_index) == list(range(len(plan)))
    assert result.q_read.shape == (5, 6) and result.wrench.shape == (5, 6)
    assert result.t.shape == result.height.shape == result.plate_index.shape == (5,)
    assert np.all(np.diff(result.t) > 0)


def test_samples_are_on_the_true_surface(run, cell):
    result, emu, _, _ = run
    assert np.max(np.abs(true_height(cell, emu.true_tcp(result.q_read)))) < 20e-6


def test_heights_show_the_model_error_the_calibration_removes(run, cell):
    result, _, _, _ = run
    predicted = true_height(cell, model_tcp(cell, result.q_read + OFFSETS))  # ~0: truth
    nominal = true_height(cell, model_tcp(cell, result.q_read))
    assert np.allclose(result.height, nominal, atol=1e-12)
    assert np.max(np.abs(predicted)) < 20e-6 and np.max(np.abs(nominal)) > 2e-4


def test_wrench_is_the_plate_pushing_back_in_the_flange_frame(run, cell):
    result, _, _, _ = run
    _, rot, _ = tcp_pose_jacobian(cell.robot, result.q_read, cell.probe.tcp_in_flange)
    force_in_base = np.einsum("nij,nj->ni", rot, result.wrench[:, :3])
    magnitude = np.linalg.norm(force_in_base, axis=1)
    assert np.all((magnitude > 5.0) & (magnitude < 20.0))
    cosine = force_in_base @ cell.plates[0].normal / magnitude
    assert np.all(cosine > np.cos(np.radians(20)))  # friction 0.2: 11 deg static, more in impact
    # The tip touches with its hemisphere: the torque about the TCP is small.
    assert np.max(np.linalg.norm(result.wrench[:, 3:], axis=1)) < 0.05


def test_progress_and_cell_time(run):
    result, _, seen, elapsed = run
    assert [p.recorded for p in seen] == [1, 2, 3, 4, 5]
    assert sorted(p.pose_index for p in seen) == list(range(5))
    assert np.all(result.cell_time > 1.0) and np.all(result.cell_time < 15.0)
    assert result.cell_time.sum() == pytest.approx(elapsed, abs=1e-6)


def test_progress_carries_each_contact_as_the_result_records_it(run):
    result, _, seen, _ = run
    assert all(p.q_read is not None for p in seen)  # five poses, five contacts
    for row, progress in enumerate(seen):
        assert progress.pose_index == result.pose_index[row]
        assert progress.plate_index == result.plate_index[row]
        assert np.array_equal(progress.q_read, result.q_read[row])
        assert np.allclose(progress.wrench, result.wrench[row], rtol=0, atol=1e-12)
        assert progress.t == result.t[row]


def test_to_samples_carries_times_from_an_origin(run):
    result, _, _, _ = run
    origin = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
    samples = result.to_samples(origin)
    assert np.array_equal(samples.q_read, result.q_read)
    assert (samples.times[-1] - origin).total_seconds() == pytest.approx(result.t[-1])
    assert result.to_samples().times is None


def test_a_known_offset_estimate_puts_the_surface_where_the_model_says(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(2))
    result = probe_contacts(emu, cell, plan, offsets=OFFSETS, config=ProbingConfig(reorder=False))
    assert list(result.pose_index) == list(range(len(plan)))  # as planned
    assert np.max(np.abs(result.height)) < 20e-6


def test_cb_series_rate_and_compliance_still_touch(cell, plan):
    config = EmulatorConfig(sensing_rate=125.0, encoder_noise=1e-5)
    emu = Emulator(cell, OFFSETS, np.random.default_rng(3), config)
    result = probe_contacts(emu, cell, plan)
    assert len(result) == len(plan)
    assert np.max(np.abs(true_height(cell, emu.true_tcp(result.q_read)))) < 50e-6


def test_inputs_are_checked(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"offsets must have shape \(6,\)"):
        probe_contacts(emu, cell, plan, offsets=np.zeros(5))
    bad = ContactPoses(plan.plate_index[:2], plan.q[:3], plan.tcp[:3], plan.approach[:3])
    with pytest.raises(ValueError, match="plate_index"):
        probe_contacts(emu, cell, bad)
    wrong_plate = ContactPoses(plan.plate_index + 1, plan.q, plan.tcp, plan.approach)
    with pytest.raises(ValueError, match="plate"):
        probe_contacts(emu, cell, wrong_plate)
    with pytest.raises(ValueError, match="slow_window < tolerance"):
        ProbingConfig(tolerance=0.02)
    assert emu.time() < 0.01  # nothing moved


def test_an_empty_plan_gives_an_empty_result(cell):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    empty = ContactPoses(np.zeros(0, int), np.zeros((0, 6)), np.zeros((0, 3)), np.zeros((0, 3)))
    result = probe_contacts(emu, cell, empty)
    assert len(result) == 0 and result.q_read.shape == (0, 6) and result.cell_time.shape == (0,)


def _first(plan: ContactPoses, n: int) -> ContactPoses:
    return ContactPoses(plan.plate_index[:n], plan.q[:n], plan.tcp[:n], plan.approach[:n])


def _nearest_pose(cell, plan: ContactPoses, q_read: np.ndarray) -> np.ndarray:
    """Return, per contact reading (n, 6), the planned pose whose probe centre is nearest.

    In the base frame, not in joint space: the transit may reach a pose with
    some joints turned by whole turns. The planned centres are centimetres
    apart, the contacts millimetres off them (the hidden offsets).
    """
    tcp = model_tcp(cell, q_read)
    return np.argmin(np.linalg.norm(tcp[:, None] - plan.tcp[None], axis=2), axis=1)


def test_a_plan_in_visiting_order_is_driven_in_its_order(cell, plan):
    # Deliberately not the short tour: the reverse of it. The plan says it is
    # the route, so the run keeps it; the readings show which pose was touched.
    tour, _ = visiting_order(plan.q)
    order = tour[::-1]
    given = ContactPoses(
        plan.plate_index[order],
        plan.q[order],
        plan.tcp[order],
        plan.approach[order],
        in_visiting_order=True,
    )
    emu = Emulator(cell, OFFSETS, np.random.default_rng(5))
    result = probe_contacts(emu, cell, given)
    assert result.pose_index.tolist() == list(range(len(given)))
    assert _nearest_pose(cell, given, result.q_read).tolist() == list(range(len(given)))
    assert np.all(np.diff(result.t) > 0)


def test_a_plan_without_an_order_is_driven_in_the_tour_from_the_robots_pose(run, cell, plan):
    result, _, _, _ = run
    emu = Emulator(cell, OFFSETS, np.random.default_rng(1))
    expected, _ = visiting_order(plan.q, emu.read_joints())  # the emulator's start pose
    assert result.pose_index.tolist() == expected.tolist()
    assert _nearest_pose(cell, plan, result.q_read).tolist() == expected.tolist()


def test_the_designed_route_is_the_route_driven(cell):
    candidates = candidate_pool(cell, 300, np.random.default_rng(6))
    emu = Emulator(cell, OFFSETS, np.random.default_rng(6))
    design = select(cell, candidates, 8, q_start=emu.read_joints())
    result = probe_contacts(emu, cell, design.poses)
    assert result.pose_index.tolist() == list(range(8))
    assert _nearest_pose(cell, design.poses, result.q_read).tolist() == list(range(8))


def test_poses_without_a_clearance_configuration_are_failures_and_nothing_moves(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    config = ProbingConfig(clearance=2.0)  # 2 m above the plate: out of reach
    result = probe_contacts(emu, cell, plan, config=config)
    assert len(result) == 0 and result.aborted is None
    assert [type(f.error) for f in result.failures] == [IKFailed] * len(plan)
    assert "2000 mm above the contact" in str(result.failures[0].error)
    assert emu.time() < 0.01
    with pytest.raises(IKFailed, match="none of the 5 poses can be approached"):
        result.raise_for_failure()


def test_a_protective_stop_is_raised_as_itself(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    emu.inject(ProtectiveStopFault(approach=4, after_travel=0.002))  # during the second pose
    result = probe_contacts(emu, cell, plan, config=ProbingConfig(reorder=False))
    assert len(result) == 1 and isinstance(result.aborted, ProtectiveStop)
    with pytest.raises(ProtectiveStop, match="injected fault") as raised:
        result.raise_for_failure()
    assert raised.value is result.aborted


def test_every_pose_failing_raises_the_failures_kind(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    emu.inject(PlateMissingFault(plate=0))
    result = probe_contacts(emu, cell, _first(plan, 2))
    with pytest.raises(NoContactRecorded, match=r"all 2 poses failed \(ContactNotDetected 2\)"):
        result.raise_for_failure()
    assert all(isinstance(f.error, ContactNotDetected) for f in result.failures)


def test_a_usable_run_raises_nothing(run):
    result, _, _, _ = run
    assert result.raise_for_failure() is None


class CtrlCDuringAnApproach:
    """The emulator, with Ctrl-C arriving ``ticks`` controller ticks into an approach.

    A fault injection (a real cell cannot press Ctrl-C on demand): the
    ``approach``-th guarded approach is started and stepped tick by tick
    through the emulator's controller interface, then KeyboardInterrupt is
    raised with the motion still running, as a signal would arrive.
    ``failing_retract`` also makes every later retract raise a protective stop.
    """

    def __init__(self, emu: Emulator, approach: int, ticks: int, failing_retract=False):
        self.emu, self.approach_at, self.ticks = emu, approach, ticks
        self.failing_retract = failing_retract
        self.approaches = 0
        self.in_contact_at_interrupt: bool | None = None

    def __getattr__(self, name):
        return getattr(self.emu, name)

    def approach(self, direction, *, speed, force_threshold, max_travel):
        self.approaches += 1
        if self.approaches - 1 != self.approach_at:
            return self.emu.approach(
                direction, speed=speed, force_threshold=force_threshold, max_travel=max_travel
            )
        unit = np.asarray(direction) / np.linalg.norm(direction)
        self.emu.begin_linear_move(unit * max_travel, speed=speed, approach=True)
        for _ in range(self.ticks):
            self.emu.step()
        self.in_contact_at_interrupt = self.emu.probe_in_contact()
        raise KeyboardInterrupt

    def retract(self, offset_in_base, *, speed):
        if self.in_contact_at_interrupt is not None and self.failing_retract:
            raise ProtectiveStop("retract refused (injected)")
        self.emu.retract(offset_in_base, speed=speed)


def test_ctrl_c_in_contact_retracts_the_arm_and_re_raises(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    # Approach 2 is the confirming touch of the first pose: from 0.3 mm above
    # at 2 mm/s, 250 ticks at 500 Hz press the probe on the plate.
    robot = CtrlCDuringAnApproach(emu, approach=2, ticks=250)
    with pytest.raises(KeyboardInterrupt) as raised:
        probe_contacts(robot, cell, _first(plan, 2), config=ProbingConfig(reorder=False))
    assert robot.in_contact_at_interrupt  # the interrupt came with the probe on the plate
    assert not getattr(raised.value, "__notes__", [])
    assert emu.state() is ControllerState.READY and not emu.probe_in_contact()
    height = true_height(cell, emu.true_tcp(emu.read_joints()))[0]
    assert height > ProbingConfig().clearance - 0.01  # at clearance; the offsets move it by mm


def test_ctrl_c_with_a_failing_retract_reports_the_failure_on_the_interrupt(cell, plan):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(0))
    robot = CtrlCDuringAnApproach(emu, approach=2, ticks=250, failing_retract=True)
    with pytest.raises(KeyboardInterrupt) as raised:
        probe_contacts(robot, cell, _first(plan, 2), config=ProbingConfig(reorder=False))
    notes = getattr(raised.value, "__notes__", [])
    assert notes == [
        "retracting the arm after the interrupt failed: ProtectiveStop: "
        "protective stop: retract refused (injected)"
    ]
