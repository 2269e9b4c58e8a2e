"""Whether a solve can be trusted, and why not, in words with the numbers.

A calibration result goes into the arm's controller unattended, so the solve
says itself when it should not: the fit did not converge, the contacts do not
over-determine the unknowns, the poses barely see some offset combination,
an offset is too uncertain to be of use, the residuals are far larger than the
noise explains, many contacts were thrown out, or rows are copies of rows.
The thresholds are named here, each with why it sits where it does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from calibration.identify.problem import PLANE_PARAMS

# Distinct poses beyond the free parameters. With k residual degrees of
# freedom the estimated noise scale is chi-square distributed: with k = 1 it
# falls below a tenth of the truth with probability 8% (an exact fit then
# "shows" almost no noise and a near-zero std); with k = 4 that chance is
# 2e-4, and a chi-square test of the residuals has some power. Fewer is
# InsufficientSamples; the same margin applies to the inliers in the verdict.
POSE_MARGIN = 4
# An estimated plate: its 3 plane parameters + the same margin, so that no
# plate is ever fitted exactly to whatever contacts it got.
MIN_PLATE_POSES = PLANE_PARAMS + POSE_MARGIN

# The largest std of an identified offset [rad]. 0.01 rad (0.57 deg) is the
# size of the mastering errors a recalibration corrects (0.001-0.01 rad; a
# 0.05 deg shoulder error is about 1 mm at the TCP, ARCHITECTURE.md): an
# estimate less certain than that is as likely to worsen the arm as to
# improve it. The paper's realistic case (+-0.5 mrad, +-1 mm, 100 random
# contacts on the example cell) stays below it (largest std about 9 mrad).
MAX_OFFSET_STD_RAD = 0.01

# Observability floor, per contact. Least squares turns a systematic error e
# [m] common to the contacts (plate flatness, probe radius tolerance) into an
# offset error of up to e sqrt(n) / O3 along the worst-observed direction, so
# O3 / sqrt(n) is the lever [m/rad] that direction has. Below 1 mm/rad a 10 um
# systematic error (a ground plate's flatness) already moves the offsets by
# MAX_OFFSET_STD_RAD, which no reported std reflects. The example cell has
# about 6 mm/rad, the paper's cell 14-44 mm/rad (its Figure 2a).
MIN_LEVER_M_PER_RAD = 1e-3

# With a noise model: the weighted residual sum of the inliers is chi-square
# with n_inliers - n_free degrees of freedom when the model is right. Above
# its 99.9% quantile the model does not explain the residuals (a plate out of
# place, a wrong probe, a model that claims too little noise); a correct
# model fails this once in a thousand solves.
CHI2_LEVEL = 0.999
# Without a noise model: a residual RMS above 5 mm is beyond any noise the
# method is meant for. The paper's noisiest case (+-2 mrad, +-2 mm uniform)
# leaves a residual RMS of about 1.4 mm on the example cell; 5 mm is 3.5x that.
MAX_RESIDUAL_RMS_M = 0.005

# More than a quarter of the rows rejected: the "outliers" are then more
# likely a wrong model (plate pose, probe, plate names) than false contacts,
# and the median-based scale of the robust phase nears its 50% breakdown.
MAX_OUTLIER_FRACTION = 0.25

# How many copied rows a reason lists before it summarises.
LISTED_COPIES = 5
LISTED_HELD = 6  # parameters held by the prior a reason names before it summarises

# The predicted TCP error over the working volume a result may have [m]: the
# service's default threshold (service.config.robot), which a caller that knows
# its robot's replaces.
MAX_TCP_ERROR_M = 5e-4


@dataclass(frozen=True)
class Verdict:
    """Whether a result can be trusted; ``reasons`` say why not (empty when ok)."""

    ok: bool
    reasons: tuple[str, ...]

    def to_json(self) -> dict[str, object]:
        """Return ``{"ok": bool, "reasons": [...]}``."""
        return {"ok": self.ok, "reasons": list(self.reasons)}


def chi2_scale_limit(dof: int) -> float:
    """Return the largest ``sigma_scale`` a correct noise model gives at ``CHI2_LEVEL``."""
    return float(np.sqrt(chdtri(dof, 1.0 - CHI2_LEVEL) / dof))


def judge(
    *,
    converged: bool,
    stop: str,
    n_rows: int,
    n_inliers: int,
    inlier_poses: int,
    n_free: int,
    o3: float,
    std: np.ndarray,
    identifiable: np.ndarray,
    noise_known: bool,
    sigma_scale: float,
    residual_rms_m: float,
    copies: tuple[tuple[int, int], ...],
) -> Verdict:
    """Return the verdict on a solve from its diagnostics.

    Parameters
    ----------
    stop : str
        Why the iteration stopped, in words (used when not converged).
    inlier_poses : int
        Distinct poses among the inliers.
    n_free : int
        Free parameters: identifiable offsets + 3 per estimated plate.
    std : ndarray, shape (6,)
        Offset std [rad], NaN where not identifiable.
    sigma_scale : float
        sqrt of the weighted residual sum over its degrees of freedom.

    The coverage of the workspace (:func:`tcp_coverage_reason`) is judged by
    the caller that predicts the TCP error (``calibration.identify.kinematic``).
    """
    reasons = []
    if not converged:
        reasons.append(f"the fit did not converge: {stop}")
    if inlier_poses < n_free + POSE_MARGIN:
        reasons.append(
            f"{inlier_poses} distinct inlier poses for {n_free} free parameters: fewer than "
            f"the {n_free + POSE_MARGIN} (parameters + {POSE_MARGIN}) that over-determine them"
        )
    floor = MIN_LEVER_M_PER_RAD * np.sqrt(n_inliers)
    if o3 < floor:
        reasons.append(
            f"observability O3 = {o3:.3g} m/rad is below the floor {floor:.3g} m/rad "
            f"({MIN_LEVER_M_PER_RAD * 1e3:g} mm/rad per contact over {n_inliers} inliers): "
            "the poses barely see some combination of offsets"
        )
    for j in np.flatnonzero(identifiable & ~(std <= MAX_OFFSET_STD_RAD)):
        reasons.append(
            f"joint {j + 1}: offset std {std[j]:.3g} rad is above the bound "
            f"{MAX_OFFSET_STD_RAD:g} rad"
        )
    reasons += _residual_reasons(n_inliers - n_free, noise_known, sigma_scale, residual_rms_m)
    rejected = n_rows - n_inliers
    if rejected > MAX_OUTLIER_FRACTION * n_rows:
        reasons.append(
            f"{rejected} of {n_rows} contacts were rejected as outliers (more than "
            f"{MAX_OUTLIER_FRACTION:.0%}): the setup probably does not fit the contacts"
        )
    if copies:
        listed = ", ".join(f"row {row} = row {first}" for row, first in copies[:LISTED_COPIES])
        more = f" and {len(copies) - LISTED_COPIES} more" if len(copies) > LISTED_COPIES else ""
        reasons.append(
            f"{len(copies)} rows repeat earlier rows bit for bit ({listed}{more}; 0-based "
            "rows): copies are not new contacts, so the std is too small"
        )
    return Verdict(ok=not reasons, reasons=tuple(reasons))


def _residual_reasons(
    dof: int, noise_known: bool, sigma_scale: float, residual_rms_m: float
) -> list[str]:
    """Return why the residuals are more than the noise explains (empty when they are not)."""
    if noise_known and dof > 0 and sigma_scale > chi2_scale_limit(dof):
        return [
            f"the residuals are {sigma_scale:.3g} times the noise model (limit "
            f"{chi2_scale_limit(dof):.3g} for {dof} degrees of freedom at the "
            f"{CHI2_LEVEL:.1%} level): the model of the cell or of the noise does not fit"
        ]
    if not noise_known and residual_rms_m > MAX_RESIDUAL_RMS_M:
        return [
            f"residual RMS {residual_rms_m * 1e3:.3g} mm is above "
            f"{MAX_RESIDUAL_RMS_M * 1e3:g} mm, more than any plausible contact noise: "
            "the setup (plate poses, probe) does not fit the contacts"
        ]
    return []


def tcp_coverage_reason(
    predicted_m: float, bound_m: float, held_by_prior: tuple[str, ...] = ()
) -> str | None:
    """Return why a predicted TCP error RMS [m] over the working volume fails its bound, or None."""
    if predicted_m <= bound_m:
        return None
    held = ""
    if held_by_prior:
        shown = ", ".join(held_by_prior[:LISTED_HELD])
        extra = len(held_by_prior) - LISTED_HELD
        held = f"; the prior, not the contacts, holds {shown}" + (
            f" and {extra} more" if extra > 0 else ""
        )
    return (
        f"the predicted TCP error over the working volume is {predicted_m * 1e3:.3g} mm RMS, "
        f"above the bound {bound_m * 1e3:.3g} mm: these contacts do not cover the "
        f"workspace{held} (`zerocal advise` says what would)"
    )
