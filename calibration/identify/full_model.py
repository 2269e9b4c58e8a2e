"""Identify the arm's kinematic model at a level beyond the offsets: MAP Gauss-Newton.

The same stacked plane equations as the offsets solve (Lind 2012), with more
unknowns: a level's parameters ``phi`` (``calibration.identify.levels``), the
poses of the estimated plates, and pseudo-observations of every known
distance between two plates (a gauge's length: the only thing that fixes the
arm's scale). The cost is maximum a posteriori::

    sum_i w_i r_i^2  +  sum_j ((phi_j - phi0_j) / s_j)^2  +  sum_d (e_d / std_d)^2

with ``w_i = 1 / variance_i`` from the noise model and ``s_j`` the prior std
of parameter j. Directions the contacts see are set by the contacts; the
others stay at the prior, and the covariance says so. The phases are those of
the offsets solve: a robust phase (Cauchy-weighted, scale from the MAD, never
below the noise model), then plain weights on the inliers, Levenberg-Marquardt
damping whenever a step does not reduce the cost.

The identified set: a column-pivoted QR of the regressor scaled by the noise
(rows) and the prior (columns) at the solution. A pivot above 1 is a
direction the contacts know better than the prior; the rest are held by the
prior and named (:attr:`ModelFit.held_by_prior`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from calibration.errors import InsufficientSamples, PoorObservability
from calibration.identify.least_squares import classify, robust_scale, robust_weights
from calibration.identify.levels import Level, split_theta
from calibration.identify.noise import QUANTISATION_NOISE, NoiseModel
from calibration.identify.observability import RANK_TOLERANCE
from calibration.identify.problem import PLANE_PARAMS, Planes, estimated_plates
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.frames import with_frame_errors
from calibration.models.kinematics import (
    placement_frames,
    point_along_normals_twist_rows,
)
from calibration.models.robots import N_JOINTS, RobotModel

ROBUST_ITERATIONS = 8  # nonlinear IRLS rounds before the inliers are classified
DAMPING_START = 1e-6
DAMPING_FACTOR = 10.0
DAMPING_GIVE_UP = 1e8
PARALLEL_STD_RAD = 1e-5  # a gauge's two faces: parallel to 1 um over 100 mm
NOISE_START_M = 1e-5  # without a noise model: the first guess of the contact noise ...
NOISE_ROUNDS = 3  # ... refitted this many times with the residuals' own scale
MIN_NOISE_M = 1e-7  # an exact fit does not make the contacts exact


@dataclass(frozen=True, eq=False, kw_only=True)
class ModelFit:
    """A level's solution: parameters, planes, residuals and the posterior covariance.

    ``covariance`` (m, m) is that of the level's parameters after the
    contacts, the prior included, scaled by the residual scale where the
    residuals are larger than the noise model (never smaller).
    """

    level: Level
    phi: np.ndarray  # (m,)
    phi0: np.ndarray  # (m,) the prior's centre
    theta: np.ndarray  # (48,) offsets [rad], then the frame errors [m, rad]
    planes: Planes
    estimated_planes: tuple[int, ...]
    residuals: np.ndarray  # (n,) [m]
    variance: np.ndarray  # (n,) [m^2] each contact's noise variance
    inliers: np.ndarray  # (n,) bool
    covariance: np.ndarray  # (m, m)
    plane_std: np.ndarray  # (3 k,) tilt u, tilt v [rad], height [m] per estimated plate
    jac: np.ndarray  # (n, m + 3 k) at the solution: the level's columns, then the planes'
    sigma_scale: float
    dof: float  # inliers minus the effective number of parameters the contacts fit
    identified: np.ndarray  # (m,) bool: the contacts know it better than the prior
    converged: bool
    iterations: int
    stop: str

    @property
    def offsets(self) -> np.ndarray:
        """Return the joint offsets (6,) [rad]."""
        return self.theta[:N_JOINTS].copy()

    @property
    def frame_errors(self) -> np.ndarray:
        """Return the placement errors (7, 6) [m, rad]."""
        return split_theta(self.theta)[1]

    @property
    def identified_names(self) -> tuple[str, ...]:
        """Return the names of the parameters the contacts identify."""
        return tuple(n for n, ok in zip(self.level.names, self.identified, strict=True) if ok)

    @property
    def held_by_prior(self) -> tuple[str, ...]:
        """Return the names of the parameters the prior holds (not the contacts)."""
        return tuple(n for n, ok in zip(self.level.names, self.identified, strict=True) if not ok)

    def model(self, nominal: RobotModel) -> RobotModel:
        """Return the identified model: ``nominal`` with the placement errors (offsets apart)."""
        return with_frame_errors(nominal, self.frame_errors)

    def theta_covariance(self) -> np.ndarray:
        """Return the covariance of ``theta`` (48, 48) implied by the level's."""
        basis = self.level.basis
        return basis @ self.covariance @ basis.T


@dataclass(frozen=True, eq=False)
class MapState:
    """A point of the MAP iteration: parameters, planes and everything evaluated there."""

    phi: np.ndarray
    planes: Planes
    res: np.ndarray  # (n,)
    jac: np.ndarray  # (n, m + 3 k)
    variance: np.ndarray
    pseudo_res: np.ndarray  # (d,) known distances, already divided by their std
    pseudo_jac: np.ndarray  # (d, m + 3 k)


class MapProblem:
    """The residuals of a level's MAP problem and their Jacobian."""

    def __init__(
        self,
        setup: CellSetup,
        samples: ContactSamples,
        level: Level,
        noise: NoiseModel | None,
        phi0: np.ndarray,
    ) -> None:
        self.setup, self.samples, self.level, self.noise = setup, samples, level, noise
        self.phi0 = phi0
        self.estimated = estimated_plates(setup, samples.plate_index)
        self.n_params = level.size + PLANE_PARAMS * len(self.estimated)
        self.axes = setup.robot.joint_axes / np.linalg.norm(setup.robot.joint_axes, axis=1)[:, None]
        self.distances = tuple(
            d for d in setup.distances if d.first in self.estimated or d.second in self.estimated
        )

    def theta(self, phi: np.ndarray) -> np.ndarray:
        """Return the full parameter vector (48,) of the level's parameters ``phi``."""
        return self.level.basis @ phi

    def theta_rows(self, frame_errors: np.ndarray, q_model: np.ndarray, normals: np.ndarray):
        """Return the TCPs (n, 3) and ``normal . dTCP/dtheta`` (n, 48), these errors applied."""
        frames = placement_frames(self.setup.robot, q_model, frame_errors)
        tcp_flange = self.setup.probe.tcp_in_flange
        tcp = frames[:, -1, :3, :3] @ tcp_flange + frames[:, -1, :3, 3]
        twist = point_along_normals_twist_rows(frames, tcp, normals)  # (n, 7, 6)
        offsets = np.einsum("nkc,kc->nk", twist[:, :N_JOINTS, 3:], self.axes)
        return tcp, np.concatenate([offsets, twist.reshape(len(tcp), -1)], axis=1)

    def tcp_rows(
        self, frame_errors: np.ndarray, offsets: np.ndarray, configurations: np.ndarray
    ) -> np.ndarray:
        """Return the TCP's derivative by the level's parameters at ``configurations``, (k, 3, m).

        The arm with these placement errors, at ``configurations + offsets``
        [rad]; base frame: the rows of the MAP problem along the base axes.
        """
        k = len(configurations)
        axes = np.tile(np.eye(3), (k, 1))  # row 3 i + c: configuration i along base axis c
        q = np.repeat(configurations + offsets, 3, axis=0)
        _, rows = self.theta_rows(frame_errors, q, axes)
        return (rows @ self.level.basis).reshape(k, 3, self.level.size)

    def evaluate(self, phi: np.ndarray, planes: Planes) -> MapState:
        """Return the residuals, rows and variances at ``phi`` and ``planes``."""
        offsets, frame = split_theta(self.theta(phi))
        idx = self.samples.plate_index
        normals = planes.normals[idx]
        tcp, rows = self.theta_rows(frame, self.samples.q_read + offsets, normals)
        res = np.einsum("ij,ij->i", normals, tcp) - planes.heights[idx]
        jac = np.zeros((len(idx), self.n_params))
        jac[:, : self.level.size] = rows @ self.level.basis
        u, v = planes.tangent_axes()
        for slot, plane in enumerate(self.estimated):
            on = idx == plane
            col = self.level.size + PLANE_PARAMS * slot
            jac[on, col] = tcp[on] @ u[plane]
            jac[on, col + 1] = tcp[on] @ v[plane]
            jac[on, col + 2] = -1.0
        if self.noise is None:
            variance = np.ones(len(idx))
        else:
            variance = self.noise.variances(rows[:, :N_JOINTS])
        pseudo_res, pseudo_jac = self._distances(planes)
        return MapState(phi, planes, res, jac, variance, pseudo_res, pseudo_jac)

    def _distances(self, planes: Planes) -> tuple[np.ndarray, np.ndarray]:
        """Return the known distances' pseudo-residuals (std-normalised) and their rows."""
        res, rows = [], []
        u, v = planes.tangent_axes()
        for d in self.distances:
            row = np.zeros(self.n_params)
            for plane, sign in ((d.second, 1.0), (d.first, -1.0)):
                if plane in self.estimated:
                    row[self.level.size + PLANE_PARAMS * self.estimated.index(plane) + 2] = sign
            res.append((planes.heights[d.second] - planes.heights[d.first] - d.distance) / d.std)
            rows.append(row / d.std)
            # The two faces are parallel: their normals' difference along the first's axes.
            diff = planes.normals[d.second] - planes.normals[d.first]
            for axis, offset in ((u[d.first], 0), (v[d.first], 1)):
                row = np.zeros(self.n_params)
                for plane, sign in ((d.second, 1.0), (d.first, -1.0)):
                    if plane in self.estimated:
                        col = self.level.size + PLANE_PARAMS * self.estimated.index(plane)
                        row[col + offset] = sign
                res.append(float(diff @ axis) / PARALLEL_STD_RAD)
                rows.append(row / PARALLEL_STD_RAD)
        if not res:
            return np.zeros(0), np.zeros((0, self.n_params))
        return np.array(res), np.array(rows)

    def moved(self, at: MapState, delta: np.ndarray) -> MapState:
        """Return the state after the step ``delta`` (level parameters, then plane parameters)."""
        m = self.level.size
        planes = at.planes
        for slot, plane in enumerate(self.estimated):
            col = m + PLANE_PARAMS * slot
            planes = planes.moved(plane, delta[col], delta[col + 1], delta[col + 2])
        return self.evaluate(at.phi + delta[:m], planes)

    def prior_precision(self) -> np.ndarray:
        """Return the prior's precision per unknown (zero for the plane parameters)."""
        precision = np.zeros(self.n_params)
        precision[: self.level.size] = 1.0 / self.level.prior_std**2
        return precision

    def cost(self, at: MapState, weights: np.ndarray) -> float:
        """Return the MAP cost: weighted residuals, the prior's and the known distances' terms."""
        prior = (at.phi - self.phi0) / self.level.prior_std
        return float(np.sum(weights * at.res**2) + np.sum(prior**2) + np.sum(at.pseudo_res**2))

    def step(
        self, at: MapState, weights: np.ndarray, damping: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return the MAP Gauss-Newton step and the undamped normal matrix."""
        jw = at.jac * weights[:, None]
        normal = at.jac.T @ jw + at.pseudo_jac.T @ at.pseudo_jac
        precision = self.prior_precision()
        normal[np.diag_indices_from(normal)] += precision
        gradient = jw.T @ at.res + at.pseudo_jac.T @ at.pseudo_res
        gradient[: self.level.size] += precision[: self.level.size] * (at.phi - self.phi0)
        damped = normal + damping * np.diag(np.diag(normal)) if damping else normal
        return np.linalg.solve(damped, -gradient), normal


def fit_level(
    setup: CellSetup,
    samples: ContactSamples,
    level: Level,
    *,
    noise: NoiseModel | None,
    start_offsets: np.ndarray,
    outlier_threshold: float = 3.5,
    max_iterations: int = 50,
    step_tolerance: float = 1e-11,
    relative_step_tolerance: float = 1e-3,
) -> ModelFit:
    """Return the MAP solution of ``level`` from ``samples``, started at ``start_offsets``.

    The prior is centred on ``start_offsets`` (6,) [rad] (the offsets in use)
    and the nominal geometry. Without a noise model every contact has the
    noise std the residuals show (estimated once, never below the reading's
    rounding), so that the prior and the contacts are weighed in the same unit.

    Raises
    ------
    InsufficientSamples
        Fewer inliers than the parameters the contacts must set alone (the
        estimated plates' poses: they have no prior).
    PoorObservability
        The normal matrix is singular (a plate's pose without contacts that
        fix it).
    """
    phi0 = np.zeros(level.size)
    phi0[level.is_offsets()] = np.asarray(start_offsets, float)

    def run(model: NoiseModel) -> ModelFit:
        return _fit(
            MapProblem(setup, samples, level, model, phi0),
            outlier_threshold=outlier_threshold,
            max_iterations=max_iterations,
            step_tolerance=step_tolerance,
            relative_step_tolerance=relative_step_tolerance,
        )

    if noise is not None:
        return run(noise)
    # No noise model: the contacts' own scale, found by refitting with it.
    p_std = NOISE_START_M
    for _ in range(NOISE_ROUNDS):
        guess = NoiseModel(q_std=QUANTISATION_NOISE.q_std, p_std=p_std)
        fit = run(guess)
        inlying = fit.residuals[fit.inliers]
        p_std = max(float(np.sqrt(np.sum(inlying**2) / max(fit.dof, 1.0))), MIN_NOISE_M)
    return fit


def _fit(
    problem: MapProblem,
    *,
    outlier_threshold: float,
    max_iterations: int,
    step_tolerance: float,
    relative_step_tolerance: float,
) -> ModelFit:
    at = problem.evaluate(problem.phi0.copy(), Planes.from_setup(problem.setup))
    n = len(problem.samples)
    free_planes = PLANE_PARAMS * len(problem.estimated)
    if n <= free_planes:
        raise InsufficientSamples(n, free_planes, "the estimated plates' poses need more contacts")
    # 1. Robust phase: Cauchy weights from the normalised residuals.
    try:
        for _ in range(ROBUST_ITERATIONS):
            z = at.res / np.sqrt(at.variance)
            weights = robust_weights(z / robust_scale(z, True), "cauchy") / at.variance
            delta, _ = problem.step(at, weights, 0.0)
            candidate = problem.moved(at, delta)
            if problem.cost(candidate, weights) <= problem.cost(at, weights):
                at = candidate
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(0.0, RANK_TOLERANCE, "singular normal matrix") from exc
    inliers = classify(at.res, at.variance, True, outlier_threshold)
    # 2. Gauss-Newton (Levenberg-Marquardt when needed) on the inliers.
    damping, converged, stop, iterations = 0.0, False, "", 0
    for iteration in range(1, max_iterations + 1):
        iterations = iteration
        weights = np.where(inliers, 1.0 / at.variance, 0.0)
        try:
            delta, normal = problem.step(at, weights, damping)
            std = np.sqrt(np.maximum(np.diag(np.linalg.inv(normal)), 0.0))
        except np.linalg.LinAlgError as exc:
            raise PoorObservability(0.0, RANK_TOLERANCE, "singular normal matrix") from exc
        if not damping and np.all(
            np.abs(delta) <= np.maximum(step_tolerance, relative_step_tolerance * std)
        ):
            again = classify(at.res, at.variance, True, outlier_threshold)
            if np.array_equal(again, inliers):
                converged, stop = True, "converged"
                break
            inliers = again
            continue
        candidate = problem.moved(at, delta)
        if not problem.cost(candidate, weights) <= problem.cost(at, weights) * (1 + 1e-12) + 1e-30:
            damping = max(DAMPING_START, damping * DAMPING_FACTOR)
            if damping > DAMPING_GIVE_UP:
                stop = f"no step reduced the cost (damping above {DAMPING_GIVE_UP:g})"
                break
            continue
        damping = damping / DAMPING_FACTOR if damping > DAMPING_START else 0.0
        at = candidate
    else:
        stop = f"the iteration limit of {max_iterations} was reached"
    return _finished(problem, at, inliers, converged, iterations, stop)


def _finished(
    problem: MapProblem,
    at: MapState,
    inliers: np.ndarray,
    converged: bool,
    iterations: int,
    stop: str,
) -> ModelFit:
    m = problem.level.size
    weights = np.where(inliers, 1.0 / at.variance, 0.0)
    jw = at.jac * weights[:, None]
    data = at.jac.T @ jw + at.pseudo_jac.T @ at.pseudo_jac
    normal = data.copy()
    normal[np.diag_indices_from(normal)] += problem.prior_precision()
    try:
        inverse = np.linalg.inv(normal)
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(
            0.0, RANK_TOLERANCE, "singular normal matrix at the solution"
        ) from exc
    # Effective parameters the contacts fit: the trace of the hat matrix.
    dof = float(inliers.sum()) - float(np.trace(inverse @ data))
    chi2 = float(np.sum(weights * at.res**2))
    sigma_scale = float(np.sqrt(chi2 / dof)) if dof > 0 else float("nan")
    inflate = max(sigma_scale, 1.0) if np.isfinite(sigma_scale) else 1.0
    covariance = inverse[:m, :m] * inflate**2
    identified = identified_parameters(
        problem.level, at.jac[inliers], at.variance[inliers], at.pseudo_jac
    )
    return ModelFit(
        level=problem.level,
        phi=at.phi,
        phi0=problem.phi0,
        theta=problem.theta(at.phi),
        planes=at.planes,
        estimated_planes=problem.estimated,
        residuals=at.res,
        variance=at.variance,
        inliers=inliers,
        covariance=covariance,
        plane_std=np.sqrt(np.maximum(np.diag(inverse)[m:], 0.0)) * inflate,
        jac=at.jac,
        sigma_scale=sigma_scale,
        dof=dof,
        identified=identified,
        converged=converged,
        iterations=iterations,
        stop=stop,
    )


def identified_parameters(
    level: Level, jac: np.ndarray, variance: np.ndarray, pseudo_jac: np.ndarray
) -> np.ndarray:
    """Return a bool per level parameter (m,): the contacts know it better than the prior.

    A column-pivoted QR of the regressor in units of each row's noise std and
    each parameter's prior std, the known distances' rows (already in their
    std's units) stacked under the contacts', and the estimated plates'
    columns projected out (what a plate's own pose explains tells nothing of
    the arm). A pivot above 1 carries more information than the prior about
    that parameter, given those chosen before it.

    Parameters
    ----------
    jac : ndarray, shape (n, m + 3 k)
        The contacts' rows: the level's columns, then the estimated plates'.
    variance : ndarray, shape (n,)
        Each contact's noise variance [m^2].
    pseudo_jac : ndarray, shape (d, m + 3 k)
        The known distances' rows.
    """
    m = level.size
    whitened = np.vstack([jac / np.sqrt(variance)[:, None], pseudo_jac])
    arm = whitened[:, :m] * level.prior_std
    planes = whitened[:, m:]
    if planes.shape[1]:
        u, s, _ = np.linalg.svd(planes, full_matrices=False)
        basis = u[:, s > RANK_TOLERANCE * max(float(s.max(initial=0.0)), 1e-300)]
        arm = arm - basis @ (basis.T @ arm)
    _, r, pivots = scipy.linalg.qr(arm, mode="economic", pivoting=True)
    diagonal = np.abs(np.diag(r))
    identified = np.zeros(m, dtype=bool)
    identified[pivots[: len(diagonal)][diagonal > 1.0]] = True
    return identified


def tcp_error_prediction(
    fit: ModelFit, setup: CellSetup, configurations: np.ndarray
) -> tuple[float, float]:
    """Return the predicted TCP error RMS and max [m] over ``configurations`` (k, 6).

    From the level's posterior covariance, the directions the prior holds
    included: at each configuration ``sqrt(trace(T C T^T))`` with ``T`` the
    TCP's derivative with respect to the level's parameters.
    """
    offsets, frame_errors = split_theta(fit.theta)
    empty = ContactSamples(plate_index=np.zeros(0, dtype=int), q_read=np.zeros((0, N_JOINTS)))
    problem = MapProblem(setup, empty, fit.level, None, fit.phi0)
    jac = problem.tcp_rows(frame_errors, offsets, np.asarray(configurations, float))
    per_config = np.sqrt(np.einsum("nij,jk,nik->n", jac, fit.covariance, jac))
    return float(np.sqrt(np.mean(per_config**2))), float(per_config.max())
