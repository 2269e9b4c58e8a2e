"""The noise model of the contacts, checked once, and the resolution of the joint readings.

A contact's residual (its signed distance from the plane) has the variance
``p_std^2 + q_std^2 |r|^2``: the contact noise along the normal plus the
joint-reading noise propagated through the contact's offset row ``r`` (the
derivative of the residual with respect to the six offsets [m/rad]). This is
the one place that formula lives; the solver, the predicted covariance and
the pose design all call :meth:`NoiseModel.variances`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.errors import InputError
from calibration.identify.bounds import P_STD_RANGE_M, Q_STD_RANGE_RAD
from calibration.io.setup import CellSetup

# The resolution of the joint readings [rad]: one count of a 17-bit-per-turn
# encoder (2 pi / 2^17 = 4.8e-5 rad). UR arms report their joints through
# absolute encoders of 17 bits per turn or finer (the emulator quantises at
# 2^20); the coarser figure is the safe one for both uses below. Readings
# within one count of each other cannot be told apart, so they are one pose
# (calibration.identify.repeats), and at 1 m of reach one count moves the probe by
# 0.05 mm: far below any contact noise, so such poses carry no independent
# geometry anyway.
ENCODER_RESOLUTION_RAD = 2.0 * math.pi / 2**17
# Rounding a reading to a count is uniform noise of that width: std = width / sqrt 12.
QUANTISATION_STD_RAD = ENCODER_RESOLUTION_RAD / math.sqrt(12.0)


def _checked(value: object, quantity: str, unit: str, what: str, limits: tuple[float, float]):
    """Return ``value`` as a float, or raise InputError naming ``quantity``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InputError(quantity, f"the {what} must be a number, got {value!r}")
    number = float(value)
    low, high = limits
    if not math.isfinite(number):
        raise InputError(quantity, f"the {what} is {number} (must be finite)")
    if number < 0:
        raise InputError(quantity, f"the {what} is {number:g} {unit} (must be >= 0)")
    if number != 0 and not low <= number <= high:
        raise InputError(
            quantity,
            f"the {what} {number:.3g} {unit} is outside the plausible range "
            f"{low:.3g}..{high:.3g} {unit} (or 0 for none)",
        )
    return number


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviations of the joint readings [rad] and of the contact height [m].

    Checked at construction: each finite, either 0 or within the plausible
    range (``Q_STD_RANGE_RAD``, ``P_STD_RANGE_M``), not both 0. Raises
    :class:`~calibration.errors.InputError` with source ``"q noise"`` or
    ``"p noise"``.
    """

    q_std: float
    p_std: float

    def __post_init__(self) -> None:
        q = _checked(self.q_std, "q noise", "rad", "standard deviation", Q_STD_RANGE_RAD)
        p = _checked(self.p_std, "p noise", "m", "standard deviation", P_STD_RANGE_M)
        if q == 0 and p == 0:
            raise InputError("q noise", "q noise and p noise are both 0: give at least one")
        object.__setattr__(self, "q_std", q)
        object.__setattr__(self, "p_std", p)

    @classmethod
    def uniform(cls, q_half_width: float, p_half_width: float) -> NoiseModel:
        """Return the model of uniform noise in +-half-width (std = half-width / sqrt 3)."""
        root3 = math.sqrt(3.0)
        q_limits = (Q_STD_RANGE_RAD[0] * root3, Q_STD_RANGE_RAD[1] * root3)
        p_limits = (P_STD_RANGE_M[0] * root3, P_STD_RANGE_M[1] * root3)
        q = _checked(q_half_width, "q noise", "rad", "half-width", q_limits)
        p = _checked(p_half_width, "p noise", "m", "half-width", p_limits)
        return cls(q / root3, p / root3)

    def variances(self, rows: np.ndarray) -> np.ndarray:
        """Return each contact's residual variance [m^2] from its offset row.

        Parameters
        ----------
        rows : ndarray, shape (n_contacts, 6)
            Derivative of each residual with respect to the offsets [m/rad].
        """
        return self.p_std**2 + self.q_std**2 * np.einsum("ij,ij->i", rows, rows)


# The floor under an estimated scale when no noise model is given: the readings
# are never better than the encoder's count, so an exact fit does not mean an
# exact offset. (It binds only for data cleaner than any real cell's: the
# contact noise of a real probe is far larger.)
QUANTISATION_NOISE = NoiseModel(q_std=QUANTISATION_STD_RAD, p_std=0.0)


def declared_noise(setup: CellSetup) -> NoiseModel | None:
    """Return the noise model the setup declares (its ``[noise]`` table), or None."""
    if setup.noise is None:
        return None
    return NoiseModel(q_std=setup.noise.q_std, p_std=setup.noise.p_std)
