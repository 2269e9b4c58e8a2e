"""The drift filter's process noise: its discretisation, and its intensity learned by ML.

:func:`transition` gives the state transition and process noise over an
elapsed time (see monitors.drift for the model).

The random-walk intensity is learned from the robot's own innovations.

The innovation of a check (its contacts' residuals minus the filter's
prediction) has the covariance ``S(s) = A + s B``: ``A`` everything the filter
predicted except the random walk of the step just taken, ``B`` that walk at the
default intensity, ``s`` the factor to learn (``q_e = s * default``). The
log-likelihood of the window of checks is maximised over ``s`` within
``[1/100, 100]``.

Every check is kept compactly and exactly: with ``A = L L^T`` and the
eigen-decomposition ``L^-1 B L^-T = U diag(lam) U^T``, the whitened innovation
``w = U^T L^-1 nu`` gives

    log det S(s) = log det A + sum log(1 + s lam_i)
    nu^T S(s)^-1 nu = sum w_i^2 / (1 + s lam_i)

so a check is the pairs ``(lam_i, w_i^2)`` with ``lam_i > 0`` (at most one per
monitored joint); the rest do not depend on ``s``. The approximation is the
usual one of recursive ML: ``A`` holds the prior covariance the filter had at
the time, computed with the intensity learned so far; the estimate feeds back
into later checks' ``A`` and settles (tests/monitors/test_noise_learning.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from calibration.identify.problem import N_OFFSETS

N_STATE = 2 * N_OFFSETS  # offset errors, then their rates
SCALE_BOUNDS = (0.01, 100.0)  # the learned intensity stays within default/100 .. default*100
_EIGEN_FLOOR = 1e-12  # relative: eigenvalues below carry no information on s


@dataclass(frozen=True)
class CheckTerms:
    """One check's share of the likelihood: ``lam`` and ``w2``, shape (k,) each."""

    lam: np.ndarray
    w2: np.ndarray

    def to_json(self) -> list[list[float]]:
        """Return ``[lam, w2]`` as lists of floats."""
        return [self.lam.tolist(), self.w2.tolist()]

    @classmethod
    def from_json(cls, value: list[list[float]]) -> CheckTerms:
        """Return the terms of :meth:`to_json`'s output."""
        return cls(np.asarray(value[0], dtype=float), np.asarray(value[1], dtype=float))


def check_terms(rest: np.ndarray, walk: np.ndarray, innovation: np.ndarray) -> CheckTerms:
    """Return a check's likelihood terms from its innovation covariance split in two.

    Parameters
    ----------
    rest : ndarray, shape (m, m)
        Innovation covariance without the step's walk (``A``) [m^2]; positive definite.
    walk : ndarray, shape (m, m)
        The step's walk at the default intensity, in measurement space (``B``) [m^2].
    innovation : ndarray, shape (m,)
        Residuals minus their prediction [m].
    """
    chol = np.linalg.cholesky(rest)
    half = np.linalg.solve(chol, walk)
    whitened_walk = np.linalg.solve(chol, half.T)  # L^-1 B L^-T, symmetric
    lam, vectors = np.linalg.eigh(0.5 * (whitened_walk + whitened_walk.T))
    w = vectors.T @ np.linalg.solve(chol, innovation)
    keep = lam > _EIGEN_FLOOR * max(float(lam.max(initial=0.0)), 1e-300)
    return CheckTerms(lam[keep], w[keep] ** 2)


def negative_log_likelihood(scale: float, window: list[CheckTerms]) -> float:
    """Return minus the window's log-likelihood at ``scale`` (up to a constant)."""
    total = 0.0
    for terms in window:
        grown = 1.0 + scale * terms.lam
        total += float(np.sum(np.log(grown) + terms.w2 / grown))
    return 0.5 * total


def learned_scale(window: list[CheckTerms], current: float) -> float:
    """Return the maximum-likelihood intensity factor over ``window``, within SCALE_BOUNDS.

    Returns ``current`` when the window holds no information (no check, or
    only checks whose step had no walk).
    """
    if not any(len(t.lam) for t in window):
        return current
    low, high = np.log(SCALE_BOUNDS[0]), np.log(SCALE_BOUNDS[1])
    best = minimize_scalar(
        lambda log_s: negative_log_likelihood(float(np.exp(log_s)), window),
        bounds=(low, high),
        method="bounded",
        options={"xatol": 1e-3},
    )
    return float(np.exp(best.x))


def transition(
    dt: float, tau: float, rate_intensity: float, walk_intensity: float, monitored: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``F`` (12, 12), ``Q`` (12, 12) and the walk's share of ``Q`` per unit intensity.

    The exact discretisation over ``dt`` [s] of ``de = r dt + dW_e``,
    ``dr = -r / tau dt + dW_r`` per monitored joint (the integrated
    Ornstein-Uhlenbeck closed form, stable for any ``dt``); unmonitored joints
    keep ``F = I`` and no noise.

    Parameters
    ----------
    dt : float
        Elapsed time [s].
    tau : float
        Time constant of the warm-up rate [s].
    rate_intensity, walk_intensity : float
        Of the rate [rad^2/s^3] and of the offsets' walk [rad^2/s].
    monitored : ndarray, shape (6,), bool
    """
    x = dt / tau
    decay = math.exp(-x)
    one_minus = -math.expm1(-x)  # 1 - exp(-x), exact for small x
    if x < 1e-3:  # the closed form below cancels to x^3 / 3: use its series
        integrated = x**3 / 3.0 - x**4 / 4.0 + 7.0 * x**5 / 60.0
    else:
        integrated = x - 2.0 * one_minus + 0.5 * one_minus * (1.0 + decay)
    qr = rate_intensity
    f2 = np.array([[1.0, tau * one_minus], [0.0, decay]])
    q_rate = qr * np.array(
        [
            [tau**3 * integrated, 0.5 * tau**2 * one_minus**2],
            [0.5 * tau**2 * one_minus**2, 0.5 * tau * one_minus * (1.0 + decay)],
        ]
    )
    f = np.eye(N_STATE)
    q = np.zeros((N_STATE, N_STATE))
    walk = np.zeros((N_STATE, N_STATE))
    for j in np.flatnonzero(monitored):
        idx = np.ix_([j, j + N_OFFSETS], [j, j + N_OFFSETS])
        f[idx] = f2
        q[idx] = q_rate
        q[j, j] += walk_intensity * dt
        walk[j, j] = dt
    return f, q, walk
