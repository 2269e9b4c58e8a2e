"""Learning a robot's random-walk intensity from its own innovations (maximum likelihood).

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

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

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
