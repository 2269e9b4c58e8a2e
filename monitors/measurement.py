"""Contacts as drift-filter measurements: residuals, offset rows, variances.

A contact's residual ``y = n . tcp(q_read + active) - h`` [m] under the
active version is ``-row . e + noise`` to first order, ``e`` the offset
error of :mod:`monitors.drift` (``row`` the contact's offset row of
:meth:`calibration.identify.problem.Problem.evaluate`, the noise variance
:meth:`calibration.identify.noise.NoiseModel.variances`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import N_OFFSETS, Planes, Problem
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup

__all__ = ["Measurement", "check_measurement", "checked"]

SOURCE = "drift filter"


@dataclass(frozen=True, eq=False)
class Measurement:
    """Contacts as filter measurements.

    ``residuals`` (m,) [m], ``rows`` (m, 6) [m/rad], ``variances`` (m,) [m^2].
    """

    residuals: np.ndarray
    rows: np.ndarray
    variances: np.ndarray


def check_measurement(
    setup: CellSetup,
    samples: ContactSamples,
    offsets: np.ndarray,
    noise: NoiseModel,
    planes: Planes | None = None,
) -> Measurement:
    """Return contacts' residuals under the active offsets, their offset rows and variances.

    Parameters
    ----------
    offsets : ndarray, shape (6,)
        The active version's offsets [rad].
    planes : Planes, optional
        The active version's planes; the setup's by default.
    """
    offsets = np.asarray(offsets, dtype=float)
    if offsets.shape != (N_OFFSETS,) or not np.all(np.isfinite(offsets)):
        raise InputError(SOURCE, f"offsets must be 6 finite values, got shape {offsets.shape}")
    if len(samples) == 0:
        raise InputError(SOURCE, "a check needs at least one contact, got none")
    problem = Problem.build(setup, samples)
    residuals, jac, _ = problem.evaluate(offsets, planes or Planes.from_setup(setup))
    rows = jac[:, :N_OFFSETS]
    return Measurement(residuals, rows, noise.variances(rows))


def checked(m: Measurement) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the measurement's arrays after checking their shapes and values."""
    y = np.asarray(m.residuals, dtype=float)
    rows = np.asarray(m.rows, dtype=float)
    var = np.asarray(m.variances, dtype=float)
    n = len(y)
    if n == 0 or y.shape != (n,) or rows.shape != (n, N_OFFSETS) or var.shape != (n,):
        raise InputError(
            SOURCE,
            f"a measurement needs residuals (m,), rows (m, 6), variances (m,) with m >= 1, "
            f"got {y.shape}, {rows.shape}, {var.shape}",
        )
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(rows)) and np.all(var > 0)):
        raise InputError(SOURCE, "residuals and rows must be finite and variances positive")
    return y, rows, var
