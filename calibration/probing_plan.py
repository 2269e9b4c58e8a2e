"""Planning the touches: stand-off configurations, transit order, surface prediction.

Pure functions of the nominal model used by :mod:`calibration.probing`.
"""

from __future__ import annotations

import numpy as np

from calibration.errors import IKFailed
from calibration.kinematics import check_joints, tcp_along_normals, tcp_pose_jacobian
from calibration.sampler import solve_ik
from calibration.setup import CellSetup


def standoff_joints(
    setup: CellSetup, q_contact: np.ndarray, approach: np.ndarray, distance: float
) -> np.ndarray:
    """Return model angles (n, 6) with the TCP ``distance`` [m] back along ``-approach``.

    The orientation is the contact pose's; the solution is the branch next to
    ``q_contact`` (n, 6) [rad], unwrapped onto it. ``approach``: (n, 3), unit.

    Raises
    ------
    IKFailed
        When a stand-off cannot be reached from its contact pose.
    """
    q_contact = check_joints(q_contact, "q_contact")
    tcp, rot, _ = tcp_pose_jacobian(setup.robot, q_contact, setup.probe.tcp_in_flange)
    target = tcp - distance * np.asarray(approach, dtype=float)
    q, converged = solve_ik(setup, target, rot, q_contact, iterations=30)
    q = q_contact + (q - q_contact + np.pi) % (2 * np.pi) - np.pi
    if not np.all(converged):
        bad = np.flatnonzero(~converged)
        raise IKFailed(f"no stand-off {distance * 1e3:.0f} mm above poses {bad.tolist()}")
    return q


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

    def _row(self, q_model: np.ndarray, plate: int) -> np.ndarray:
        normal = self.setup.plates[plate].normal[None]
        tcp = self.setup.probe.tcp_in_flange
        _, rows = tcp_along_normals(self.setup.robot, q_model[None], tcp, normal)
        onehot = np.zeros(len(self.setup.plates))
        onehot[plate] = 1.0
        return np.concatenate([rows[0], onehot])

    def add(self, q_model: np.ndarray, plate: int, height: float) -> None:
        """Take in a contact at model angles ``q_model`` (6,) with its height [m]."""
        row = self._row(q_model, plate)
        self.information += np.outer(row, row) / self.noise2
        self.weighted += row * height / self.noise2

    def predict(self, q_model: np.ndarray, plate: int) -> tuple[float, float]:
        """Return the predicted contact height [m] at ``q_model`` and its std [m]."""
        row = self._row(q_model, plate)
        covariance = np.linalg.inv(self.information)
        mean = float(row @ covariance @ self.weighted)
        return mean, float(np.sqrt(row @ covariance @ row + self.noise2))


def joint_tour(q_start: np.ndarray, q_targets: np.ndarray) -> np.ndarray:
    """Return an order of the targets (n, 6) that keeps joint moves short (greedy)."""
    left = list(range(len(q_targets)))
    order, here = [], q_start
    while left:
        spans = np.max(np.abs(q_targets[left] - here), axis=1)
        pick = left.pop(int(np.argmin(spans)))
        order.append(pick)
        here = q_targets[pick]
    return np.array(order, dtype=int)
