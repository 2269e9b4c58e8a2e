"""From the drift filter's state: the TCP error over the working volume, its risk, its crossing.

The TCP error at a configuration ``c`` caused by an offset error ``e`` is, to
first order, ``Jp(c) e`` (``Jp`` the 3x6 TCP position Jacobian [m/rad]). Its
mean square over representative configurations of the cell is ``e^T M e``
with ``M = mean_c Jp(c)^T Jp(c)`` (:func:`working_volume_metric`). For
``e ~ N(mu, P)`` the square ``Q = e^T M e`` has

    E[Q] = mu^T M mu + tr(M P),   Var[Q] = 2 tr((M P)^2) + 4 mu^T M P M mu

(exact for a Gaussian); the estimated RMS error is ``sqrt(E[Q])`` and its
std ``sqrt(Var Q) / (2 sqrt(E Q))`` (delta method).

``P(Q > threshold^2)`` (a generalised chi-square) is computed by Monte Carlo
with fixed standard-normal draws (``draws`` of them from ``seed``): the same
draws at every time (common random numbers), so the probability is a smooth
function of the time and the crossing search (grid, then bisection) is
well-defined. Tested against the exact normal tail of a rank-one ``M``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import numpy as np

from calibration.design.advise import workspace_configurations
from calibration.errors import InputError
from calibration.identify.problem import N_OFFSETS
from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_position_jacobian
from monitors.drift import DriftFilter, UpdateResult

SOURCE = "accuracy"
N_CONFIGURATIONS = 300  # representative configurations of the working volume
DRAWS = 4000  # Monte Carlo draws: +-0.35 % at a 5 % probability
GRID = 48  # times on the crossing search grid before bisection
BISECTIONS = 30


def working_volume_metric(setup: CellSetup, configurations: np.ndarray) -> np.ndarray:
    """Return ``M = mean Jp^T Jp`` (6, 6) [m^2/rad^2] over ``configurations`` (n, 6) [rad]."""
    q = np.asarray(configurations, dtype=float)
    if q.ndim != 2 or q.shape[1] != N_OFFSETS or len(q) == 0:
        raise InputError(SOURCE, f"configurations must have shape (n, 6), got {q.shape}")
    _, jac = tcp_position_jacobian(setup.robot, q, setup.probe.tcp_in_flange)
    metric = np.einsum("nij,nik->jk", jac, jac) / len(q)
    return 0.5 * (metric + metric.T)


def cell_metric(setup: CellSetup, rng: np.random.Generator) -> np.ndarray:
    """Return :func:`working_volume_metric` over 300 random configurations within the limits."""
    return working_volume_metric(
        setup, workspace_configurations(setup.robot, N_CONFIGURATIONS, rng)
    )


@dataclass(frozen=True, kw_only=True)
class TcpError:
    """Estimated RMS TCP error over the working volume and its std [m]."""

    rms_m: float
    std_m: float


def tcp_error(mean: np.ndarray, covariance: np.ndarray, metric: np.ndarray) -> TcpError:
    """Return the RMS TCP error of an offset error ``N(mean (6,), covariance (6, 6))`` [rad]."""
    mp = metric @ covariance
    expected = float(mean @ metric @ mean + np.trace(mp))
    variance = float(2.0 * np.trace(mp @ mp) + 4.0 * mean @ metric @ covariance @ metric @ mean)
    rms = math.sqrt(max(expected, 0.0))
    std = math.sqrt(max(variance, 0.0)) / (2.0 * rms) if rms > 0 else 0.0
    return TcpError(rms_m=rms, std_m=std)


def _draws(draws: int, seed: int) -> np.ndarray:
    """Return the fixed standard-normal draws (draws, 6)."""
    return np.random.default_rng(seed).standard_normal((draws, N_OFFSETS))


def exceedance_probability(
    mean: np.ndarray,
    covariance: np.ndarray,
    metric: np.ndarray,
    threshold_m: float,
    *,
    draws: int = DRAWS,
    seed: int = 0,
) -> float:
    """Return ``P(sqrt(e^T M e) > threshold_m)`` for ``e ~ N(mean, covariance)`` [rad].

    Monte Carlo over fixed draws (see the module docstring); a singular
    covariance (unmonitored offsets) is fine.
    """
    if not (math.isfinite(threshold_m) and threshold_m > 0):
        raise InputError(SOURCE, f"the threshold must be a positive length, got {threshold_m!r}")
    return _probability(mean, covariance, metric, threshold_m, _draws(draws, seed))


def _probability(mean, covariance, metric, threshold_m, z) -> float:
    """Return the exceedance probability over the draws ``z`` (n, 6)."""
    w, v = np.linalg.eigh(0.5 * (covariance + covariance.T))
    e = mean + (z * np.sqrt(np.clip(w, 0.0, None))) @ v.T
    q = np.einsum("ni,ij,nj->n", e, metric, e)
    return float(np.mean(q > threshold_m**2))


@dataclass(frozen=True, kw_only=True)
class Crossing:
    """When the exceedance probability passes ``risk`` (``time`` None: not by the horizon)."""

    time: datetime | None
    probability_now: float
    probability_at_horizon: float


def predicted_crossing(
    filt: DriftFilter,
    metric: np.ndarray,
    threshold_m: float,
    risk: float,
    horizon: timedelta,
    *,
    draws: int = DRAWS,
    seed: int = 0,
) -> Crossing:
    """Return the first time the probability of exceeding ``threshold_m`` passes ``risk``.

    The filter's offset error is propagated (no update) to each time of a grid
    over ``[now, now + horizon]``; the first grid interval where the
    probability passes ``risk`` is bisected to a second.
    """
    if not 0 < risk < 1:
        raise InputError(SOURCE, f"risk must be in (0, 1), got {risk!r}")
    if not (math.isfinite(threshold_m) and threshold_m > 0):
        raise InputError(SOURCE, f"the threshold must be a positive length, got {threshold_m!r}")
    if horizon <= timedelta(0):
        raise InputError(SOURCE, f"the horizon must be positive, got {horizon}")
    z = _draws(draws, seed)
    now = datetime.fromtimestamp(filt.t_, UTC)

    def probability(seconds: float) -> float:
        x, p = filt.predicted(now + timedelta(seconds=seconds))
        return _probability(x[:N_OFFSETS], p[:N_OFFSETS, :N_OFFSETS], metric, threshold_m, z)

    span = horizon.total_seconds()
    first = probability(0.0)
    if first > risk:
        return Crossing(time=now, probability_now=first, probability_at_horizon=first)
    grid = np.linspace(0.0, span, GRID + 1)
    values = [first]
    for seconds in grid[1:]:
        values.append(probability(float(seconds)))
        if values[-1] > risk:
            break
    if values[-1] <= risk:
        return Crossing(time=None, probability_now=first, probability_at_horizon=values[-1])
    low, high = float(grid[len(values) - 2]), float(grid[len(values) - 1])
    for _ in range(BISECTIONS):
        if high - low < 1.0:
            break
        middle = 0.5 * (low + high)
        low, high = (low, middle) if probability(middle) > risk else (middle, high)
    return Crossing(
        time=now + timedelta(seconds=high),
        probability_now=first,
        probability_at_horizon=probability(span),
    )


def current_error(filt: DriftFilter, metric: np.ndarray) -> TcpError:
    """Return the filter's current RMS TCP error estimate over the working volume."""
    mean, cov = filt.offset_error()
    return tcp_error(mean, cov, metric)


def observe_position_error(
    filt: DriftFilter, t: datetime, error_m: float, std_m: float, metric: np.ndarray
) -> UpdateResult:
    """Return the outcome of the cell controller's observed TCP error (its vision, a fixture).

    The observation is a scalar measurement of ``sqrt(e^T M e)``, linearised at
    the predicted state: predicted value ``sqrt(E[Q])`` (it counts the
    uncertainty, so it is not 0 at a zero mean), gradient ``M mu / sqrt(E[Q])``,
    variance ``std_m^2``. At a zero mean the gradient vanishes: a magnitude
    says nothing about the direction, so it only tests consistency; a failed
    test widens the offsets and requests a calibration (:meth:`DriftFilter.observe`).
    """
    for name, value in (("error_m", error_m), ("std_m", std_m)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(SOURCE, f"{name} must be a non-negative length, got {value!r}")
    if std_m == 0:
        raise InputError(SOURCE, "std_m must be positive: no observation is exact")
    x, p = filt.predicted(t)
    mean, cov = x[:N_OFFSETS], p[:N_OFFSETS, :N_OFFSETS]
    predicted = tcp_error(mean, cov, metric)
    rms = predicted.rms_m
    gradient = metric @ mean / rms if rms > 0 else np.zeros(N_OFFSETS)
    # The linear term's variance is in the filter's h P h^T; the rest of the
    # spread of sqrt(Q) (the chi-square part) is added to the observation's.
    spread = max(predicted.std_m**2 - float(gradient @ cov @ gradient), 0.0)
    return filt.observe(t, error_m, gradient, rms, std_m**2 + spread)


def exceedance_at(
    filt: DriftFilter, t: datetime, metric: np.ndarray, threshold_m: float, *, seed: int = 0
) -> float:
    """Return the probability that the RMS TCP error exceeds ``threshold_m`` at time ``t``."""
    x, p = filt.predicted(t)
    return exceedance_probability(
        x[:N_OFFSETS], p[:N_OFFSETS, :N_OFFSETS], metric, threshold_m, seed=seed
    )


def summary(
    filt: DriftFilter, metric: np.ndarray, threshold_m: float, risk: float, horizon: timedelta
) -> dict[str, object]:
    """Return the robot's accuracy as a JSON-ready dict (SI; None where not monitored).

    Keys: ``t`` (ISO UTC), ``version_id``, ``tcp_error_m``, ``tcp_error_std_m``,
    ``offsets`` (per joint: ``monitored``, ``error_rad``, ``std_rad``),
    ``walk_std_rad_per_sqrt_s`` (learned), ``threshold_m``, ``risk``,
    ``probability_now``, ``crossing`` (ISO UTC or None within ``horizon``).
    """
    mean, cov = filt.offset_error()
    error = tcp_error(mean, cov, metric)
    crossing = predicted_crossing(filt, metric, threshold_m, risk, horizon)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return {
        "t": filt.time.isoformat(),
        "version_id": filt.version_id,
        "tcp_error_m": error.rms_m,
        "tcp_error_std_m": error.std_m,
        "offsets": [
            {
                "monitored": bool(on),
                "error_rad": float(m) if on else None,
                "std_rad": float(s) if on else None,
            }
            for on, m, s in zip(filt.monitored, mean, std, strict=True)
        ],
        "walk_std_rad_per_sqrt_s": filt.walk_std_,
        "threshold_m": threshold_m,
        "risk": risk,
        "probability_now": crossing.probability_now,
        "crossing": None if crossing.time is None else crossing.time.isoformat(),
    }
