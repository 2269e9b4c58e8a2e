"""A calibrated kinematic model: joint offsets, placement errors, compliance, their covariance.

What an identification produces, a version stores and an export writes. The
model applies on top of a nominal :class:`~calibration.models.robots.RobotModel`:

- ``offsets`` turn the joints: ``q_model = q_read + offsets`` [rad];
- ``frame_errors`` move the seven fixed placements (the base to joint 1, joint
  i to joint i+1, joint 6 to the flange), each post-multiplied by the SE(3)
  exponential of its row ``[dx, dy, dz, rx, ry, rz]`` (m, rad), as
  :func:`calibration.models.frames.with_frame_errors` does;
- ``compliance`` [rad/(N m)] turns each joint by compliance times the torque it
  carries (the elastic level only).

The parameter vector the covariance and the prior are written over is
``p = [offsets (6), frame_errors row-major (42), compliance (6)]`` (54 numbers,
:data:`N_PARAMETERS`); at level ``offsets`` the covariance is the 6x6 of the
offsets alone, as an offsets-only solve gives it, and there is no prior.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np

from calibration.models.frames import N_PLACEMENTS, TWIST, with_frame_errors
from calibration.models.robots import N_JOINTS, RobotModel

Level = Literal["offsets", "lengths", "geometric", "elastic"]
# From the smallest model to the largest; the store's CHECK lists the same names.
LEVELS: tuple[Level, ...] = ("offsets", "lengths", "geometric", "elastic")
N_FRAME_PARAMETERS = N_PLACEMENTS * TWIST  # 42
N_PARAMETERS = N_JOINTS + N_FRAME_PARAMETERS + N_JOINTS  # 54: offsets, frames, compliance
JSON_KEYS = ("level", "offsets", "frame_errors", "compliance", "covariance", "prior_std")


@dataclass(frozen=True, eq=False)
class KinematicModel:
    """A robot's identified kinematics at one model level (SI units, arrays read-only).

    Attributes
    ----------
    level : str
        ``"offsets"``, ``"lengths"``, ``"geometric"`` or ``"elastic"`` (:data:`LEVELS`).
    offsets : ndarray, shape (6,)
        Joint offsets [rad], ``q_model = q_read + offsets``.
    frame_errors : ndarray, shape (7, 6)
        Placement errors ``[dx, dy, dz, rx, ry, rz]`` [m, rad], rows base, joints
        2..6, flange; all zero at level ``offsets``.
    compliance : ndarray, shape (6,)
        Joint compliance [rad/(N m)], non-negative; all zero unless level ``elastic``.
    covariance : ndarray or None
        Shape (54, 54) over ``p`` (see the module docstring) [rad^2, m^2, ...],
        or (6, 6) over the offsets at level ``offsets`` [rad^2]; NaN where a
        parameter is unknown; None when there is none (a nominal model).
    prior_std : ndarray, shape (54,), or None
        The MAP prior's standard deviation per parameter of ``p`` (finite,
        non-negative); None at level ``offsets``.
    """

    level: Level
    offsets: np.ndarray
    frame_errors: np.ndarray
    compliance: np.ndarray
    covariance: np.ndarray | None
    prior_std: np.ndarray | None

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {', '.join(LEVELS)}, got {self.level!r}")
        offsets = _array(self.offsets, (N_JOINTS,), "offsets", "6 finite numbers [rad]")
        frames = _array(
            self.frame_errors,
            (N_PLACEMENTS, TWIST),
            "frame_errors",
            f"{N_PLACEMENTS} rows of {TWIST} finite numbers [dx, dy, dz, rx, ry, rz] (m, rad)",
        )
        compliance = _array(
            self.compliance, (N_JOINTS,), "compliance", "6 finite numbers [rad/(N m)]"
        )
        if np.any(compliance < 0):
            raise ValueError(f"compliance must not be negative [rad/(N m)], got {compliance!r}")
        if self.level == "offsets" and np.any(frames):
            raise ValueError("frame_errors must be zero at level 'offsets' (use a larger level)")
        if self.level != "elastic" and np.any(compliance):
            raise ValueError(f"compliance must be zero unless level 'elastic' (level {self.level})")
        size = N_JOINTS if self.level == "offsets" else N_PARAMETERS
        covariance = None
        if self.covariance is not None:
            covariance = np.array(self.covariance, dtype=float)
            if covariance.shape != (size, size) or np.any(np.isinf(covariance)):
                raise ValueError(
                    f"covariance at level {self.level!r} must be {size}x{size} "
                    f"(finite, NaN where unknown), got shape {covariance.shape}"
                )
        prior = None
        if self.level == "offsets":
            if self.prior_std is not None:
                raise ValueError("prior_std must be None at level 'offsets' (no prior held)")
        else:
            if self.prior_std is None:
                raise ValueError(
                    f"prior_std is needed at level {self.level!r}: {N_PARAMETERS} prior "
                    "standard deviations, one per parameter"
                )
            prior = _array(
                self.prior_std,
                (N_PARAMETERS,),
                "prior_std",
                f"{N_PARAMETERS} finite non-negative numbers",
            )
            if np.any(prior < 0):
                raise ValueError(f"prior_std must not be negative, got {prior!r}")
        for name, value in (
            ("offsets", offsets),
            ("frame_errors", frames),
            ("compliance", compliance),
            ("covariance", covariance),
            ("prior_std", prior),
        ):
            if value is not None:
                value.flags.writeable = False
            object.__setattr__(self, name, value)

    @classmethod
    def offsets_only(
        cls, offsets: np.ndarray | list[float], covariance: np.ndarray | None = None
    ) -> KinematicModel:
        """Return the level-``offsets`` model of ``offsets`` (6,) [rad] and their 6x6 covariance."""
        return cls(
            level="offsets",
            offsets=np.asarray(offsets, dtype=float),
            frame_errors=np.zeros((N_PLACEMENTS, TWIST)),
            compliance=np.zeros(N_JOINTS),
            covariance=covariance,
            prior_std=None,
        )

    @property
    def parameters(self) -> np.ndarray:
        """The parameter vector ``p``, shape (54,): offsets, frame errors row-major, compliance."""
        return np.concatenate([self.offsets, self.frame_errors.ravel(), self.compliance])

    @property
    def offsets_covariance(self) -> np.ndarray | None:
        """The offsets' covariance, shape (6, 6) [rad^2] (NaN where unknown), or None."""
        if self.covariance is None:
            return None
        return self.covariance[:N_JOINTS, :N_JOINTS]

    def robot_model(self, nominal: RobotModel) -> RobotModel:
        """Return ``nominal`` with the frame errors applied (evaluate it at q_read + offsets)."""
        return with_frame_errors(nominal, self.frame_errors)

    def to_json(self) -> dict[str, Any]:
        """Return the model as plain JSON: lists of floats, null where the covariance is NaN."""
        return {
            "level": self.level,
            "offsets": [float(v) for v in self.offsets],
            "frame_errors": [[float(v) for v in row] for row in self.frame_errors],
            "compliance": [float(v) for v in self.compliance],
            "covariance": None
            if self.covariance is None
            else [[None if np.isnan(v) else float(v) for v in row] for row in self.covariance],
            "prior_std": None if self.prior_std is None else [float(v) for v in self.prior_std],
        }

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> KinematicModel:
        """Return the model of a :meth:`to_json` document (ValueError naming what is wrong)."""
        if not isinstance(doc, Mapping):
            raise ValueError(f"a kinematic model must be a JSON object, got {type(doc).__name__}")
        missing = [k for k in JSON_KEYS if k not in doc]
        unknown = sorted(str(k) for k in doc if k not in JSON_KEYS)
        if missing or unknown:
            problems = [f"missing {', '.join(missing)}"] if missing else []
            problems += [f"unknown {', '.join(unknown)}"] if unknown else []
            raise ValueError(
                f"a kinematic model has the keys {', '.join(JSON_KEYS)}: {'; '.join(problems)}"
            )
        level = doc["level"]
        if level not in LEVELS:
            raise ValueError(f"level must be one of {', '.join(LEVELS)}, got {level!r}")
        return cls(
            level=cast(Level, level),
            offsets=_numbers(doc["offsets"], "offsets"),
            frame_errors=_numbers(doc["frame_errors"], "frame_errors"),
            compliance=_numbers(doc["compliance"], "compliance"),
            covariance=None
            if doc["covariance"] is None
            else _numbers(doc["covariance"], "covariance", unknown=True),
            prior_std=None if doc["prior_std"] is None else _numbers(doc["prior_std"], "prior_std"),
        )


def _array(value: Any, shape: tuple[int, ...], name: str, expected: str) -> np.ndarray:
    """Return ``value`` as a private float array of ``shape``, all finite, or raise ValueError."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {expected}, got {value!r}") from exc
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {expected}, got shape {array.shape}: {value!r}")
    return array


def _numbers(value: Any, name: str, *, unknown: bool = False) -> np.ndarray:
    """Return the JSON numbers (nested lists) ``value`` as floats; null is NaN if ``unknown``."""

    def convert(item: Any) -> Any:
        if isinstance(item, list):
            return [convert(v) for v in item]
        if item is None and unknown:
            return np.nan
        if isinstance(item, bool) or not isinstance(item, int | float):
            raise ValueError(f"{name} must hold numbers, got {item!r}")
        return float(item)

    if not isinstance(value, list):
        raise ValueError(f"{name} must be a list of numbers, got {value!r}")
    try:
        return np.array(convert(value), dtype=float)
    except ValueError as exc:  # ragged rows
        raise ValueError(f"{name}: {exc}") from exc
