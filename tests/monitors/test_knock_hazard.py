"""The knock hazard: its Gamma posterior and the probability of a knock since a measurement.

The predictive ``1 - (b / (b + dt))^a`` is checked against the Poisson
probability ``1 - exp(-lambda dt)`` integrated over the Gamma posterior
numerically (scipy's quadrature, a tolerance far above its error), and
against a seeded simulation of knock arrivals (20,000 robots: the rate drawn
from the prior, the first arrival exponential), within 4 standard errors of
a proportion.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from scipy import integrate, stats

from calibration.errors import InputError
from monitors.knock_hazard import (
    DEFAULT_PRIOR,
    HOUR_S,
    WALL_TIME,
    KnockHazard,
    KnockPrior,
    combined,
    job_exposure,
)

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)


def test_the_default_prior_is_one_knock_in_forty_hours():
    assert DEFAULT_PRIOR.alpha0 == 1.0
    assert DEFAULT_PRIOR.beta0_s == 40 * HOUR_S
    hazard = DEFAULT_PRIOR.posterior(0, 0.0)
    assert hazard.rate_per_s == pytest.approx(1 / (40 * HOUR_S))


def test_the_posterior_adds_the_knocks_to_the_shape_and_the_time_to_the_rate():
    prior = KnockPrior(alpha0=2.0, beta0_s=10 * HOUR_S)
    hazard = prior.posterior(3, 50 * HOUR_S)
    assert (hazard.alpha, hazard.beta_s) == (5.0, 60 * HOUR_S)
    assert hazard.rate_per_s == pytest.approx(5 / (60 * HOUR_S))
    # Over the same time, a robot knocked has a higher rate than a calm one,
    # whose rate falls below the prior's as the calm hours add up.
    calm = prior.posterior(0, 50 * HOUR_S)
    assert calm.rate_per_s < hazard.rate_per_s
    assert calm.rate_per_s < prior.posterior(0, 0.0).rate_per_s


@pytest.mark.parametrize(("alpha", "beta_h", "dt_h"), [(1.0, 40.0, 2.0), (4.0, 90.0, 8.0)])
def test_the_probability_is_the_poisson_one_averaged_over_the_gamma(alpha, beta_h, dt_h):
    hazard = KnockHazard(alpha=alpha, beta_s=beta_h * HOUR_S)
    dt = dt_h * HOUR_S
    gamma = stats.gamma(a=alpha, scale=1.0 / beta_h)  # the rate per hour
    averaged, error = integrate.quad(
        lambda lam: -math.expm1(-lam * dt_h) * gamma.pdf(lam), 0.0, np.inf, limit=200
    )
    assert error < 1e-7
    assert 0.01 < averaged < 0.5
    assert hazard.probability(dt) == pytest.approx(averaged, abs=1e-6)
    assert hazard.probability(dt) == pytest.approx(1 - (beta_h / (beta_h + dt_h)) ** alpha)


def test_the_probability_matches_simulated_knock_arrivals():
    rng = np.random.default_rng(11)
    n = 20_000
    rates = rng.gamma(DEFAULT_PRIOR.alpha0, 1.0 / DEFAULT_PRIOR.beta0_s, n)
    first = rng.exponential(1.0 / rates)
    dt = 2.0 * HOUR_S
    p = DEFAULT_PRIOR.posterior(0, 0.0).probability(dt)
    seen = float(np.mean(first <= dt))
    assert abs(seen - p) < 4 * math.sqrt(p * (1 - p) / n)


def test_five_percent_is_reached_after_about_two_hours_at_the_prior():
    hazard = DEFAULT_PRIOR.posterior(0, 0.0)
    dt = hazard.beta_s * 0.05 / 0.95  # 1 - b / (b + dt) = 0.05
    assert hazard.probability(dt) == pytest.approx(0.05)
    assert 2.0 * HOUR_S < dt < 2.2 * HOUR_S
    assert hazard.since(T0, T0 + timedelta(seconds=dt)) == pytest.approx(0.05)
    assert hazard.since(T0, T0 - timedelta(hours=1)) == 0.0  # before the measurement: none


def test_the_hazard_and_the_drift_combine_as_independent_causes():
    assert combined(0.0, 0.3) == pytest.approx(0.3)
    assert combined(0.2, 0.0) == pytest.approx(0.2)
    assert combined(0.2, 0.5) == pytest.approx(1 - 0.8 * 0.5)


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: KnockPrior(alpha0=0.0), "alpha0"),
        (lambda: KnockPrior(beta0_s=-1.0), "beta0_s"),
        (lambda: DEFAULT_PRIOR.posterior(-1, 0.0), "knocks"),
        (lambda: DEFAULT_PRIOR.posterior(0, float("nan")), "observed time"),
        (lambda: DEFAULT_PRIOR.posterior(0, 0.0).probability(float("inf")), "span"),
        (lambda: DEFAULT_PRIOR.posterior(0, 0.0).since(T0.replace(tzinfo=None), T0), "aware"),
    ],
)
def test_bad_input_is_refused_naming_what(make, words):
    with pytest.raises(InputError, match=words):
        make()


def test_exposure_counts_job_time_inside_the_plan_and_wall_time_outside():
    h = timedelta(hours=1)
    jobs = [(T0 + 1 * h, T0 + 2 * h), (T0 + 3 * h, T0 + 5 * h)]
    exposure = job_exposure(jobs, T0, T0 + 8 * h)
    assert exposure(T0, T0 + 8 * h) == 3 * HOUR_S  # the two jobs, no gap
    assert exposure(T0 + 1.5 * h, T0 + 4 * h) == 1.5 * HOUR_S  # half of each
    assert exposure(T0 - 2 * h, T0 + 10 * h) == (2 + 3 + 2) * HOUR_S  # unknown: all of it
    assert exposure(T0 + 2 * h, T0 + 3 * h) == 0.0  # a gap
    assert exposure(T0 + 4 * h, T0 + 1 * h) == 0.0
    assert WALL_TIME(T0, T0 + h) == HOUR_S


def test_an_exposed_hazard_rises_in_jobs_only():
    h = timedelta(hours=1)
    exposure = job_exposure([(T0 + h, T0 + 3 * h)], T0, T0 + 12 * h)
    hazard = DEFAULT_PRIOR.exposed(0, 0.0, exposure)
    assert hazard.since(T0, T0 + h) == 0.0  # idle before the job
    in_job = hazard.since(T0, T0 + 3 * h)
    assert in_job == pytest.approx(DEFAULT_PRIOR.posterior(0, 0.0).probability(2 * HOUR_S))
    assert hazard.since(T0, T0 + 12 * h) == in_job  # the night after it adds nothing
    with pytest.raises(InputError, match="ends before it starts"):
        job_exposure([], T0 + h, T0)
