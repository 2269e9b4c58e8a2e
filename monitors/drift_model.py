"""The drift filter's fixed parameters, its defaults and sources, and what an update returns.

:class:`DriftModel` (the process model's constants: see :mod:`monitors.drift`
for the model they parameterise), the cell controller's :data:`EVENTS` and what
each asks for, and :class:`UpdateResult`; re-exported by :mod:`monitors.drift`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from calibration.errors import InputError

SOURCE = "drift filter"
# Default walk: a small arm drifted under 0.2 mm in 24 h (ARCHITECTURE.md);
# 0.2 mm at ~1 m of reach is 2e-4 rad, as a walk over a day 2e-4 / sqrt(86400 s).
DEFAULT_WALK_STD = 2e-4 / math.sqrt(86400.0)  # 6.8e-7 rad/sqrt(s)
# Thermal: ~1 mm plateau (1 mrad at 1 m) reached with an hour's time constant.
THERMAL_TIME_CONSTANT = 3600.0  # [s]
DEFAULT_RATE_STD = 1e-3 / THERMAL_TIME_CONSTANT  # 2.8e-7 rad/s
# Offsets of a version without a covariance: a few mrad (the nominal model's error).
DEFAULT_OFFSET_STD = 5e-3  # [rad]
# A knock widens the offsets by 10 mrad (beyond the 5 mrad knock of the tests
# and any encoder slip short of a crash, which the jump gate catches).
KNOCK_STD = 0.01  # [rad]
EVENTS = {"collision": "calibration", "joint_replaced": "calibration"}
EVENTS |= {"protective_stop": "check", "power_cycle": "check"}


@dataclass(frozen=True, kw_only=True)
class DriftModel:
    """The filter's fixed parameters (SI); the walk intensity starts at ``walk_std^2``."""

    walk_std: float = DEFAULT_WALK_STD  # [rad/sqrt(s)], default of the learned walk
    rate_time_constant: float = THERMAL_TIME_CONSTANT  # [s]
    rate_std: float = DEFAULT_RATE_STD  # [rad/s], prior std of the warm-up rate
    rate_intensity: float = 0.0  # [rad^2/s^3]
    offset_std: float = DEFAULT_OFFSET_STD  # [rad], prior of a version without covariance
    knock_level: float = 0.999  # chi-square level of the knock test
    knock_std: float = KNOCK_STD  # [rad], added to the offsets on a knock or a collision
    window: int = 200  # checks kept for learning the walk
    learn_after: int = 3  # checks in the window before the walk is learned (one says little)
    walk_doubt: float = 10.0  # how far the default walk may be off, before learning
    learn: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.walk_doubt) and self.walk_doubt >= 1):
            raise InputError(SOURCE, f"walk_doubt must be >= 1, got {self.walk_doubt!r}")
        for name in ("walk_std", "rate_time_constant", "rate_std", "offset_std", "knock_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(SOURCE, f"{name} must be a positive number, got {value!r}")
        if not (math.isfinite(self.rate_intensity) and self.rate_intensity >= 0):
            raise InputError(SOURCE, f"rate_intensity must be >= 0, got {self.rate_intensity!r}")
        if not 0.5 < self.knock_level < 1:
            raise InputError(SOURCE, f"knock_level must be in (0.5, 1), got {self.knock_level}")
        if not 1 <= self.learn_after <= self.window:
            raise InputError(
                SOURCE, f"need 1 <= learn_after <= window, got {self.learn_after}, {self.window}"
            )


@dataclass(frozen=True, kw_only=True)
class UpdateResult:
    """What one measurement or event did to the filter.

    ``nis``: normalised innovation squared, ``dof`` its degrees of freedom,
    ``limit`` the chi-square quantile it was tested against (``None`` for an
    event). ``request``: ``"calibration"``, ``"check"`` or ``None``.
    """

    kind: str
    nis: float | None = None
    dof: int = 0
    limit: float | None = None
    knock_suspected: bool = False
    request: str | None = None
