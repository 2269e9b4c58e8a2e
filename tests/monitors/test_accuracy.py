"""TCP error over the working volume, the exceedance probability and the predicted crossing."""

from __future__ import annotations

import json
from datetime import timedelta

import numpy as np
import pytest
from scipy.stats import norm

from calibration.design.advise import workspace_configurations
from calibration.errors import InputError
from calibration.models.kinematics import tcp_positions
from monitors.accuracy import (
    current_error,
    exceedance_at,
    exceedance_probability,
    observe_position_error,
    predicted_crossing,
    summary,
    tcp_error,
    working_volume_metric,
)
from monitors.drift import DriftFilter, DriftModel
from tests.support.drift_synthetic import T0, at

ALL = np.ones(6, dtype=bool)


def test_the_metric_gives_the_mean_square_tcp_displacement(three_plates):
    """e^T M e is the mean square TCP displacement of a small offset error (to first order)."""
    rng = np.random.default_rng(3)
    q = workspace_configurations(three_plates.robot, 200, rng)
    metric = working_volume_metric(three_plates, q)
    error = rng.normal(0.0, 1e-5, 6)
    tcp = three_plates.probe.tcp_in_flange
    moved = tcp_positions(three_plates.robot, q + error, tcp) - tcp_positions(
        three_plates.robot, q, tcp
    )
    mean_square = float(np.mean(np.sum(moved**2, axis=1)))
    assert error @ metric @ error == pytest.approx(mean_square, rel=1e-4)


def test_the_rms_and_its_std_match_monte_carlo(metric):
    rng = np.random.default_rng(4)
    a = rng.normal(size=(6, 6)) * 2e-4
    cov = a @ a.T
    for mean in (np.zeros(6), rng.normal(0.0, 1e-3, 6)):
        estimate = tcp_error(mean, cov, metric)
        e = rng.multivariate_normal(mean, cov, 200_000)
        q = np.einsum("ni,ij,nj->n", e, metric, e)
        assert estimate.rms_m == pytest.approx(np.sqrt(q.mean()), rel=0.01)
        # Delta method: within 30 % of the sampled std of sqrt(Q) (exact for the square).
        assert estimate.std_m == pytest.approx(np.sqrt(q).std(), rel=0.3)


def test_exceedance_matches_the_exact_tail_of_a_rank_one_metric():
    """M = a a^T: sqrt(Q) = |a . e|, a normal's absolute value, whose tail is exact."""
    a = np.array([0.5, 0.3, -0.2, 0.1, 0.05, 0.0])
    metric = np.outer(a, a)
    rng = np.random.default_rng(5)
    b = rng.normal(size=(6, 6)) * 1e-3
    cov = b @ b.T
    mean = rng.normal(0.0, 1e-3, 6)
    mu, sd = a @ mean, np.sqrt(a @ cov @ a)
    for threshold in (0.5 * sd, sd, 2 * sd):
        exact = norm.sf((threshold - mu) / sd) + norm.cdf((-threshold - mu) / sd)
        mc = exceedance_probability(mean, cov, metric, threshold, draws=20000, seed=1)
        # Monte Carlo: 4 binomial std of 20000 draws.
        assert abs(mc - exact) < 4 * np.sqrt(exact * (1 - exact) / 20000), (mc, exact)


def test_the_crossing_is_where_the_probability_passes_the_risk(metric):
    filt = DriftFilter(ALL, T0, covariance=np.eye(6) * 1e-10)
    crossing = predicted_crossing(filt, metric, 5e-4, 0.05, timedelta(days=30))
    assert crossing.time is not None and crossing.probability_now < 0.05
    seconds = (crossing.time - T0).total_seconds()

    def risk(s: float) -> float:
        x, p = filt.predicted(at(s))
        return exceedance_probability(x[:6], p[:6, :6], metric, 5e-4)

    assert risk(seconds) > 0.05 >= risk(seconds - 2.0)
    # Not a straight line: the mean stays 0, only the spread grows.
    assert not filt.predicted(crossing.time)[0].any()


def test_a_faster_walk_crosses_sooner_and_no_walk_never(metric):
    slow = DriftFilter(ALL, T0, covariance=np.eye(6) * 1e-10)
    fast = DriftFilter(ALL, T0, model=DriftModel(walk_std=3e-6), covariance=np.eye(6) * 1e-10)
    t_slow = predicted_crossing(slow, metric, 5e-4, 0.05, timedelta(days=30)).time
    t_fast = predicted_crossing(fast, metric, 5e-4, 0.05, timedelta(days=30)).time
    assert t_fast is not None and t_slow is not None and t_fast < t_slow
    still = DriftFilter(
        ALL, T0, model=DriftModel(walk_std=1e-12, rate_std=1e-15), covariance=np.eye(6) * 1e-10
    )
    none = predicted_crossing(still, metric, 5e-4, 0.05, timedelta(days=30))
    assert none.time is None and none.probability_at_horizon < 0.05
    already = predicted_crossing(slow, metric, 1e-6, 0.05, timedelta(days=1))
    assert already.time == T0


def test_an_observed_error_far_from_the_estimate_requests_a_calibration(metric):
    filt = DriftFilter(ALL, T0, covariance=np.eye(6) * 1e-10)
    filt.x_[:6] = 2e-4
    estimate = current_error(filt, metric)
    agreeing = observe_position_error(filt, at(60.0), estimate.rms_m, 2e-5, metric)
    assert not agreeing.knock_suspected and agreeing.request is None
    far = observe_position_error(filt, at(120.0), estimate.rms_m + 2e-3, 2e-5, metric)
    assert far.knock_suspected and far.request == "calibration"
    assert current_error(filt, metric).rms_m > estimate.rms_m
    with pytest.raises(InputError, match="std_m must be positive"):
        observe_position_error(filt, at(180.0), 1e-4, 0.0, metric)


def test_an_observation_pulls_the_estimate_towards_it(metric):
    filt = DriftFilter(ALL, T0, covariance=np.eye(6) * 1e-8)
    filt.x_[:6] = 1e-4
    before = current_error(filt, metric)
    observe_position_error(filt, at(1.0), before.rms_m * 1.2, before.std_m, metric)
    after = current_error(filt, metric)
    assert before.rms_m < after.rms_m < 1.2 * before.rms_m and after.std_m < before.std_m


def test_bad_thresholds_and_risks_are_refused(metric):
    filt = DriftFilter(ALL, T0)
    with pytest.raises(InputError, match="threshold"):
        exceedance_probability(np.zeros(6), np.eye(6), metric, -1.0)
    with pytest.raises(InputError, match="risk"):
        predicted_crossing(filt, metric, 1e-3, 1.5, timedelta(days=1))
    with pytest.raises(InputError, match="horizon"):
        predicted_crossing(filt, metric, 1e-3, 0.05, timedelta(0))
    with pytest.raises(InputError, match="configurations"):
        working_volume_metric(None, np.zeros((0, 6)))  # type: ignore[arg-type]


def test_the_summary_reports_unmonitored_joints_as_such(metric):
    mask = np.array([True, True, True, True, True, False])
    filt = DriftFilter(mask, T0, covariance=np.eye(6) * 1e-10, version_id=4)
    out = summary(filt, metric, 5e-4, 0.05, timedelta(days=30))
    json.dumps(out, allow_nan=False)
    assert out["offsets"][5] == {"monitored": False, "error_rad": None, "std_rad": None}
    assert out["offsets"][0]["monitored"] and out["offsets"][0]["std_rad"] == pytest.approx(1e-5)
    crossing = predicted_crossing(filt, metric, 5e-4, 0.05, timedelta(days=30)).time
    assert crossing is not None and out["crossing"] == crossing.isoformat()
    assert exceedance_at(filt, crossing, metric, 5e-4) > 0.05
    assert out["version_id"] == 4 and out["tcp_error_m"] == current_error(filt, metric).rms_m
