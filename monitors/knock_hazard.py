"""The knock hazard: the probability that a robot has been knocked since it was last measured.

The drift filter (:mod:`monitors.drift`) models a smooth error (a warm-up and
a walk); a knock (a collision, a crash into a fixture, a joint slipping) is a
jump it does not predict, seen only at the next check. Knocks are taken to
arrive as a Poisson process of rate ``lambda`` [1/s] per robot, constant in
time. The rate is not known: its prior is ``Gamma(alpha0, beta0)`` (shape
``alpha0``, rate ``beta0`` [s]); the default :data:`DEFAULT_PRIOR` is
``alpha0 = 1``, ``beta0 = 40 h`` (a mean of one knock in 40 h, with an
exponential spread: a documented default of the project, configurable, not
taken from any benchmark's generator). After ``n`` knocks flagged in an
observed time ``T`` (for the daemon: the knock alerts since the robot was
added to the store, over the wall time since then), the posterior is
``Gamma(alpha0 + n, beta0 + T)`` (:meth:`KnockPrior.posterior`), its mean rate
``(alpha0 + n) / (beta0 + T)``.

The probability of at least one knock in a span ``dt`` [s] after the last
measurement ``t0`` (the last check or calibration that updated the filter) is
the Gamma-Poisson predictive, exact:

    P(knock in dt) = 1 - (beta / (beta + dt)) ** alpha

(:meth:`KnockHazard.probability`), which is ``1 - exp(-lambda dt)`` averaged
over the posterior; for ``dt << beta`` it is ``~ alpha dt / beta``. At the
default prior, 5 % is reached after ``dt = beta0 * 0.05 / 0.95 ~ 2.1 h``.

**Exposure.** A robot is knocked when it moves: while its cell runs, not at
night or over a weekend. So time is counted as *exposure*: the time the
production plans cover (their horizons: the jobs and the moves between
them) inside the plans' span, and the wall time outside it (where nothing
is known, all of it, erring on the side of checking; :func:`job_exposure`).
The posterior's observed time and every span ``dt`` above are exposures;
without a plan (:data:`WALL_TIME`) they are wall time. Counted in wall time,
a robot running one 8 h shift a day would be credited with 24 knock-free
hours a day and its rate underestimated three times.

A knock is taken as putting the robot over its threshold: the knocks that
matter do (a few mrad on a joint is millimetres at the TCP, far over a
0.5 mm threshold); the small ones that do not are counted as well, which
makes the hazard err on the side of checking. The policy combines it with
the filter's drift probability as independent causes
(:mod:`service.runs.policy_view`): ``1 - (1 - p_drift) (1 - p_knock)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime

from calibration.errors import InputError

SOURCE = "knock hazard"
HOUR_S = 3600.0


@dataclass(frozen=True, kw_only=True)
class KnockPrior:
    """The Gamma prior of a robot's knock rate: shape ``alpha0`` [-], rate ``beta0_s`` [s]."""

    alpha0: float = 1.0
    beta0_s: float = 40.0 * HOUR_S

    def __post_init__(self) -> None:
        for name in ("alpha0", "beta0_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(SOURCE, f"{name} must be finite and positive, got {value!r}")

    def posterior(self, knocks: int, observed_s: float) -> KnockHazard:
        """Return the hazard after ``knocks`` flagged knocks in ``observed_s`` [s] observed."""
        if knocks < 0:
            raise InputError(SOURCE, f"knocks must not be negative, got {knocks!r}")
        if not (math.isfinite(observed_s) and observed_s >= 0):
            raise InputError(
                SOURCE, f"the observed time must be finite and >= 0 s, got {observed_s!r}"
            )
        return KnockHazard(alpha=self.alpha0 + knocks, beta_s=self.beta0_s + observed_s)

    def exposed(self, knocks: int, observed_s: float, exposure: Exposure) -> KnockHazard:
        """Return :meth:`posterior` with spans counted by ``exposure`` (``observed_s`` is one)."""
        hazard = self.posterior(knocks, observed_s)
        return KnockHazard(alpha=hazard.alpha, beta_s=hazard.beta_s, exposure=exposure)


DEFAULT_PRIOR = KnockPrior()


Exposure = Callable[[datetime, datetime], float]  # (t0, t) -> exposed seconds in [t0, t]


def wall_time(t0: datetime, t: datetime) -> float:
    """Return the wall time from ``t0`` to ``t`` [s] (0 when ``t`` is not later)."""
    return max((t - t0).total_seconds(), 0.0)


WALL_TIME: Exposure = wall_time


def job_exposure(
    jobs: Sequence[tuple[datetime, datetime]], known_from: datetime, known_until: datetime
) -> Exposure:
    """Return the exposure of ``jobs``: their time in ``[known_from, known_until]``, wall outside.

    ``jobs``: (start, end) of the exposed spans (plans' horizons, or jobs; any
    order; they do not overlap).
    """
    if known_until < known_from:
        raise InputError(SOURCE, "the plan's span ends before it starts")
    spans = sorted(jobs)

    def exposure(t0: datetime, t: datetime) -> float:
        if t <= t0:
            return 0.0
        outside = wall_time(t0, min(t, known_from)) + wall_time(max(t0, known_until), t)
        lo, hi = max(t0, known_from), min(t, known_until)
        inside = sum(wall_time(max(a, lo), min(b, hi)) for a, b in spans if a < hi and b > lo)
        return outside + inside

    return exposure


@dataclass(frozen=True, kw_only=True)
class KnockHazard:
    """The posterior Gamma(``alpha``, ``beta_s``) of a robot's knock rate (see the module).

    ``exposure`` turns a span of time into the exposed seconds in it (the
    job time of the plan; wall time by default).
    """

    alpha: float
    beta_s: float
    exposure: Exposure = field(default=WALL_TIME, compare=False)

    def __post_init__(self) -> None:
        for name in ("alpha", "beta_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(SOURCE, f"{name} must be finite and positive, got {value!r}")

    @property
    def rate_per_s(self) -> float:
        """The posterior mean knock rate ``alpha / beta`` [1/s]."""
        return self.alpha / self.beta_s

    def probability(self, dt_s: float) -> float:
        """Return P(at least one knock within ``dt_s`` [s]): ``1 - (b / (b + dt))^a``.

        A negative span is taken as 0 (nothing has happened yet).
        """
        if not math.isfinite(dt_s):
            raise InputError(SOURCE, f"the span must be finite, got {dt_s!r}")
        dt = max(dt_s, 0.0)
        return -math.expm1(-self.alpha * math.log1p(dt / self.beta_s))

    def since(self, t0: datetime, t: datetime) -> float:
        """Return P(a knock between the measurement at ``t0`` and ``t``), in exposed time."""
        if t0.tzinfo is None or t.tzinfo is None:
            raise InputError(SOURCE, "the knock hazard's times must be aware")
        return self.probability(self.exposure(t0, t))


def combined(p_drift: float, p_knock: float) -> float:
    """Return ``1 - (1 - p_drift)(1 - p_knock)``: over the threshold by drift or by a knock."""
    return 1.0 - (1.0 - p_drift) * (1.0 - p_knock)
