"""The policy's risk curves from the drift filter: check first, the watched robot, knocks.

Real filters (monitors.drift) on the example cell, a frozen clock; the plain
policy's cases are in test_scheduler.py.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.design.check import choose_check_poses
from calibration.design.design import candidate_pool
from calibration.io.setup import load_setup
from monitors.accuracy import cell_metric, exceedance_at
from monitors.drift import DriftFilter, DriftModel
from monitors.knock_hazard import DEFAULT_PRIOR
from monitors.measurement import Measurement
from service.config.robot import RobotConfig
from service.runs.policy_view import check_information, scheduling_state
from service.scheduling.plan import Window
from service.scheduling.policy import (
    decide,
)
from tests.service.scheduling.test_scheduler import CONFIG, DUR, T0, _windows, at
from tests.support.cells import EXAMPLE


@pytest.fixture(scope="module")
def example():
    """The example cell's metric, its check information, a calibration's covariance."""
    setup = load_setup(EXAMPLE)
    pool = candidate_pool(setup, 300, np.random.default_rng(3))
    config = RobotConfig()
    chosen = choose_check_poses(setup, pool, config.check_contacts, sigma_m=config.contact_sigma_m)
    check = check_information(setup, pool.plate_index[chosen], pool.q[chosen], config.noise)
    covariance = np.diag([2.5e-5, 1.5e-5, 1.5e-5, 1.6e-5, 1.7e-5, 7e-5]) ** 2  # a 40-contact one
    return cell_metric(setup, np.random.default_rng(0)), check, covariance


def _calibrated(covariance, mean_rad=None) -> DriftFilter:
    """Return a filter restarted by a calibration ending at T0 (cold arm: the warm-up prior)."""
    filt = DriftFilter(np.ones(6, dtype=bool), T0, version_id=2, covariance=covariance)
    if mean_rad is not None:
        filt.x_[:6] = mean_rad
    return filt


# The plan right after a calibration at T0: jobs 0.5-1.5 h, 2-3 h, 3.5-8 h.
SHIFT = ((0, 30, None), (90, 120, "J1"), (180, 210, "J2"))


def test_right_after_a_calibration_a_check_comes_first(example):
    metric, check, covariance = example
    windows = _windows(*SHIFT)
    filt = _calibrated(covariance)
    judged = scheduling_state(filt, metric, 5e-4, last_check=T0, durations=DUR, check=check)
    assert judged.exceedance(at(480)) > CONFIG.risk  # the warm-up prior: "needs" a calibration
    assert judged.exceedance_after_check is not None
    assert judged.exceedance_after_check(at(30), at(480)) <= CONFIG.risk  # a check settles it
    decision = decide(at(1), judged, windows, [], CONFIG, horizon_end=at(480))
    assert decision.action == "check" and decision.window == windows[0], decision.reason
    assert decision.start >= T0 + CONFIG.recheck_after  # not at once: the rate shows with time
    assert decision.start + decision.duration <= decision.deadline
    assert judged.exceedance(decision.start + decision.duration) <= CONFIG.risk
    # The control: without the curve after a check the same state books a calibration at once.
    before = scheduling_state(filt, metric, 5e-4, last_check=T0, durations=DUR)
    assert decide(at(1), before, windows, [], CONFIG, horizon_end=at(480)).action == "calibrate"


def test_a_state_whose_mean_is_over_calibrates(example):
    metric, check, covariance = example
    windows = _windows(*SHIFT)
    filt = _calibrated(covariance, mean_rad=np.array([0.0, 1.5e-3, 0.0, 0.0, 0.0, 0.0]))
    judged = scheduling_state(
        filt,
        metric,
        5e-4,
        last_check=T0,
        durations=DUR,
        check=check,
        calibration_covariance=covariance,
    )
    assert judged.exceedance(at(1)) > 0.5  # over already: a check reads the same
    decision = decide(at(1), judged, windows, [], CONFIG, horizon_end=at(480))
    assert decision.action in ("calibrate", "alert") and decision.kind == "calibration"
    assert decision.window == windows[0]


def test_a_calibration_that_would_not_lower_the_risk_is_not_booked(example):
    metric, _, covariance = example
    windows = _windows((0, 30, "J0"), (90, 120, "J1"), (180, 210, "J2"))  # warm: at once
    # The risk is the walk still to come (a fast walk, no warm-up): a
    # calibration right after the last one buys nothing before the next window.
    model = DriftModel(walk_std=5e-6, rate_std=1e-12, learn=False)
    filt = DriftFilter(np.ones(6, dtype=bool), T0, model=model, covariance=covariance)
    judged = scheduling_state(
        filt, metric, 5e-4, last_check=T0, durations=DUR, calibration_covariance=covariance
    )
    assert judged.exceedance(at(480)) > CONFIG.risk
    assert judged.exceedance_after_calibration is not None
    gain = judged.exceedance(at(90)) - judged.exceedance_after_calibration(at(6), at(90))
    assert gain < CONFIG.risk  # before the next window, what a calibration now would buy
    decision = decide(at(1), judged, windows, [], CONFIG, horizon_end=at(480))
    # Watched instead: one check a window, the next (this one had its calibration at T0).
    assert decision.action == "check" and "watched" in decision.reason
    assert decision.window == windows[1]
    # The control: without the curve after a calibration, the calibration is booked now.
    blind = replace(judged, exceedance_after_calibration=None)
    assert decide(at(1), blind, windows, [], CONFIG, horizon_end=at(480)).action == "calibrate"


def test_the_curve_after_a_check_is_the_filters_update_by_a_reading_of_its_mean(example):
    metric, check, covariance = example
    model = DriftModel(learn=False)  # the learning would read a zero innovation as a slow walk
    filt = DriftFilter(np.ones(6, dtype=bool), T0, model=model, covariance=covariance)
    filt.x_[6:] = 1e-7  # a warm-up under way: the mean moves
    judged = scheduling_state(filt, metric, 5e-4, last_check=T0, durations=DUR, check=check)
    assert judged.exceedance_after_check is not None
    checked = DriftFilter.from_state_dict(filt.state_dict())
    x, _ = checked.predicted(at(40))
    reading = Measurement(-check.rows @ x[:6], check.rows, check.variances)
    assert not checked.update_contacts(at(40), reading).knock_suspected
    np.testing.assert_allclose(checked.x_, x, atol=1e-15)  # the mean unchanged
    for minutes in (40, 120, 480):
        expected = exceedance_at(checked, at(minutes), metric, 5e-4)
        assert judged.exceedance_after_check(at(40), at(minutes)) == pytest.approx(expected)
    assert judged.exceedance_after_check(at(40), at(480)) < judged.exceedance(at(480))


def test_the_curve_after_a_calibration_is_the_filter_restarted_from_its_covariance(example):
    metric, _, covariance = example
    filt = _calibrated(covariance, mean_rad=np.full(6, 2e-4))
    judged = scheduling_state(
        filt, metric, 5e-4, last_check=T0, durations=DUR, calibration_covariance=covariance
    )
    assert judged.exceedance_after_calibration is not None
    restarted = DriftFilter.from_state_dict(filt.state_dict())
    restarted.restart(at(30), filt.version_id, covariance)
    for minutes in (30, 90, 480):
        expected = exceedance_at(restarted, at(minutes), metric, 5e-4)
        assert judged.exceedance_after_calibration(at(30), at(minutes)) == pytest.approx(expected)


# -- the knock hazard ----------------------------------------------------------
# Ten-minute windows every hour (a job between each two), a calibration at T0.
HOURLY = ((0, 10, None), *((60 * k - 10, 60 * k, f"J{k}") for k in range(1, 9)))


def _calm(covariance) -> DriftFilter:
    """A filter right after a calibration at T0 whose drift risk stays ~0 over the shift."""
    model = DriftModel(walk_std=1e-9, rate_std=1e-12, learn=False)
    return DriftFilter(np.ones(6, dtype=bool), T0, model=model, covariance=covariance)


def _hazard_state(example, hazard):
    metric, check, covariance = example
    return scheduling_state(
        _calm(covariance),
        metric,
        5e-4,
        last_check=T0,
        durations=DUR,
        check=check,
        calibration_covariance=covariance,
        knock=hazard,
    )


def test_the_curves_with_the_hazard_combine_the_drift_and_the_knocks_since_the_last_run(example):
    hazard = DEFAULT_PRIOR.posterior(2, 30 * 3600.0)
    judged = _hazard_state(example, hazard)
    plain = _hazard_state(example, None)
    assert judged.exceedance_after_check is not None and plain.exceedance_after_check is not None
    after_cal, plain_cal = judged.exceedance_after_calibration, plain.exceedance_after_calibration
    assert after_cal is not None and plain_cal is not None
    for minutes in (30, 120, 480):
        t = at(minutes)
        knock = 1 - (hazard.beta_s / (hazard.beta_s + minutes * 60.0)) ** hazard.alpha
        assert judged.exceedance(t) == pytest.approx(1 - (1 - plain.exceedance(t)) * (1 - knock))
        # After a run at 20 min the knocks count from there.
        since = 1 - (hazard.beta_s / (hazard.beta_s + (minutes - 20) * 60.0)) ** hazard.alpha
        drift = plain.exceedance_after_check(at(20), t)
        assert judged.exceedance_after_check(at(20), t) == pytest.approx(
            1 - (1 - drift) * (1 - since)
        )
        drift = plain_cal(at(20), t)
        assert after_cal(at(20), t) == pytest.approx(1 - (1 - drift) * (1 - since))
    assert plain.exceedance(at(480)) < 1e-3  # the calm filter: the risk is the knocks'


def _first_check(judged, windows) -> Window:
    decision = decide(at(1), judged, windows, [], CONFIG, horizon_end=at(480))
    assert decision.action == "check", decision.reason
    assert decision.window is not None and decision.start is not None
    return decision.window


def test_a_calm_robot_checks_once_the_knock_probability_passes_the_risk(example):
    windows = _windows(*HOURLY)
    hazard = DEFAULT_PRIOR.posterior(0, 0.0)
    judged = _hazard_state(example, hazard)
    window = _first_check(judged, windows)
    # The last window before the knock probability since the calibration
    # passes the risk at the next window's start (~2.1 h at the prior).
    after = windows[windows.index(window) + 1].start
    assert hazard.since(T0, after) > CONFIG.risk
    assert hazard.since(T0, window.start) <= CONFIG.risk
    assert window == windows[2]  # 110-120 min: 6.6 % at 170 min, 4.4 % at 110 min
    # The control: the same robot without the hazard is idle all shift long.
    plain = _hazard_state(example, None)
    assert decide(at(1), plain, windows, [], CONFIG, horizon_end=at(480)).action == "idle"


def test_a_robot_knocked_often_checks_sooner(example):
    windows = _windows(*HOURLY)
    calm = _first_check(_hazard_state(example, DEFAULT_PRIOR.posterior(0, 40 * 3600.0)), windows)
    knocked = _first_check(_hazard_state(example, DEFAULT_PRIOR.posterior(5, 40 * 3600.0)), windows)
    assert knocked.start < calm.start
    assert knocked == windows[1]  # 6 knocks in 80 h: 5 % after ~41 min


# -- the guard ---------------------------------------------------------------
