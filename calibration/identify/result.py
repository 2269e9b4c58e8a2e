"""What a solve returns: the offsets, their uncertainty, every diagnostic and the verdict."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from calibration.identify.observability import Observability
from calibration.identify.selection import LevelScore
from calibration.identify.verdict import Verdict
from calibration.models.frames import with_frame_errors
from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel, Level
from calibration.models.robots import RobotModel


@dataclass(frozen=True, eq=False, kw_only=True)
class PlaneEstimate:
    """A plate's calibration plane after the solve."""

    name: str
    normal: np.ndarray  # (3,) unit, base frame
    height: float  # [m] of normal . p = height (surface + probe radius)
    estimated: bool
    contacts: int
    residual_rms_m: float
    std: np.ndarray | None  # (3,) tilt u, tilt v [rad], height [m]; None when known

    def to_json(self) -> dict[str, object]:
        """Return the plane as a JSON-ready dict."""
        out: dict[str, object] = {
            "estimated": self.estimated,
            "normal": self.normal.tolist(),
            "height_m": self.height,
            "contacts": self.contacts,
            "residual_rms_m": self.residual_rms_m,
        }
        if self.std is not None:
            out["std"] = {
                "tilt_u_rad": self.std[0],
                "tilt_v_rad": self.std[1],
                "height_m": self.std[2],
            }
        return out


@dataclass(frozen=True, eq=False, kw_only=True)
class ModelEstimate:
    """The kinematic model a solve chose and identified, beyond the offsets.

    ``frame_errors`` (7, 6) [m, rad] are the placement errors
    (``calibration.models.frames``), zero at level ``offsets``; ``covariance``
    (48, 48) is that of ``[offsets, frame_errors row-major]``, the prior's
    share included; ``prior_std`` (48,) the prior it was solved with (the
    offsets' entry is used only where the contacts cannot see an offset).
    ``tcp_error_predicted_m`` is the predicted TCP error RMS over the working
    volume from that covariance, ``..._max_m`` its worst configuration.
    """

    level: str
    frame_errors: np.ndarray
    covariance: np.ndarray
    prior_std: np.ndarray
    identified: tuple[str, ...]  # parameters the contacts know better than the prior
    held_by_prior: tuple[str, ...]
    tcp_error_predicted_m: float
    tcp_error_predicted_max_m: float
    scores: tuple[LevelScore, ...] = ()  # the cross-validation that chose the level
    chosen_by: str = "auto"  # "auto" (held-out contacts) or "requested"

    def to_json(self) -> dict[str, object]:
        """Return the model as a JSON-ready dict (covariance as nested lists)."""
        return {
            "level": self.level,
            "chosen_by": self.chosen_by,
            "frame_errors": self.frame_errors.tolist(),
            "covariance": self.covariance.tolist(),
            "prior_std": self.prior_std.tolist(),
            "identified": list(self.identified),
            "held_by_prior": list(self.held_by_prior),
            "tcp_error_predicted_mm": self.tcp_error_predicted_m * 1e3,
            "tcp_error_predicted_max_mm": self.tcp_error_predicted_max_m * 1e3,
            "scores": [score.to_json() for score in self.scores],
        }


@dataclass(frozen=True, eq=False, kw_only=True)
class CalibrationResult:
    """The identified offsets with every diagnostic of the solve."""

    offsets: np.ndarray  # (6,) [rad], q_model = q_read + offsets
    std: np.ndarray  # (6,) [rad], NaN where not identifiable
    covariance: np.ndarray  # (6, 6) [rad^2], zero rows/cols where not identifiable
    identifiable: np.ndarray  # (6,) bool
    reasons: tuple[str, ...]  # one sentence per unidentifiable offset
    observability: Observability
    residuals: np.ndarray  # (n,) [m] signed distance from the plane, every row
    inliers: np.ndarray  # (n,) bool
    residual_rms_m: float  # over the inliers
    # sqrt of the weighted residual variance: 1 when the noise model fits; the
    # residual std [m] without a model. The covariance uses it floored (identify.solver).
    sigma_scale: float
    iterations: int
    converged: bool
    distinct_poses: int  # among all rows (readings equal within the encoder resolution)
    planes: tuple[PlaneEstimate, ...]
    verdict: Verdict
    model: ModelEstimate | None = None  # the level and everything beyond the offsets

    def robot(self, nominal: RobotModel) -> RobotModel:
        """Return the identified arm: ``nominal`` with the placement errors (offsets apart)."""
        if self.model is None or not np.any(self.model.frame_errors):
            return nominal
        return with_frame_errors(nominal, self.model.frame_errors)

    def kinematic_model(self) -> KinematicModel:
        """Return the identified model as a version stores it and an export writes it.

        At level ``offsets`` (or without a model estimate) the offsets and their
        6x6 covariance, NaN where an offset is not identifiable; above it the
        48 parameters' covariance and prior, the compliance's entries zero.
        """
        if self.model is None or self.model.level == "offsets":
            covariance = np.where(
                np.outer(self.identifiable, self.identifiable), self.covariance, np.nan
            )
            return KinematicModel.offsets_only(self.offsets, covariance)
        size = N_PARAMETERS
        covariance = np.zeros((size, size))
        covariance[: self.model.covariance.shape[0], : self.model.covariance.shape[1]] = (
            self.model.covariance
        )
        prior = np.zeros(size)
        prior[: len(self.model.prior_std)] = self.model.prior_std
        return KinematicModel(
            level=cast(Level, self.model.level),
            offsets=self.offsets,
            frame_errors=self.model.frame_errors,
            compliance=np.zeros(len(self.offsets)),
            covariance=covariance,
            prior_std=prior,
        )

    @property
    def outliers(self) -> np.ndarray:
        """Row indices treated as outliers."""
        return np.flatnonzero(~self.inliers)

    def to_json(self) -> dict[str, object]:
        """Return the ARCHITECTURE.md solve object."""
        return {
            "offsets": self.offsets.tolist(),
            "std": [
                None if not ok else float(s)
                for ok, s in zip(self.identifiable, self.std, strict=True)
            ],
            "identifiable": self.identifiable.tolist(),
            "min_singular_value": self.observability.o3,
            "condition_number": self.observability.condition_number,
            "residual_rms_m": self.residual_rms_m,
            "iterations": self.iterations,
            "inliers": int(self.inliers.sum()),
            "outliers": self.outliers.tolist(),
            "distinct_poses": self.distinct_poses,
            "planes": {p.name: p.to_json() for p in self.planes},
            "reasons": list(self.reasons),
            "converged": self.converged,
            "verdict": self.verdict.to_json(),
            **(
                {}
                if self.model is None
                else {
                    "level": self.model.level,
                    "tcp_error_predicted_mm": self.model.tcp_error_predicted_m * 1e3,
                    "model": self.model.to_json(),
                }
            ),
        }
