"""The walk intensity learned from a robot's innovations converges to the emulator's.

A day of half-hourly checks of five contacts, synthetic from the linear model
on the emulator's true drift (tests/monitors/synthetic.py), keeps this fast;
tests/monitors/test_emulated_shift.py shows the same on real emulator contacts
over a shift.
"""

from __future__ import annotations

import numpy as np
import pytest

from monitors.accuracy import current_error, tcp_error
from monitors.drift import DEFAULT_WALK_STD, DriftFilter
from monitors.noise_learning import SCALE_BOUNDS, CheckTerms, check_terms, learned_scale
from sim.drift import DriftConfig, offsets_at
from tests.support.drift_synthetic import T0, SyntheticChecks, at

ALL = np.ones(6, dtype=bool)
VERSION_COV = np.eye(6) * (1e-4) ** 2
THERMAL = (0.0, 4e-4, -3e-4, 2e-4, 0.0, 0.0)  # rad, a warm-up of about half a millimetre


def _day(setup, metric, walk_std: float, seed: int):
    """Return the filter after a day of checks and the share of times truth was in 2 std."""
    drift = DriftConfig(walk_std=walk_std, thermal_plateau=THERMAL, seed=seed)
    checks = SyntheticChecks(setup, drift, np.random.default_rng(seed))
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV)
    inside = []
    for k in range(1, 49):
        seconds = 1800.0 * k
        error = offsets_at(drift, seconds)
        truth = float(np.sqrt(error @ metric @ error))
        x, p = filt.predicted(at(seconds))
        before = tcp_error(x[:6], p[:6, :6], metric)
        filt.update_contacts(at(seconds), checks.check(seconds, np.zeros(6)))
        after = current_error(filt, metric)
        inside += [abs(truth - e.rms_m) <= 2 * e.std_m for e in (before, after)]
    return filt, float(np.mean(inside))


@pytest.mark.parametrize(
    ("walk_std", "seed"),
    [(3e-7, 11), (1e-6, 12), (3e-6, 13), (6e-6, 14)],
)
def test_a_day_of_checks_learns_the_walk_within_a_factor_two(three_plates, metric, walk_std, seed):
    """From the default (6.8e-7 rad/sqrt s) to walks of 0.4 to 9 times it."""
    filt, coverage = _day(three_plates, metric, walk_std, seed)
    ratio = filt.walk_intensity_ / walk_std**2
    assert 0.5 < ratio < 2.0, (filt.walk_std_, walk_std)
    assert coverage >= 0.9, coverage


def test_a_faster_robot_learns_a_larger_walk(three_plates, metric):
    slow, _ = _day(three_plates, metric, 5e-7, 21)
    fast, _ = _day(three_plates, metric, 4e-6, 21)
    assert slow.walk_std_ < DEFAULT_WALK_STD < fast.walk_std_


def test_the_likelihood_peaks_at_the_true_scale():
    """Exact whitened innovations drawn at scale 3: the ML scale is 3 within its noise."""
    rng = np.random.default_rng(1)
    window = []
    for _ in range(400):
        lam = rng.uniform(0.5, 5.0, 4)
        w = rng.standard_normal(4) * np.sqrt(1.0 + 3.0 * lam)
        window.append(CheckTerms(lam, w**2))
    assert learned_scale(window, 1.0) == pytest.approx(3.0, rel=0.15)


def test_the_learned_scale_stays_within_its_bounds():
    huge = [CheckTerms(np.array([1.0]), np.array([1e8]))] * 10
    tiny = [CheckTerms(np.array([1.0]), np.array([0.0]))] * 10
    assert learned_scale(huge, 1.0) == pytest.approx(SCALE_BOUNDS[1], rel=1e-2)
    assert learned_scale(tiny, 1.0) == pytest.approx(SCALE_BOUNDS[0], rel=1e-2)
    assert learned_scale([], 2.5) == 2.5


def test_check_terms_reproduce_the_likelihood():
    """The compact terms give the same s-dependence as the full Gaussian log-density."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(5, 5))
    rest = a @ a.T + np.eye(5)
    b = rng.normal(size=(5, 2))
    walk = b @ b.T
    nu = rng.normal(size=5)
    terms = check_terms(rest, walk, nu)
    assert len(terms.lam) == 2

    def full(s: float) -> float:
        cov = rest + s * walk
        return 0.5 * (np.linalg.slogdet(cov)[1] + nu @ np.linalg.solve(cov, nu))

    def compact(s: float) -> float:
        grown = 1 + s * terms.lam
        return 0.5 * float(np.sum(np.log(grown) + terms.w2 / grown))

    quad0 = nu @ np.linalg.solve(rest, nu) - float(np.sum(terms.w2))
    offset = full(0.0) - compact(0.0)
    assert offset == pytest.approx(0.5 * (np.linalg.slogdet(rest)[1] + quad0))
    for s in (0.1, 1.0, 7.0):
        assert full(s) - compact(s) == pytest.approx(offset, rel=1e-9)
