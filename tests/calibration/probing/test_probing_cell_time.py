"""Cell time of probing: the per-phase split, the fast approach to a predicted surface, accuracy.

Speed itself is measured by bench/sim.py (no timed assertions here); these
tests check that the time is accounted for, that the fast path is taken only
once the surface is predicted, that it never goes below the slow window, and
that the contact accuracy of the faster procedure is that of the old one.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from bench.sim import BEFORE_CELL_TIME
from calibration.design.design import CellTime, candidate_pool, select
from calibration.design.ik import standoff_joints
from calibration.design.sampler import ContactPoses
from calibration.design.transit import lowest_height, near_surface
from calibration.errors import NoSafeTransit
from calibration.io.setup import load_setup
from calibration.probing.procedure import PHASES, ProbingConfig, probe_contacts
from calibration.probing.surface_predictor import SurfacePredictor
from sim.config import emulator_config
from sim.emulator import HOME, Emulator
from sim.faults import PlateMissingFault
from tests.support.cells import EXAMPLE, EXAMPLES, OFFSETS, true_height

# The procedure's settings before the cell-time issue (bench/sim.py's baseline).
OLD = BEFORE_CELL_TIME


class Recorder:
    """The emulator, with the speed and travel of every guarded approach noted (a spy)."""

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        self.approaches: list[tuple[float, float]] = []

    def __getattr__(self, name: str):
        return getattr(self.emulator, name)

    def approach(self, direction, *, speed, force_threshold, max_travel):
        self.approaches.append((speed, max_travel))
        return self.emulator.approach(
            direction, speed=speed, force_threshold=force_threshold, max_travel=max_travel
        )


@pytest.fixture(scope="module")
def cell():
    return load_setup(EXAMPLE)


@pytest.fixture(scope="module")
def designed(cell):
    pool = candidate_pool(cell, 600, np.random.default_rng(2026))
    return select(cell, pool, 12, q_start=np.array(HOME)).poses


@pytest.fixture(scope="module")
def recorded(cell, designed):
    robot = Recorder(Emulator(cell, OFFSETS, np.random.default_rng(1)))
    return probe_contacts(robot, cell, designed), robot


def test_the_phases_add_up_to_each_poses_cell_time(recorded, designed):
    result, _ = recorded
    assert len(result) == len(designed) and result.phase_time.shape == (len(designed), len(PHASES))
    np.testing.assert_allclose(result.phase_time.sum(axis=1), result.cell_time, rtol=0, atol=1e-9)
    assert np.all(result.phase_time >= 0)
    transit, _, slow, confirm, retract = result.phase_time.T
    assert np.all(transit > 0) and np.all(slow > 0) and np.all(confirm > 0) and np.all(retract > 0)


def test_the_fast_guarded_approach_is_only_for_the_first_touches(recorded, designed):
    result, robot = recorded
    cfg = ProbingConfig()
    fast = [travel for speed, travel in robot.approaches if speed == cfg.fast_speed]
    searches = [travel for speed, travel in robot.approaches if speed == cfg.search_speed]
    assert len(searches) == len(designed)  # one first touch per pose
    # Before the surface is predicted each pose starts at the stand-off; after
    # a few the joint move ends just above the predicted surface instead.
    assert 1 <= len(fast) <= len(designed) // 2
    assert fast[0] == pytest.approx(cfg.standoff - cfg.tolerance - cfg.slow_window, abs=1e-3)
    later = np.array(searches[len(fast) :])
    # From the window's top: the predicted std is ~0.1 mm (the model's noise), so
    # the search starts within a millimetre or two, not at the stand-off.
    assert np.all(later < 0.003 + cfg.tolerance)
    assert np.all(result.phase_time[len(fast) :, 1] > 0)  # the joint move, counted as fast


def test_a_failed_pose_is_timed_too(cell, designed):
    emu = Emulator(cell, OFFSETS, np.random.default_rng(2))
    emu.inject(PlateMissingFault(plate=0))
    first = ContactPoses(
        designed.plate_index[:2], designed.q[:2], designed.tcp[:2], designed.approach[:2]
    )
    result = probe_contacts(emu, cell, first)
    assert len(result) == 0 and result.phase_time.shape == (len(result.cell_time), len(PHASES))
    np.testing.assert_allclose(result.phase_time.sum(axis=1), result.cell_time, rtol=0, atol=1e-9)
    assert np.all(result.phase_time[:, 2] > 0)  # the slow approach that met nothing


def test_the_contact_accuracy_is_that_of_the_old_procedure():
    """Seeded: the realistic cell's contact height error, new settings against old.

    Same poses, same sensor-noise seeds. The std may not grow beyond what two
    samples of this size scatter by (F test at 99 %), and the mean may not
    move beyond its standard error (Welch, 99.9 %).
    """
    setup = load_setup(EXAMPLES / "cell_realistic.toml")
    pool = candidate_pool(setup, 600, np.random.default_rng(7))
    poses = select(setup, pool, 30, q_start=np.array(HOME)).poses
    errors, failed = {}, {}
    for name, config in (("old", OLD), ("new", ProbingConfig())):
        heights, failures = [], []
        for seed in (1, 2):
            emu = Emulator(setup, OFFSETS, np.random.default_rng(seed), emulator_config(setup))
            result = probe_contacts(emu, setup, poses, config=config)
            heights.append(true_height(setup, emu.true_tcp(result.q_read)))
            failures += [(f.pose_index, type(f.error)) for f in result.failures]
        errors[name], failed[name] = np.concatenate(heights), failures
    # The pool holds a pose whose clearance configuration is not clear: neither
    # procedure has a transit to it; every other pose gives a contact in both.
    assert failed["new"] == failed["old"] and {e for _, e in failed["new"]} <= {NoSafeTransit}
    old, new = errors["old"], errors["new"]
    n = len(old)
    f_limit = stats.f.ppf(0.99, n - 1, n - 1)
    assert np.var(new, ddof=1) / np.var(old, ddof=1) < f_limit
    t = stats.ttest_ind(new, old, equal_var=False)
    assert t.pvalue > 0.001, (np.mean(new), np.mean(old))


def test_near_surface_ends_at_its_height_and_refuses_a_line_through_the_plate(cell, designed):
    q_contact, approach = designed.q[0], designed.approach[0]
    q_clear = standoff_joints(cell, q_contact[None], approach[None], 0.05)[0]
    q_near = near_surface(cell, q_contact, approach, q_clear, 0, 0.001)
    assert q_near is not None
    assert lowest_height(cell, q_near, q_near, 0) == pytest.approx(0.001, abs=1e-7)
    assert lowest_height(cell, q_clear, q_near, 0) >= 0.001 - 1e-5
    q_inside = standoff_joints(cell, q_contact[None], approach[None], -0.02)[0]
    assert lowest_height(cell, q_inside, q_clear, 0) == pytest.approx(-0.02, abs=1e-6)
    assert near_surface(cell, q_contact, approach, q_inside, 0, 0.001) is None


def test_the_slow_window_starts_at_the_prediction_plus_its_sigmas(cell, designed):
    predictor = SurfacePredictor(cell, 0.005, 0.005, 1e-4)
    centre, spread = predictor.predict(designed.q[0], 0)
    top, same = predictor.slow_from(designed.q[0], 0, sigmas=4.0, cap=0.006, margin=0.0003)
    assert same == spread and top == pytest.approx(centre + min(4 * spread, 0.006) + 0.0003)
    predictor.add(designed.q[0], 0, 0.001)
    top, narrower = predictor.slow_from(designed.q[1], 0, sigmas=4.0, cap=1.0, margin=0.0)
    centre, _ = predictor.predict(designed.q[1], 0)
    assert narrower < spread and top == pytest.approx(centre + 4 * narrower)


def test_probing_config_refuses_speeds_and_spreads_out_of_range():
    for bad in ({"search_speed": 0.0}, {"transit_acceleration": -1.0}):
        with pytest.raises(ValueError, match="must be positive"):
            ProbingConfig(**bad)
    with pytest.raises(ValueError, match="departure must be >= 0"):
        ProbingConfig(departure=-0.001)


def test_cell_time_counts_a_run_its_contacts_and_its_transit():
    timing = CellTime(per_contact_s=2.0, per_radian_s=0.5, per_run_s=4.0)
    assert timing.route(0, 3.0) == pytest.approx(1.5)
    assert timing.route(10, 3.0) == pytest.approx(4.0 + 20.0 + 1.5)
