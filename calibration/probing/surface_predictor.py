"""Where the next plate surface is, predicted from the contacts made so far.

The probing procedure (:mod:`calibration.probing.procedure`) approaches fast to a little
above the predicted surface and slowly only through the predicted spread, so
that a run stays short once a few contacts are in.
"""

from __future__ import annotations

import numpy as np

from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_along_normals


class SurfacePredictor:
    """Predicts where the next surface is from the contacts made so far.

    To first order a contact's height error is ``a . x``: ``a`` the plate
    normal times the TCP Jacobian (the offset error's effect) plus the
    plate's own shift. A Gaussian prior on ``x`` (offsets within a few mrad,
    plates within a few mm) gives a predictive spread from the first contact
    on; each contact narrows it (Bayesian linear regression).

    Parameters
    ----------
    offset_std : float
        Prior spread of the offset error [rad].
    plate_std : float
        Prior spread of each plate's position along its normal [m].
    noise_std : float
        Spread of a contact height about the linear model [m].
    """

    def __init__(
        self, setup: CellSetup, offset_std: float, plate_std: float, noise_std: float
    ) -> None:
        self.setup = setup
        n_plates = len(setup.plates)
        prior = [offset_std**2] * 6 + [plate_std**2] * n_plates
        self.noise2 = noise_std**2
        self.information = np.diag(1.0 / np.array(prior))
        self.weighted = np.zeros(6 + n_plates)

    def row(self, q_model: np.ndarray, plate: int) -> np.ndarray:
        """Return the linear model's row (6 + n_plates,) of a contact at ``q_model`` (6,)."""
        normal = self.setup.plates[plate].normal[None]
        tcp = self.setup.probe.tcp_in_flange
        _, rows = tcp_along_normals(self.setup.robot, q_model[None], tcp, normal)
        onehot = np.zeros(len(self.setup.plates))
        onehot[plate] = 1.0
        return np.concatenate([rows[0], onehot])

    def add(self, q_model: np.ndarray, plate: int, height: float) -> None:
        """Take in a contact at model angles ``q_model`` (6,) with its height [m]."""
        row = self.row(q_model, plate)
        self.information += np.outer(row, row) / self.noise2
        self.weighted += row * height / self.noise2

    def predict(self, q_model: np.ndarray, plate: int) -> tuple[float, float]:
        """Return the predicted contact height [m] at ``q_model`` and its std [m]."""
        row = self.row(q_model, plate)
        covariance = np.linalg.inv(self.information)
        mean = float(row @ covariance @ self.weighted)
        return mean, float(np.sqrt(row @ covariance @ row + self.noise2))

    def slow_from(
        self, q_model: np.ndarray, plate: int, *, sigmas: float, cap: float, margin: float
    ) -> tuple[float, float]:
        """Return the height [m] from which to approach slowly, and the predicted std [m].

        The predicted contact height plus ``sigmas`` stds (at most ``cap``,
        the distance the surface may be off its expected place) plus
        ``margin``: above it the probe cannot meet the surface unless the
        prediction is off by more than ``sigmas`` stds.
        """
        centre, spread = self.predict(q_model, plate)
        return centre + min(sigmas * spread, cap) + margin, spread
