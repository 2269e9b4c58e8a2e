"""Identify the joint offsets (and unknown plate poses) from plane contacts.

Lind (2012) stacks ``normal . J(q_i) offsets = height - normal . tcp(q_i)`` over
the contacts and solves by Newton-Raphson least squares. This does the same,
corrected for several planes at once, with:

- weights from the noise model (``NoiseModel.variances``), so the estimate
  approaches the Cramer-Rao bound;
- a robust first phase (Cauchy or Huber loss, iteratively reweighted, scale
  from the median absolute deviation, never below the noise model's), then a
  plain weighted Gauss-Newton on the inliers, whose normal matrix gives the
  covariance;
- Levenberg-Marquardt damping whenever a step does not reduce the cost;
- offsets the contacts cannot identify held at their prior and reported.

The covariance is honest about its own scale: with a noise model the
residual scale may inflate it (the model claimed too little noise) but never
shrink it below what the model implies for these poses; without one the
residual scale is estimated, never below what the rounding of the readings
alone implies (``calibration.identify.noise.QUANTISATION_NOISE``). Identifiability
counts distinct poses, not rows (``calibration.identify.repeats``), and every result
carries a :class:`~calibration.identify.verdict.Verdict`.

Convergence: every parameter's Gauss-Newton step is below ``step_tolerance``
or below ``relative_step_tolerance`` of its own standard deviation (then the
remaining change is statistically invisible), and the inlier set is stable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from calibration.errors import InputError, InsufficientSamples, PoorObservability, SamplesError
from calibration.identify.least_squares import classify, irls_step, weighted_step
from calibration.identify.noise import ENCODER_RESOLUTION_RAD, QUANTISATION_NOISE, NoiseModel
from calibration.identify.observability import RANK_TOLERANCE, explain, free_offsets, indices
from calibration.identify.problem import (
    N_OFFSETS,
    PLANE_PARAMS,
    Planes,
    Problem,
    identified_columns,
)
from calibration.identify.repeats import Repeats, find_repeats
from calibration.identify.result import CalibrationResult, PlaneEstimate
from calibration.identify.verdict import MIN_PLATE_POSES, POSE_MARGIN, judge
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.kinematics import chain_state

__all__ = ["CalibrationResult", "NoiseModel", "PlaneEstimate", "SolveOptions", "solve"]

RECLASSIFY_LIMIT = 3  # an inlier set that keeps changing is accepted after this many
DAMPING_START = 1e-6  # first Levenberg-Marquardt damping (relative to the diagonal)
DAMPING_FACTOR = 10.0  # damping up on a failed step, down on a good one
DAMPING_GIVE_UP = 1e8  # a step this damped is a gradient step of nothing: stop
COST_SLACK = 1e-12  # a step may raise the cost by rounding (relative) and still count
MAX_PRIOR_RAD = 2 * np.pi  # an offset beyond a turn is a unit mistake, not a prior


@dataclass(frozen=True, kw_only=True)
class SolveOptions:
    """How to solve; the defaults suit force-probed contacts."""

    loss: Literal["cauchy", "huber", "linear"] = "cauchy"
    outlier_threshold: float = 3.5  # robust standard deviations (Gaussian: 5e-4 false alarms)
    max_iterations: int = 50
    step_tolerance: float = 1e-11  # [rad] and [m]: converged below this step ...
    relative_step_tolerance: float = 1e-3  # ... or below this fraction of each std
    min_singular_value: float | None = None  # raise PoorObservability below this O3


@dataclass(frozen=True, eq=False, kw_only=True)
class _Iterate:
    """One point of the iteration: parameters and everything evaluated there."""

    offsets: np.ndarray  # (6,) [rad]
    planes: Planes
    res: np.ndarray  # (n,) [m]
    jac: np.ndarray  # (n, n_params)
    tcp: np.ndarray  # (n, 3) [m]
    variance: np.ndarray  # (n,) [m^2]; ones without a noise model


@dataclass(frozen=True, eq=False, kw_only=True)
class _Fit:
    """Where the Gauss-Newton loop ended, and why."""

    at: _Iterate
    inliers: np.ndarray  # (n,) bool
    iterations: int
    converged: bool
    stop: str  # why the loop stopped, in words


def _evaluate(
    problem: Problem, noise: NoiseModel | None, offsets: np.ndarray, planes: Planes
) -> _Iterate:
    """Return the iterate at ``offsets`` and ``planes``."""
    res, jac, tcp = problem.evaluate(offsets, planes)
    variance = np.ones(len(res)) if noise is None else noise.variances(jac[:, :N_OFFSETS])
    return _Iterate(offsets=offsets, planes=planes, res=res, jac=jac, tcp=tcp, variance=variance)


def _moved(problem: Problem, noise: NoiseModel | None, at: _Iterate, delta: np.ndarray):
    """Return the iterate after the parameter step ``delta`` (n_params,)."""
    return _evaluate(problem, noise, *problem.step(at.offsets, at.planes, delta))


def _checked_prior(prior_offsets: np.ndarray | None) -> np.ndarray:
    """Return the prior offsets (6,) [rad], or raise InputError naming them."""
    if prior_offsets is None:
        return np.zeros(N_OFFSETS)
    prior = np.asarray(prior_offsets, dtype=float)
    if prior.shape != (N_OFFSETS,) or not np.all(np.isfinite(prior)):
        raise InputError("prior offsets", f"must be 6 finite numbers [rad], got {prior!r}")
    if np.any(np.abs(prior) > MAX_PRIOR_RAD):
        raise InputError(
            "prior offsets", f"{prior.tolist()} rad: an offset beyond +-2 pi is not an angle error"
        )
    return prior


def _check_samples(setup: CellSetup, samples: ContactSamples) -> None:
    """Raise SamplesError for contacts the setup cannot hold."""
    if len(samples) == 0:
        raise InsufficientSamples(0, N_OFFSETS, "no contacts")
    if np.any((samples.plate_index < 0) | (samples.plate_index >= len(setup.plates))):
        raise SamplesError("samples", "a contact names a plate the setup does not have")
    if not np.all(np.isfinite(samples.q_read)):
        raise SamplesError("samples", "joint readings hold NaN or infinite values")


def _require_plate_poses(problem: Problem, repeats: Repeats, rows: np.ndarray, what: str):
    """Refuse, by name, an estimated plate with too few distinct poses among ``rows``.

    A plate's three parameters fitted to three or four contacts fit them
    exactly, whatever they are; ``MIN_PLATE_POSES`` over-determines them.
    """
    for plate in problem.estimated_planes:
        on = rows & (problem.samples.plate_index == plate)
        poses = repeats.n_poses_in(on)
        if poses < MIN_PLATE_POSES:
            name = problem.setup.plates[plate].name
            raise InsufficientSamples(
                poses,
                PLANE_PARAMS,
                f"the estimated plate {name!r} has {poses} distinct poses among its {what} "
                f"({int(on.sum())} rows); estimating its pose needs at least "
                f"{MIN_PLATE_POSES} ({PLANE_PARAMS} parameters + {POSE_MARGIN}): "
                "probe it more, or give its pose (estimate = false)",
            )


def _require_poses(n_poses: int, n_rows: int, n_free: int, need: int, what: str) -> None:
    """Raise InsufficientSamples when ``n_rows`` rows hold fewer than ``need`` distinct poses."""
    if n_poses < need:
        raise InsufficientSamples(
            n_poses,
            n_free,
            f"{n_rows} {what} hold {n_poses} distinct poses (readings within "
            f"{ENCODER_RESOLUTION_RAD:.2g} rad on every joint are one pose); the "
            f"{n_free} parameters these poses can identify need at least {need}",
        )


def _robust_phase(
    problem: Problem,
    noise: NoiseModel | None,
    at: _Iterate,
    keep: np.ndarray,
    repeats: Repeats,
    options: SolveOptions,
) -> tuple[_Iterate, np.ndarray]:
    """Return the iterate after the robust phase and the inliers it found.

    IRLS on the linearised problem converges without re-evaluating the
    kinematics; the gross outliers it finds stay outliers. The linearised
    problem is then finished with plain weights on the inliers, so that the
    Gauss-Newton loop only has the curvature left to correct.
    """
    known = noise is not None
    delta = np.zeros(problem.n_params)
    try:
        delta[keep] = irls_step(at.jac[:, keep], at.res, at.variance, known, options.loss)
        inliers = classify(at.res + at.jac @ delta, at.variance, known, options.outlier_threshold)
        _require_inlier_poses(repeats, inliers, len(keep))
        weights = np.where(inliers, 1.0 / at.variance, 0.0)
        delta[keep] = weighted_step(at.jac[:, keep], at.res, weights, 0.0)[0]
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(
            0.0, RANK_TOLERANCE, "the normal matrix became singular in the robust phase"
        ) from exc
    return _moved(problem, noise, at, delta), inliers


def _require_inlier_poses(repeats: Repeats, inliers: np.ndarray, n_free: int) -> None:
    """Refuse inliers without a distinct pose beyond the free parameters (no covariance)."""
    n_in = int(inliers.sum())
    rejected = f"inliers ({len(inliers) - n_in} contacts rejected as outliers)"
    _require_poses(repeats.n_poses_in(inliers), n_in, n_free, n_free + 1, rejected)


def _cost(res: np.ndarray, w: np.ndarray) -> float:
    return float(np.sum(w * res * res))


def _gauss_newton(
    problem: Problem,
    noise: NoiseModel | None,
    at: _Iterate,
    inliers: np.ndarray,
    keep: np.ndarray,
    options: SolveOptions,
) -> _Fit:
    """Return the weighted Gauss-Newton (Levenberg-Marquardt when needed) fit on the inliers.

    Converged when every step is negligible (see the module docstring) and a
    re-classification of the inliers leaves them as they are.
    """
    damping, reclassified = 0.0, 0
    for iteration in range(1, options.max_iterations + 1):
        weights = np.where(inliers, 1.0 / at.variance, 0.0)
        delta = np.zeros(problem.n_params)
        try:
            delta[keep], std_keep = weighted_step(at.jac[:, keep], at.res, weights, damping)
        except np.linalg.LinAlgError:
            return _Fit(
                at=at,
                inliers=inliers,
                iterations=iteration,
                converged=False,
                stop=f"the normal matrix became singular at iteration {iteration}",
            )
        negligible = np.abs(delta[keep]) <= np.maximum(
            options.step_tolerance, options.relative_step_tolerance * std_keep
        )
        if np.all(negligible) and not damping:
            again = (
                inliers
                if options.loss == "linear"
                else classify(at.res, at.variance, noise is not None, options.outlier_threshold)
            )
            if np.array_equal(again, inliers) or reclassified >= RECLASSIFY_LIMIT:
                return _Fit(
                    at=at, inliers=inliers, iterations=iteration, converged=True, stop="converged"
                )
            inliers, reclassified = again, reclassified + 1
            continue
        new = _moved(problem, noise, at, delta)
        # "not <=" so that a step to NaN counts as a failed step.
        if not _cost(new.res, weights) <= _cost(at.res, weights) * (1 + COST_SLACK) + 1e-30:
            damping = max(DAMPING_START, damping * DAMPING_FACTOR)
            if damping > DAMPING_GIVE_UP:
                return _Fit(
                    at=at,
                    inliers=inliers,
                    iterations=iteration,
                    converged=False,
                    stop=f"no step reduced the cost (damping above {DAMPING_GIVE_UP:g})",
                )
            continue
        damping = damping / DAMPING_FACTOR if damping > DAMPING_START else 0.0
        at = new
    return _Fit(
        at=at,
        inliers=inliers,
        iterations=options.max_iterations,
        converged=False,
        stop=f"the iteration limit of {options.max_iterations} was reached",
    )


def _covariance(
    fit: _Fit, keep: np.ndarray, n_params: int, noise: NoiseModel | None
) -> tuple[np.ndarray, float]:
    """Return the parameter covariance (n_params, n_params) and the residual scale.

    The scale is the weighted residual variance over its degrees of freedom;
    the covariance uses it floored: at 1 with a noise model (the residuals may
    say the model claimed too little noise, never that the poses know more
    than the model allows), and without one at the mean variance that the
    rounding of the readings implies for these rows. Zero rows and columns
    for offsets held at their prior.
    """
    inliers, at = fit.inliers, fit.at
    w_in = np.where(inliers, 1.0 / at.variance, 0.0)
    jk = at.jac[:, keep]
    info = jk.T @ (jk * w_in[:, None])
    sigma2 = _cost(at.res, w_in) / (int(inliers.sum()) - len(keep))
    if noise is not None:
        floor = 1.0
    else:
        floor = float(np.mean(QUANTISATION_NOISE.variances(at.jac[inliers, :N_OFFSETS])))
    try:
        cov_keep = np.linalg.inv(info) * max(sigma2, floor)
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(
            0.0, RANK_TOLERANCE, "the normal matrix at the solution is singular"
        ) from exc
    cov = np.zeros((n_params, n_params))
    cov[np.ix_(keep, keep)] = cov_keep
    return cov, float(np.sqrt(sigma2))


def solve(
    setup: CellSetup,
    samples: ContactSamples,
    *,
    noise: NoiseModel | None = None,
    prior_offsets: np.ndarray | None = None,
    options: SolveOptions | None = None,
) -> CalibrationResult:
    """Return the joint offsets identified from ``samples`` on the plates of ``setup``.

    Parameters
    ----------
    noise : NoiseModel, optional
        Known noise levels; they set the weights, the outlier scale and the
        floor of the covariance. Without them every contact weighs the same
        and the scale is estimated.
    prior_offsets : ndarray, shape (6,), optional
        Start value [rad], and the value kept for offsets the setup cannot
        identify (default 0).

    Raises
    ------
    InsufficientSamples
        Fewer distinct poses than the free parameters + ``POSE_MARGIN`` (among
        all contacts or among the inliers), or an estimated plate with fewer
        than ``MIN_PLATE_POSES``.
    PoorObservability, SamplesError, InputError
    """
    options = options or SolveOptions()
    # 1. Validate the inputs and build the problem.
    prior = _checked_prior(prior_offsets)
    _check_samples(setup, samples)
    problem = Problem.build(setup, samples)
    repeats = find_repeats(samples.plate_index, samples.q_read)
    n = len(samples)
    everyone = np.ones(n, dtype=bool)
    _require_plate_poses(problem, repeats, everyone, "contacts")
    start = _evaluate(problem, noise, prior, Planes.from_setup(setup))
    weighted = start.jac / np.sqrt(start.variance)[:, None]
    free = free_offsets(weighted, problem.estimated_planes, setup)
    keep = identified_columns(free, problem.n_params)
    _require_poses(repeats.n_poses, n, len(keep), len(keep) + POSE_MARGIN, "contacts")
    # 2. Robust phase, 3. Gauss-Newton on the inliers.
    if options.loss == "linear":
        at, inliers = start, everyone
    else:
        at, inliers = _robust_phase(problem, noise, start, keep, repeats, options)
    fit = _gauss_newton(problem, noise, at, inliers, keep, options)
    # 4. Covariance: needs at least one distinct inlier pose beyond the free
    # parameters (fewer than the margin is for the verdict to say).
    _require_inlier_poses(repeats, fit.inliers, len(keep))
    _require_plate_poses(problem, repeats, fit.inliers, "inliers")
    cov, sigma_scale = _covariance(fit, keep, problem.n_params, noise)
    # 5. Diagnostics and the verdict.
    return _diagnosed(problem, fit, free, cov, sigma_scale, repeats, noise, options)


def _diagnosed(problem, fit, free, cov, sigma_scale, repeats, noise, options) -> CalibrationResult:
    """Return the result of a fit with its observability, explanations and verdict."""
    setup, samples, at, inliers = problem.setup, problem.samples, fit.at, fit.inliers
    w_in = np.where(inliers, 1.0 / at.variance, 0.0)
    try:
        obs = indices(at.jac[inliers], free, w_in[inliers])
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(
            0.0, RANK_TOLERANCE, "the estimated plane parameters are not determined at the solution"
        ) from exc
    if options.min_singular_value is not None and obs.o3 < options.min_singular_value:
        raise PoorObservability(obs.o3, options.min_singular_value, "add contacts or plates")
    reasons: tuple[str, ...] = ()
    if not np.all(free):
        state = chain_state(setup.robot, samples.q_read + at.offsets)
        reasons = tuple(
            explain(
                int(j),
                setup,
                samples.plate_index,
                state.axes,
                state.origins,
                at.tcp,
                problem.estimated_planes,
            )
            for j in np.flatnonzero(~free)
        )
    std = np.where(free, np.sqrt(np.maximum(np.diag(cov)[:N_OFFSETS], 0.0)), np.nan)
    residual_rms = float(np.sqrt(np.mean(at.res[inliers] ** 2)))
    verdict = judge(
        converged=fit.converged,
        stop=fit.stop,
        n_rows=len(samples),
        n_inliers=int(inliers.sum()),
        inlier_poses=repeats.n_poses_in(inliers),
        n_free=int(free.sum()) + PLANE_PARAMS * len(problem.estimated_planes),
        o3=obs.o3,
        std=std,
        identifiable=free,
        noise_known=noise is not None,
        sigma_scale=sigma_scale,
        residual_rms_m=residual_rms,
        copies=repeats.copies,
    )
    return CalibrationResult(
        offsets=at.offsets,
        std=std,
        covariance=cov[:N_OFFSETS, :N_OFFSETS],
        identifiable=free,
        reasons=reasons,
        observability=obs,
        residuals=at.res,
        inliers=inliers,
        residual_rms_m=residual_rms,
        sigma_scale=sigma_scale,
        iterations=fit.iterations,
        converged=fit.converged,
        distinct_poses=repeats.n_poses,
        planes=_plane_estimates(problem, at.planes, at.res, inliers, cov),
        verdict=verdict,
    )


def _plane_estimates(
    problem: Problem, planes: Planes, res: np.ndarray, inliers: np.ndarray, cov: np.ndarray
) -> tuple[PlaneEstimate, ...]:
    """Return every plate's plane after the solve, with its std when estimated."""
    out = []
    estimated = problem.estimated_planes
    for k, plate in enumerate(problem.setup.plates):
        on = (problem.samples.plate_index == k) & inliers
        std = None
        if k in estimated:
            col = N_OFFSETS + PLANE_PARAMS * estimated.index(k)
            std = np.sqrt(np.maximum(np.diag(cov)[col : col + PLANE_PARAMS], 0.0))
        out.append(
            PlaneEstimate(
                name=plate.name,
                normal=planes.normals[k],
                height=float(planes.heights[k]),
                estimated=k in estimated,
                contacts=int(on.sum()),
                residual_rms_m=float(np.sqrt(np.mean(res[on] ** 2))) if on.any() else 0.0,
                std=std,
            )
        )
    return tuple(out)
