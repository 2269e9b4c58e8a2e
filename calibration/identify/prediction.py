"""A model level's posterior at given poses, predicted before any contact is made.

What a calibration of ``level`` from contacts at these poses would know, to
first order at the nominal model: the MAP information of
:mod:`calibration.identify.full_model`, ``J^T W J + D^T D + P^-1``, with the
level's parameters, three per estimated plate (tilt u, tilt v [rad], height
[m]: nuisance parameters without a prior) and the known distances' rows ``D``.
The rows are those of the MAP solve itself (``full_model.MapProblem`` evaluated
at the nominal model with the prior's centre at zero), so the prediction and
the fit cannot drift apart.

From it:

- the posterior covariance of the level's parameters, the estimated plates
  marginalised out;
- the identified set, by the fit's own rule (``full_model.identified_parameters``: a
  column-pivoted QR of the regressor in units of each row's noise std and each
  column's prior std, a pivot above 1 being a direction the contacts know
  better than the prior), applied to the regressor with the estimated plates'
  columns projected out and the known distances' rows stacked under it, so
  that what a plate's own pose or a gauge's length decides counts as what it
  is;
- the predicted TCP error over the working volume, RMS and max of
  ``sqrt(trace(T C T^T))`` with ``T`` the TCP's derivative with respect to the
  level's parameters (the formula of ``full_model.tcp_error_prediction``);
  :func:`tcp_weight` gives it as ``sqrt(trace(A C))``, the form the pose design
  minimises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import InputError, PoorObservability
from calibration.identify.full_model import MapProblem, identified_parameters
from calibration.identify.kinematic import working_volume
from calibration.identify.levels import Level
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import RANK_TOLERANCE, scale_columns
from calibration.identify.problem import PLANE_PARAMS, Planes
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.frames import N_PLACEMENTS, TWIST


@dataclass(frozen=True, eq=False, kw_only=True)
class MapRows:
    """The linearised MAP problem of a level at the nominal model, for contacts at given poses.

    Columns: the level's ``m`` parameters, then three per estimated plate
    (tilt u, tilt v [rad], height [m]), in the order of ``estimated_planes``.

    Attributes
    ----------
    level : Level
    plate_index : ndarray, shape (n_poses,), int
    estimated_planes : tuple of int
        Plates with ``estimate = true`` and at least one of these contacts.
    jac : ndarray, shape (n_poses, m + 3 k)
        Derivative of each contact's residual [m per unit].
    variance : ndarray, shape (n_poses,)
        Each contact's residual variance under the noise model [m^2].
    pseudo_jac : ndarray, shape (n_distances, m + 3 k)
        The known distances' rows (a length and the faces' parallelism), each
        divided by its std: constant, whichever poses are chosen.
    prior_precision : ndarray, shape (m + 3 k,)
        ``1 / prior_std^2`` of the level's parameters, 0 for the planes'.
    """

    level: Level
    plate_index: np.ndarray
    estimated_planes: tuple[int, ...]
    jac: np.ndarray
    variance: np.ndarray
    pseudo_jac: np.ndarray
    prior_precision: np.ndarray

    @property
    def n_params(self) -> int:
        """Return the number of columns: the level's parameters and the planes'."""
        return self.jac.shape[1]

    def information(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Return the MAP information (p, p) of the contacts ``rows`` (all when None).

        ``J^T W J`` of those contacts, plus the known distances' ``D^T D`` and
        the prior's precision on the diagonal.
        """
        jac = self.jac if rows is None else self.jac[rows]
        weights = 1.0 / (self.variance if rows is None else self.variance[rows])
        info = (jac * weights[:, None]).T @ jac + self.pseudo_jac.T @ self.pseudo_jac
        info[np.diag_indices_from(info)] += self.prior_precision
        return info


def map_rows(
    setup: CellSetup,
    level: Level,
    plate_index: np.ndarray,
    q_model: np.ndarray,
    noise: NoiseModel,
) -> MapRows:
    """Return the MAP problem's rows of contacts at these poses, at the nominal model.

    Parameters
    ----------
    plate_index : ndarray, shape (n_poses,), int
        The plate each contact touches (indices into ``setup.plates``).
    q_model : ndarray, shape (n_poses, 6)
        Model joint angles at contact [rad] (the poses stand in for readings).

    Raises
    ------
    InputError
        ``plate_index`` and ``q_model`` of different lengths, ``q_model`` not
        (n_poses, 6), or a plate index that is not one of the setup's plates.
    """
    plate_index = np.asarray(plate_index)
    q_model = np.asarray(q_model, dtype=float)
    if q_model.ndim != 2 or q_model.shape[1] != 6:
        raise InputError("poses", f"joint angles must have shape (n_poses, 6), got {q_model.shape}")
    if plate_index.shape != (len(q_model),):
        raise InputError(
            "poses",
            f"plate_index must have shape ({len(q_model)},) like the poses, "
            f"got {plate_index.shape}",
        )
    if len(plate_index) and not (
        np.issubdtype(plate_index.dtype, np.integer)
        and 0 <= plate_index.min()
        and plate_index.max() < len(setup.plates)
    ):
        raise InputError(
            "poses", f"plate_index must hold plate indices 0..{len(setup.plates) - 1} of the setup"
        )
    samples = ContactSamples(plate_index=plate_index, q_read=q_model)
    problem = MapProblem(setup, samples, level, noise, np.zeros(level.size))
    state = problem.evaluate(np.zeros(level.size), Planes.from_setup(setup))
    return MapRows(
        level=level,
        plate_index=plate_index,
        estimated_planes=problem.estimated,
        jac=state.jac,
        variance=state.variance,
        pseudo_jac=state.pseudo_jac,
        prior_precision=problem.prior_precision(),
    )


def tcp_jacobian(setup: CellSetup, level: Level, configurations: np.ndarray) -> np.ndarray:
    """Return the TCP's derivative with respect to the level's parameters, shape (k, 3, m).

    At the nominal model (zero offsets, no placement errors), base frame
    [m per unit of each parameter]; the rows of the MAP problem along the
    base axes.

    Parameters
    ----------
    configurations : ndarray, shape (k, 6)
        Joint angles [rad], e.g. :func:`calibration.identify.kinematic.working_volume`.
    """
    configurations = np.asarray(configurations, dtype=float)
    if configurations.ndim != 2 or configurations.shape[1] != 6:
        raise InputError(
            "workspace", f"configurations must have shape (k, 6), got {configurations.shape}"
        )
    samples = ContactSamples(plate_index=np.zeros(0, dtype=int), q_read=np.zeros((0, 6)))
    problem = MapProblem(setup, samples, level, None, np.zeros(level.size))
    return problem.tcp_rows(np.zeros((N_PLACEMENTS, TWIST)), np.zeros(6), configurations)


def tcp_weight(setup: CellSetup, level: Level, configurations: np.ndarray) -> np.ndarray:
    """Return ``A = mean_k T_k^T T_k`` (m, m): the RMS TCP error is ``sqrt(trace(A C))``.

    ``T_k`` is :func:`tcp_jacobian` at configuration k (k, 6) [rad]; ``C`` a
    covariance of the level's parameters.
    """
    jac = tcp_jacobian(setup, level, configurations)
    return np.einsum("kim,kin->mn", jac, jac) / len(jac)


@dataclass(frozen=True, eq=False, kw_only=True)
class PosteriorPrediction:
    """A level's predicted posterior from contacts at given poses (no contact made).

    Attributes
    ----------
    level : Level
    n_contacts : int
    estimated_planes : tuple of int
    information : ndarray, shape (m + 3 k, m + 3 k)
        The MAP information, prior and known distances included.
    covariance : ndarray, shape (m, m)
        The level's parameters' posterior covariance, the estimated plates'
        poses marginalised out [rad^2, m^2, m rad].
    plane_std : ndarray, shape (3 k,)
        The estimated plates' tilt u, tilt v [rad] and height [m] std.
    identified : ndarray, shape (m,), bool
        The contacts know the parameter better than the prior (pivoted QR).
    tcp_error_m, tcp_error_max_m : float
        The predicted TCP error over the working volume, RMS and max [m].
    """

    level: Level
    n_contacts: int
    estimated_planes: tuple[int, ...]
    information: np.ndarray
    covariance: np.ndarray
    plane_std: np.ndarray
    identified: np.ndarray
    tcp_error_m: float
    tcp_error_max_m: float

    @property
    def n_identified(self) -> int:
        """Return how many of the level's parameters the contacts identify."""
        return int(self.identified.sum())

    @property
    def identified_names(self) -> tuple[str, ...]:
        """Return the names of the parameters the contacts identify."""
        return tuple(n for n, ok in zip(self.level.names, self.identified, strict=True) if ok)

    @property
    def held_by_prior(self) -> tuple[str, ...]:
        """Return the names of the parameters the prior holds (not the contacts)."""
        return tuple(n for n, ok in zip(self.level.names, self.identified, strict=True) if not ok)

    @property
    def std(self) -> np.ndarray:
        """Return the posterior std of each of the level's parameters (m,)."""
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))


def predict_posterior(
    setup: CellSetup,
    level: Level,
    plate_index: np.ndarray,
    q_model: np.ndarray,
    noise: NoiseModel,
    *,
    workspace: np.ndarray | None = None,
) -> PosteriorPrediction:
    """Return the posterior of ``level`` predicted from contacts at these poses.

    Parameters
    ----------
    plate_index : ndarray, shape (n_poses,), int
    q_model : ndarray, shape (n_poses, 6)
        Model joint angles at contact [rad].
    noise : NoiseModel
        The contacts' noise (the weights, and the unit of the identified rule).
    workspace : ndarray, shape (k, 6), optional
        Configurations of the TCP error (default
        :func:`calibration.identify.kinematic.working_volume`).

    Raises
    ------
    InputError
        As :func:`map_rows`.
    PoorObservability
        An estimated plate whose pose these contacts do not fix (fewer than
        three contacts on it, or all on one line).
    """
    rows = map_rows(setup, level, plate_index, q_model, noise)
    workspace = working_volume(setup.robot) if workspace is None else workspace
    return posterior(rows, setup, tcp_jacobian(setup, level, workspace))


def posterior(rows: MapRows, setup: CellSetup, workspace_jac: np.ndarray) -> PosteriorPrediction:
    """Return the posterior of ``rows`` with the TCP error from ``workspace_jac`` (k, 3, m).

    ``workspace_jac`` is :func:`tcp_jacobian` of the working volume (kept by a
    caller that predicts many pose sets of one setup). Raises as
    :func:`predict_posterior`.
    """
    level = rows.level
    m = level.size
    _check_planes(rows, setup)
    info = rows.information()
    try:
        inverse = np.linalg.inv(info)
    except np.linalg.LinAlgError as exc:
        raise PoorObservability(0.0, RANK_TOLERANCE, "singular MAP information") from exc
    covariance = inverse[:m, :m]
    per_config = np.sqrt(
        np.maximum(np.einsum("nij,jk,nik->n", workspace_jac, covariance, workspace_jac), 0.0)
    )
    return PosteriorPrediction(
        level=level,
        n_contacts=len(rows.plate_index),
        estimated_planes=rows.estimated_planes,
        information=info,
        covariance=covariance,
        plane_std=np.sqrt(np.maximum(np.diag(inverse)[m:], 0.0)),
        identified=identified(rows),
        tcp_error_m=float(np.sqrt(np.mean(per_config**2))),
        tcp_error_max_m=float(per_config.max(initial=0.0)),
    )


def identified(rows: MapRows) -> np.ndarray:
    """Return a bool per level parameter (m,): the contacts know it better than the prior.

    The fit's own rule (:func:`calibration.identify.full_model.identified_parameters`)
    on the rows at these poses.
    """
    return identified_parameters(rows.level, rows.jac, rows.variance, rows.pseudo_jac)


def _check_planes(rows: MapRows, setup: CellSetup) -> None:
    """Refuse estimated plates whose poses the contacts and the known distances leave free."""
    m = rows.level.size
    if not rows.estimated_planes:
        return
    whitened = np.vstack([rows.jac / np.sqrt(rows.variance)[:, None], rows.pseudo_jac])[:, m:]
    scaled, _ = scale_columns(whitened)
    _, s, vt = np.linalg.svd(scaled, full_matrices=False)
    if s[-1] > RANK_TOLERANCE * max(float(s[0]), 1e-300):
        return
    plane = rows.estimated_planes[int(np.argmax(np.abs(vt[-1]))) // PLANE_PARAMS]
    contacts = int(np.sum(rows.plate_index == plane))
    raise PoorObservability(
        float(s[-1] / max(float(s[0]), 1e-300)),
        RANK_TOLERANCE,
        f"plate {setup.plates[plane].name!r} is estimated, but its pose is not fixed by the "
        f"{contacts} contacts on it (give it at least three, not on one line)",
    )
