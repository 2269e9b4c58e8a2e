"""Synthetic checks from the linear measurement model on the emulator's true drift.

The contacts' residuals are ``-row . e + noise`` with ``e`` the emulator's
true offsets (sim.drift.offsets_at) minus the active ones, at rows of real
planned contact poses on a real cell: exactly the model the filter assumes,
so these tests measure the filter and the learning, not the linearisation.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np

from calibration.design.sampler import sample_contact_poses
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import Problem
from calibration.io.setup import CellSetup
from monitors.measurement import Measurement
from sim.drift import DriftConfig, offsets_at

T0 = datetime(2026, 12, 15, 6, 0, tzinfo=UTC)
NOISE = NoiseModel(q_std=1.2e-5, p_std=5e-6)  # the emulated contacts' (service/commands/cell.py)


def at(seconds: float) -> datetime:
    """Return the aware time ``seconds`` after T0."""
    return T0 + timedelta(seconds=float(seconds))


class SyntheticChecks:
    """Checks of ``contacts`` poses drawn from a pool of planned poses on ``setup``."""

    def __init__(self, setup: CellSetup, drift: DriftConfig, rng: np.random.Generator):
        pool = sample_contact_poses(setup, 200, rng)
        _, jac, _ = Problem.at_poses(setup, pool.plate_index, pool.q).nominal()
        self.rows = jac[:, :6]
        self.drift = drift
        self.rng = rng

    def check(self, seconds: float, active: np.ndarray, contacts: int = 5) -> Measurement:
        """Return a check's measurement at ``seconds`` under the ``active`` offsets."""
        pick = self.rng.choice(len(self.rows), contacts, replace=False)
        rows = self.rows[pick]
        error = offsets_at(self.drift, seconds) - active
        variances = NOISE.variances(rows)
        residuals = -rows @ error + self.rng.normal(0.0, np.sqrt(variances))
        return Measurement(residuals, rows, variances)
