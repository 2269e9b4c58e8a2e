"""How well two offset versions predict contacts neither was fitted to: the statistic T.

The held-out statistic. For held-out contact i (of m) and version v (c the
candidate, a the active version), ``r_vi`` [m] is its signed distance from
its plane and ``z_vi = r_vi / sigma_i``, with ``sigma_i^2 = p_std^2 + q_std^2
|J_i|^2`` (:meth:`NoiseModel.variances`, the solver's weights; ``J_i`` the
offset row at the candidate). With ``r_vi = mu_vi + e_i``, ``mu_vi`` the
version's own error there and ``e_i`` the contact's noise (the same for both:
one touch, one reading; variance ``sigma_i^2``; independent of both versions,
since the contact was not fitted), and ``delta_i = r_ai - r_ci = mu_ai -
mu_ci`` (the noise cancels, but for the offset change times the reading
noise)::

    D = sum z_ai^2 - sum z_ci^2
      = sum (mu_ai^2 - mu_ci^2) / sigma_i^2 + 2 sum e_i delta_i / sigma_i^2

The squared noise cancels: D is linear in the noise, with variance ``4 sum
(delta_i / sigma_i)^2`` exactly, normal for normal noise (nearly, by the
central limit theorem, otherwise). Under the null that both versions predict
equally well (``sum mu_a^2 / sigma^2 = sum mu_c^2 / sigma^2``) its mean is 0::

    T = D / (2 sqrt(sum (delta_i / sigma_i)^2))  ~  N(0, 1)

The gate passes when ``T > held_out_margin``: at the default 3 a candidate no
better than the active version passes once in 740. Against a perfect
candidate ``E[T] = |mu_a / sigma| / 2``, so with 8 held-out contacts the
active version must be off by about 2 noise std per contact for the gain to
show. T trusts the noise model; the verdict gate checks it on the fit.

Where the setup estimates plates' poses, the active version predicts with its
own planes: each estimated plate's plane is the weighted least-squares plane
through its TCPs on the fit inliers at the active offsets (:func:`fitted_planes`),
as the candidate's planes were fitted by the solve to the same contacts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.special import chdtri

from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import N_OFFSETS, Planes, Problem
from calibration.identify.result import CalibrationResult
from calibration.identify.verdict import CHI2_LEVEL
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup


@dataclass(frozen=True, kw_only=True)
class HeldOutComparison:
    """The two versions' chi-squares on the held-out contacts, and the statistic T.

    See the module docstring for the derivation.
    """

    n_held_out: int
    chi2_candidate: float  # sum of z_ci^2
    chi2_active: float  # sum of z_ai^2
    null_std: float  # 2 sqrt(sum (delta_i / sigma_i)^2): std of D when both are equally good
    rms_candidate_m: float
    rms_active_m: float

    @property
    def difference(self) -> float:
        """Return D = chi2_active - chi2_candidate (positive: the candidate predicts better)."""
        return self.chi2_active - self.chi2_candidate

    @property
    def t(self) -> float:
        """Return T = D / null_std (N(0, 1) under the null); NaN when both predict alike."""
        return self.difference / self.null_std if self.null_std > 0 else math.nan

    @property
    def chi2_limit(self) -> float:
        """Return the chi-square a version exact to the noise stays below at ``CHI2_LEVEL``."""
        return float(chdtri(self.n_held_out, 1.0 - CHI2_LEVEL))

    @property
    def active_within_noise(self) -> bool:
        """Return whether the active version already predicts the contacts within the noise."""
        return self.chi2_active <= self.chi2_limit

    def to_json(self) -> dict[str, Any]:
        """Return every figure, JSON-ready (T is None when undefined)."""
        t, limit, within = self.t, self.chi2_limit, self.active_within_noise
        t_json = None if math.isnan(t) else t
        derived = {"difference": self.difference, "t": t_json, "chi2_limit": limit}
        return {**asdict(self), **derived, "active_within_noise": within}


def compare_predictions(
    held_out: ContactSamples,
    candidate: tuple[CellSetup, np.ndarray, Planes],
    active: tuple[CellSetup, np.ndarray, Planes],
    noise: NoiseModel,
) -> HeldOutComparison:
    """Return how well two versions predict the held-out contacts, and T.

    Parameters
    ----------
    held_out : ContactSamples
        At least one contact, none of them used to fit either version.
    candidate, active : (CellSetup, ndarray shape (6,) [rad], Planes)
        Each version's setup (its arm: the nominal one with the version's
        placement errors), its offsets and the planes it predicts with.
    """
    if len(held_out) == 0:
        raise InputError("held-out contacts", "none given: nothing to compare the versions on")
    setup_c, offsets_c, planes_c = candidate
    setup_a, offsets_a, planes_a = active
    res_c, jac, _ = Problem.build(setup_c, held_out).evaluate(
        np.asarray(offsets_c, float), planes_c
    )
    res_a, _, _ = Problem.build(setup_a, held_out).evaluate(np.asarray(offsets_a, float), planes_a)
    sigma = np.sqrt(noise.variances(jac[:, :N_OFFSETS]))
    z_c, z_a = res_c / sigma, res_a / sigma
    return HeldOutComparison(
        n_held_out=len(held_out),
        chi2_candidate=float(z_c @ z_c),
        chi2_active=float(z_a @ z_a),
        null_std=2.0 * float(np.linalg.norm(z_a - z_c)),
        rms_candidate_m=float(np.sqrt(np.mean(res_c**2))),
        rms_active_m=float(np.sqrt(np.mean(res_a**2))),
    )


def solved_planes(result: CalibrationResult) -> Planes:
    """Return the planes the candidate predicts with: the solve's, estimated or as given."""
    normals, heights = [p.normal for p in result.planes], [p.height for p in result.planes]
    return Planes(np.array(normals), np.array(heights))


def fitted_planes(
    setup: CellSetup, fit: ContactSamples, offsets: np.ndarray, noise: NoiseModel
) -> Planes:
    """Return the setup's planes, each estimated plate's fitted to ``fit`` at fixed offsets.

    The weighted least-squares plane through the plate's TCPs at ``q_read +
    offsets`` (weights ``1 / sigma_i^2`` at the setup's plane): the weighted
    centroid and the normal of least weighted scatter, facing as the setup's.

    Parameters
    ----------
    fit : ContactSamples
        The contacts the planes are fitted to (the fit inliers).
    offsets : ndarray, shape (6,) [rad]
    """
    given = Planes.from_setup(setup)
    problem = Problem.build(setup, fit)
    _, jac, tcp = problem.evaluate(np.asarray(offsets, float), given)
    weights = 1.0 / noise.variances(jac[:, :N_OFFSETS])
    normals, heights = given.normals.copy(), given.heights.copy()
    for k in problem.estimated_planes:
        on = fit.plate_index == k
        if int(on.sum()) < 3:
            raise InputError(
                "fit contacts",
                f"the estimated plate {setup.plates[k].name!r} has {int(on.sum())} fit "
                "contacts: a plane needs at least 3",
            )
        w, points = weights[on], tcp[on]
        centre = w @ points / w.sum()
        spread = points - centre
        _, vectors = np.linalg.eigh((spread * w[:, None]).T @ spread)
        normal = vectors[:, 0] if vectors[:, 0] @ given.normals[k] >= 0 else -vectors[:, 0]
        normals[k], heights[k] = normal, float(normal @ centre)
    return Planes(normals, heights)
