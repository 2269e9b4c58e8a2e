"""Solve for the arm's kinematic model at a level, the level chosen by held-out contacts.

:func:`solve_model` is what ``zerocal solve``, ``zerocal calibrate`` and the
service call. It runs the offsets solve (``calibration.identify.solver``: the
paper's method, with every diagnostic), then, with ``model="auto"``, scores
every level by cross-validation (``calibration.identify.selection``) and, when
a larger model predicts unseen contacts better by enough, solves that level
by MAP Gauss-Newton (``calibration.identify.full_model``). Whatever the level,
the result carries the predicted TCP error over the working volume from the
full covariance, the directions the prior holds included, and the verdict
judges it against the bound the caller gives.

At level ``offsets`` the prediction takes the offsets' covariance, and for an
offset the contacts cannot see its prior std: what the setup cannot see is
never left out of the figure.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibration.errors import InputError
from calibration.identify.full_model import ModelFit, fit_level, tcp_error_prediction
from calibration.identify.levels import LEVELS, N_THETA, Prior, level
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import Observability, indices
from calibration.identify.problem import N_OFFSETS, PLANE_PARAMS, Problem
from calibration.identify.repeats import Repeats, find_repeats
from calibration.identify.result import CalibrationResult, ModelEstimate, PlaneEstimate
from calibration.identify.selection import held_out_better, score_levels
from calibration.identify.solver import SolveOptions, solve
from calibration.identify.verdict import (
    MAX_TCP_ERROR_M,
    Verdict,
    chi2_scale_limit,
    judge,
    tcp_coverage_reason,
)
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.frames import N_PLACEMENTS, TWIST
from calibration.models.kinematics import tcp_position_jacobian
from calibration.models.robots import RobotModel

MODEL_CHOICES = ("auto", *LEVELS)
WORKING_VOLUME = 300  # configurations the predicted TCP error is averaged over
WORKING_VOLUME_SEED = 0xB0D7  # the same configurations for every prediction of a robot


def workspace_configurations(robot: RobotModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """Return ``n`` random joint configurations (n, 6) within the limits (and +-pi)."""
    return rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (n, 6))


def working_volume(robot: RobotModel) -> np.ndarray:
    """Return the configurations (300, 6) a prediction averages over: fixed, within the limits."""
    return workspace_configurations(
        robot, WORKING_VOLUME, np.random.default_rng(WORKING_VOLUME_SEED)
    )


def solve_model(
    setup: CellSetup,
    samples: ContactSamples,
    *,
    model: str = "auto",
    noise: NoiseModel | None = None,
    prior_offsets: np.ndarray | None = None,
    prior: Prior | None = None,
    options: SolveOptions | None = None,
    max_tcp_error_m: float = MAX_TCP_ERROR_M,
    workspace: np.ndarray | None = None,
) -> CalibrationResult:
    """Return the kinematic model identified from ``samples`` at level ``model``.

    Parameters
    ----------
    model : str
        ``"auto"`` (the level chosen by held-out contacts) or one of
        :data:`calibration.identify.levels.LEVELS`.
    prior_offsets : ndarray, shape (6,), optional
        The offsets in use [rad]: the start, and the centre of their prior.
    prior : Prior, optional
        The prior std per parameter class (default: the setup's ``[prior]``,
        else :class:`Prior`'s defaults).
    max_tcp_error_m : float
        The predicted TCP error RMS over the working volume above which the
        verdict says the contacts do not cover the workspace [m].
    workspace : ndarray, shape (k, 6), optional
        The configurations of the prediction (default :func:`working_volume`).

    Raises
    ------
    InputError
        An unknown ``model``; otherwise as :func:`calibration.identify.solver.solve`.
    """
    if model not in MODEL_CHOICES:
        raise InputError("--model", f"{model!r} is not one of {', '.join(MODEL_CHOICES)}")
    task = _Task(
        setup=setup,
        samples=samples,
        noise=noise,
        prior=prior or Prior.of_setup(setup),
        workspace=working_volume(setup.robot) if workspace is None else workspace,
        bound=max_tcp_error_m,
        start=np.zeros(N_OFFSETS) if prior_offsets is None else np.asarray(prior_offsets, float),
        outlier_threshold=(options or SolveOptions()).outlier_threshold,
    )
    base = solve(setup, samples, noise=noise, prior_offsets=prior_offsets, options=options)
    if model == "auto":
        return _chosen_by_data(task, base)
    result = _offsets_result(task, base) if model == "offsets" else task.solved(model)[1]
    assert result.model is not None
    return replace(result, model=replace(result.model, chosen_by="requested"))


@dataclass(frozen=True, eq=False, kw_only=True)
class _Task:
    """What one :func:`solve_model` call solves with, shared by its levels."""

    setup: CellSetup
    samples: ContactSamples
    noise: NoiseModel | None
    prior: Prior
    workspace: np.ndarray  # (k, 6) the configurations of the predicted TCP error
    bound: float  # the largest predicted TCP error the verdict accepts [m]
    start: np.ndarray  # (6,) the offsets in use [rad]
    outlier_threshold: float

    def solved(self, name: str) -> tuple[ModelFit, CalibrationResult]:
        """Return level ``name``'s MAP fit and its result, diagnosed and judged."""
        fit = fit_level(
            self.setup,
            self.samples,
            level(self.setup.robot, name, self.prior),
            noise=self.noise,
            start_offsets=self.start,
            outlier_threshold=self.outlier_threshold,
        )
        return fit, _level_result(self, fit)


def _chosen_by_data(task: _Task, base: CalibrationResult) -> CalibrationResult:
    """Return the level the contacts choose, with every level's score in its estimate.

    A larger level must predict unseen contacts better (held out), and then
    either the smaller one does not fit its own contacts (its residuals fail
    the chi-square test: its covariance, and so its predicted TCP error, is no
    measure of anything), or the larger one predicts the working volume better
    (lower predicted TCP error): held-out contacts lie on the plates and cannot
    see a model that explains them with the wrong parameters.
    """
    judged_by = task.noise or NoiseModel(q_std=0.0, p_std=max(base.sigma_scale, 1e-7))
    offsets_fit = fit_level(
        task.setup,
        task.samples,
        level(task.setup.robot, "offsets", task.prior),
        noise=judged_by,
        start_offsets=task.start,
    )
    scores = score_levels(
        task.setup,
        task.samples,
        noise=judged_by,
        start_offsets=task.start,
        prior=task.prior,
        inliers=offsets_fit.inliers,
        variance=offsets_fit.variance,
    )
    best = _offsets_result(task, base)
    assert best.model is not None
    best_score, predicted = scores[0], {"offsets": best.model.tcp_error_predicted_m}
    best_fits = _fits_its_noise(base.sigma_scale, int(base.inliers.sum()) - _free(base))
    for candidate in scores[1:]:
        if not held_out_better(candidate, best_score):
            continue
        fit, result = task.solved(candidate.level)
        assert result.model is not None
        predicted[candidate.level] = result.model.tcp_error_predicted_m
        if not best_fits or result.model.tcp_error_predicted_m < predicted[best.model.level]:
            best, best_score = result, candidate
            best_fits = _fits_its_noise(fit.sigma_scale, fit.dof)
    scores = tuple(
        replace(score, tcp_error_predicted_m=predicted.get(score.level, float("nan")))
        for score in scores
    )
    assert best.model is not None
    return replace(best, model=replace(best.model, scores=scores))


def _fits_its_noise(sigma_scale: float, dof: float) -> bool:
    """Return True when residuals of this scale pass the verdict's chi-square test."""
    if not (dof >= 1 and np.isfinite(sigma_scale)):
        return False
    return sigma_scale <= chi2_scale_limit(max(round(dof), 1))


def _free(result: CalibrationResult) -> int:
    """Return the offsets solve's free parameters: identified offsets, 3 per estimated plate."""
    return int(result.identifiable.sum()) + PLANE_PARAMS * sum(p.estimated for p in result.planes)


def _offsets_result(task: _Task, base: CalibrationResult) -> CalibrationResult:
    """Return the offsets solve with its model estimate and the coverage judged."""
    setup, prior = task.setup, task.prior
    covariance = np.zeros((N_THETA, N_THETA))
    offsets_cov = base.covariance.copy()
    unseen = np.flatnonzero(~base.identifiable)
    offsets_cov[unseen, unseen] = prior.offset_rad**2
    covariance[:N_OFFSETS, :N_OFFSETS] = offsets_cov
    _, jac = tcp_position_jacobian(
        setup.robot, task.workspace + base.offsets, setup.probe.tcp_in_flange
    )
    per_config = np.sqrt(np.einsum("nij,jk,nik->n", jac, offsets_cov, jac))
    names = tuple(f"joint {j + 1} offset" for j in range(N_OFFSETS))
    held = tuple(names[j] for j in unseen)
    predicted = float(np.sqrt(np.mean(per_config**2)))
    estimate = ModelEstimate(
        level="offsets",
        frame_errors=np.zeros((N_PLACEMENTS, TWIST)),
        covariance=covariance,
        prior_std=prior.theta_std(),
        identified=tuple(names[j] for j in np.flatnonzero(base.identifiable)),
        held_by_prior=held,
        tcp_error_predicted_m=predicted,
        tcp_error_predicted_max_m=float(per_config.max()),
    )
    reasons = base.verdict.reasons
    coverage = tcp_coverage_reason(predicted, task.bound, held)
    if coverage:
        reasons = (*reasons, coverage)
    return replace(base, model=estimate, verdict=Verdict(ok=not reasons, reasons=reasons))


def _level_result(task: _Task, fit: ModelFit) -> CalibrationResult:
    """Return a MAP level's fit as a result, diagnosed and judged like the offsets solve."""
    setup, samples = task.setup, task.samples
    theta_cov = fit.theta_covariance()
    offsets_cov = theta_cov[:N_OFFSETS, :N_OFFSETS]
    free = np.array([name in fit.identified_names for name in fit.level.names[:N_OFFSETS]])
    std = np.where(free, np.sqrt(np.maximum(np.diag(offsets_cov), 0.0)), np.nan)
    repeats = find_repeats(samples.plate_index, samples.q_read)
    observability = _observability(fit, setup, samples, free)
    predicted, worst = tcp_error_prediction(fit, setup, task.workspace)
    residual_rms = float(np.sqrt(np.mean(fit.residuals[fit.inliers] ** 2)))
    verdict = _judged(task, fit, repeats, observability.o3, std, free, residual_rms, predicted)
    estimate = ModelEstimate(
        level=fit.level.name,
        frame_errors=fit.frame_errors,
        covariance=theta_cov,
        prior_std=task.prior.theta_std(),
        identified=fit.identified_names,
        held_by_prior=fit.held_by_prior,
        tcp_error_predicted_m=predicted,
        tcp_error_predicted_max_m=worst,
    )
    return CalibrationResult(
        offsets=fit.offsets,
        std=std,
        covariance=np.where(np.outer(free, free), offsets_cov, 0.0),
        identifiable=free,
        reasons=tuple(
            f"joint {j + 1}: the contacts do not see its offset; the prior holds it at "
            f"{fit.offsets[j]:.4g} rad (std {task.prior.offset_rad:g} rad)"
            for j in np.flatnonzero(~free)
        ),
        observability=observability,
        residuals=fit.residuals,
        inliers=fit.inliers,
        residual_rms_m=residual_rms,
        sigma_scale=fit.sigma_scale,
        iterations=fit.iterations,
        converged=fit.converged,
        distinct_poses=repeats.n_poses,
        planes=_planes(fit, setup, samples),
        verdict=verdict,
        model=estimate,
    )


def _observability(
    fit: ModelFit, setup: CellSetup, samples: ContactSamples, free: np.ndarray
) -> Observability:
    """Return Lind's O3 and the other indices on the offsets (and planes) at the identified arm."""
    problem = Problem.build(replace(setup, robot=fit.model(setup.robot)), samples)
    _, jac, _ = problem.evaluate(fit.offsets, fit.planes)
    weights = 1.0 / fit.variance
    return indices(jac[fit.inliers], free, weights[fit.inliers])


def _judged(
    task: _Task,
    fit: ModelFit,
    repeats: Repeats,
    o3: float,
    std: np.ndarray,
    free: np.ndarray,
    residual_rms: float,
    predicted: float,
) -> Verdict:
    """Return the verdict on a MAP level's fit: the offsets solve's, and its plausibility."""
    n_inliers = int(fit.inliers.sum())
    verdict = judge(
        converged=fit.converged,
        stop=fit.stop,
        n_rows=len(task.samples),
        n_inliers=n_inliers,
        inlier_poses=repeats.n_poses_in(fit.inliers),
        n_free=int(np.ceil(n_inliers - fit.dof)),
        o3=o3,
        std=std,
        identifiable=free,
        noise_known=task.noise is not None,
        sigma_scale=fit.sigma_scale,
        residual_rms_m=residual_rms,
        copies=repeats.copies,
    )
    extra = (tcp_coverage_reason(predicted, task.bound, fit.held_by_prior), _implausible(fit))
    reasons = (*verdict.reasons, *(reason for reason in extra if reason))
    return Verdict(ok=not reasons, reasons=reasons)


# A placement error this many prior std from the nominal model is not a real
# arm's: a plate out of place, a wrong probe or a wrong robot model that the
# larger level absorbs (a plate 2 cm off moves the base 2 cm along its normal
# and fits the contacts to 0.7 mm). Gaussian odds of one such parameter among
# 42: 2.4e-5.
MAX_PRIOR_Z = 5.0


def _implausible(fit: ModelFit) -> str | None:
    """Return why the fit's placement errors are beyond any real arm's, or None."""
    beyond = ~fit.level.is_offsets()
    z = np.abs(fit.phi - fit.phi0) / fit.level.prior_std
    z = np.where(beyond, z, 0.0)
    worst = int(np.argmax(z))
    if z[worst] <= MAX_PRIOR_Z:
        return None
    names = [n for n, big in zip(fit.level.names, z > MAX_PRIOR_Z, strict=True) if big]
    return (
        f"{fit.level.names[worst]} moved {fit.phi[worst] - fit.phi0[worst]:.3g} (m or rad), "
        f"{z[worst]:.3g} times its prior std {fit.level.prior_std[worst]:g}; "
        f"{len(names)} parameter(s) beyond {MAX_PRIOR_Z:g} std ({', '.join(names[:LISTED])}): "
        "no real arm is that far from its nominal model; the setup (a plate's pose, the "
        "probe, the robot model) more likely does not fit the contacts"
    )


LISTED = 4


def _planes(fit: ModelFit, setup: CellSetup, samples: ContactSamples) -> tuple[PlaneEstimate, ...]:
    out = []
    for k, plate in enumerate(setup.plates):
        on = (samples.plate_index == k) & fit.inliers
        std = None
        if k in fit.estimated_planes:
            slot = PLANE_PARAMS * fit.estimated_planes.index(k)
            std = fit.plane_std[slot : slot + PLANE_PARAMS]
        out.append(
            PlaneEstimate(
                name=plate.name,
                normal=fit.planes.normals[k],
                height=float(fit.planes.heights[k]),
                estimated=k in fit.estimated_planes,
                contacts=int(on.sum()),
                residual_rms_m=float(np.sqrt(np.mean(fit.residuals[on] ** 2))) if on.any() else 0.0,
                std=std,
            )
        )
    return tuple(out)
