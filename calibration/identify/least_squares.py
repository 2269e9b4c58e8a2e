"""One step of least squares on the linearised problem ``res + jac dx``: weighted and robust.

The solver's phases (calibration.identify.solver) are built from these: the robust
phase runs IRLS (:func:`irls_step`) and splits the rows into inliers and
outliers (:func:`classify`); the Gauss-Newton loop takes weighted, optionally
damped steps (:func:`weighted_step`). Residuals are normalised by their noise
std (``sqrt(variance)``) before a robust loss sees them.
"""

from __future__ import annotations

import numpy as np

MAD_TO_STD = 1.4826  # the MAD of a normal sample is 0.6745 of its std
MIN_SCALE = 1e-7  # [in units of the row's std] keeps exact data from a zero scale
CAUCHY_C = 2.3849  # Cauchy tuning constant: 95% efficiency at normal noise
HUBER_C = 1.345  # Huber tuning constant: 95% efficiency at normal noise
IRLS_ITERATIONS = 50  # the linearised IRLS settles in a handful; this only bounds it
IRLS_TOLERANCE = 1e-3  # IRLS stops when its step changes by less than this of each std


def robust_weights(z: np.ndarray, loss: str) -> np.ndarray:
    """Return IRLS weights for normalised residuals ``z`` (residual / scale)."""
    if loss == "cauchy":
        return 1.0 / (1.0 + (z / CAUCHY_C) ** 2)
    if loss == "huber":
        a = np.abs(z)
        return np.where(a <= HUBER_C, 1.0, HUBER_C / np.maximum(a, 1e-300))
    return np.ones_like(z)


def robust_scale(z: np.ndarray, known: bool) -> float:
    """Return the scale of the normalised residuals ``z``: the MAD estimate.

    With a known noise model the scale is at least 1: a model that claims less
    noise than the contacts show must not turn good contacts into outliers.
    """
    a = np.abs(z)
    half = len(a) // 2
    mad = MAD_TO_STD * float(np.partition(a, half)[half])  # np.median is slow for this
    return max(mad, 1.0) if known else max(mad, MIN_SCALE)


def irls_step(jac, res, variance, known: bool, loss: str):
    """Return the robust (IRLS) step of the linearised problem ``res + jac dx``.

    Stops when the step changes by less than ``IRLS_TOLERANCE`` of the
    least-squares standard deviation of each parameter.
    """
    sd = np.sqrt(variance)
    delta, std = weighted_step(jac, res, 1.0 / variance, 0.0)
    tolerance = np.maximum(IRLS_TOLERANCE * std, 1e-12)
    for _ in range(IRLS_ITERATIONS):
        z = (res + jac @ delta) / sd
        weights = robust_weights(z / robust_scale(z, known), loss) / variance
        jw = jac * weights[:, None]
        new = np.linalg.solve(jac.T @ jw, -(jw.T @ res))
        if np.all(np.abs(new - delta) < tolerance):
            return new
        delta = new
    return delta


def classify(res: np.ndarray, variance: np.ndarray, known: bool, threshold: float) -> np.ndarray:
    """Return a bool per residual: inside ``threshold`` robust standard deviations."""
    z = res / np.sqrt(variance)
    return np.abs(z) <= threshold * robust_scale(z, known)


def weighted_step(jac: np.ndarray, res: np.ndarray, w: np.ndarray, damping: float):
    """Return the damped Gauss-Newton step minimising sum w (res + jac dx)^2.

    Also returns each parameter's standard deviation at this point (from the
    undamped normal matrix and the weighted residual variance), against which
    the convergence test measures the step.
    """
    jw = jac * w[:, None]
    normal = jac.T @ jw
    rhs = -(jw.T @ res)
    inverse = np.linalg.inv(normal)
    dof = max(int(np.count_nonzero(w)) - jac.shape[1], 1)
    std = np.sqrt(np.maximum(np.diag(inverse), 0.0) * float(res @ (w * res)) / dof)
    if damping:
        return np.linalg.solve(normal + damping * np.diag(np.diag(normal)), rhs), std
    return inverse @ rhs, std
