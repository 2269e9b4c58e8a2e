"""Which offsets a set of contacts can identify, why not, and how well.

Identifiability is decided on the column-scaled Jacobian: a direction whose
relative singular value is below ``rank_tolerance`` is structural (it stays
zero whatever the noise), and the offset with the largest share of it is held
at its prior. The observability indices (Hollerbach and Wampler 1996) are
computed on the offset block with the estimated plane parameters projected
out, unweighted, in m/rad: O3, the minimum singular value, is Lind's measure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import PoorObservability
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import N_OFFSETS, PLANE_PARAMS, Problem, identified_columns
from calibration.io.setup import CellSetup

RANK_TOLERANCE = 1e-7
PARALLEL_TOLERANCE = 1e-6  # [rad] or [m]: below this a geometric relation is exact


@dataclass(frozen=True, eq=False, kw_only=True)
class Observability:
    """Singular-value measures of the identifiable offsets.

    ``singular_values`` [m/rad], descending; ``o1`` = (prod s)^(1/m) / sqrt(n);
    ``o3`` = s_min (Lind's measure); ``o4`` = s_min^2 / s_max (noise
    amplification index); ``condition_number`` of the column-scaled, weighted
    Jacobian of all identifiable unknowns.
    """

    singular_values: np.ndarray
    o1: float
    o3: float
    o4: float
    condition_number: float


def scale_columns(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the Jacobian with unit-norm columns and the norms.

    A column that is zero up to rounding (a joint that does not move the probe
    at all) is set to exactly zero rather than blown up to unit length.
    """
    norms = np.linalg.norm(jac, axis=0)
    dead = norms <= RANK_TOLERANCE * max(float(norms.max(initial=0.0)), 1e-300)
    safe = np.where(dead, 1.0, norms)
    return np.where(dead, 0.0, jac / safe), safe


def free_offsets(
    jac: np.ndarray, estimated_planes: tuple[int, ...], setup: CellSetup
) -> np.ndarray:
    """Return a bool per offset: identifiable from contacts with this Jacobian.

    Parameters
    ----------
    jac : ndarray, shape (n_contacts, 6 + 3 * n_estimated)
        Weighted Jacobian of the problem.

    Raises
    ------
    PoorObservability
        When a plane's own parameters are not determined (too few or
        degenerate contacts on it), which no offset choice can fix.
    """
    scaled, _ = scale_columns(jac)
    active = list(range(jac.shape[1]))
    free = np.ones(N_OFFSETS, dtype=bool)
    while True:
        _, s, vt = np.linalg.svd(scaled[:, active], full_matrices=False)
        if s[-1] > RANK_TOLERANCE * s[0]:
            return free
        null = np.abs(vt[-1])
        offset_share = [(null[i], col) for i, col in enumerate(active) if col < N_OFFSETS]
        share, col = max(offset_share, default=(0.0, -1))
        if share < 0.1:
            plane_slot = (active[int(np.argmax(null))] - N_OFFSETS) // PLANE_PARAMS
            name = setup.plates[estimated_planes[plane_slot]].name
            raise PoorObservability(
                float(s[-1]),
                RANK_TOLERANCE * float(s[0]),
                f"the pose of {name} is not determined by its contacts: "
                "spread its contacts over its surface, or give its pose (estimate = false)",
            )
        free[col] = False
        active.remove(col)


def indices(jac: np.ndarray, free: np.ndarray, weights: np.ndarray) -> Observability:
    """Return the observability measures for the identifiable columns of ``jac``.

    Parameters
    ----------
    jac : ndarray, shape (n_contacts, 6 + 3 * n_estimated)
        Unweighted Jacobian [m/rad, m/m].
    free : ndarray, shape (6,), bool
        Identifiable offsets.
    weights : ndarray, shape (n_contacts,)
        Least-squares weights (1 / variance) of the rows.
    """
    # From the small Gram matrices (p x p) rather than SVDs of the n x p
    # Jacobian: the same values, squared, at a fraction of the cost.
    sub = jac[:, identified_columns(free, jac.shape[1])]
    m = int(free.sum())
    gram = sub.T @ sub
    schur = gram[:m, :m]
    if gram.shape[0] > m:  # project out the estimated plane parameters
        schur = schur - gram[:m, m:] @ np.linalg.solve(gram[m:, m:], gram[m:, :m])
    s = np.sqrt(np.maximum(np.linalg.eigvalsh(schur)[::-1], 0.0))
    n = jac.shape[0]
    info = sub.T @ (sub * weights[:, None])
    scale = np.sqrt(np.diag(info))
    eig = np.linalg.eigvalsh(info / np.outer(scale, scale))
    cond = float(np.sqrt(eig[-1] / eig[0])) if eig[0] > 0 else float("inf")
    return Observability(
        singular_values=s,
        o1=float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(n)),
        o3=float(s[-1]),
        o4=float(s[-1] ** 2 / s[0]),
        condition_number=cond,
    )


def explain(
    joint: int,
    setup: CellSetup,
    plate_index: np.ndarray,
    axes: np.ndarray,
    origins: np.ndarray,
    tcp: np.ndarray,
    estimated_planes: tuple[int, ...],
) -> str:
    """Return why offset ``joint`` (0-based) cannot be identified, in words.

    Parameters
    ----------
    axes, origins : ndarray, shape (n_contacts, 6, 3)
        Joint axes and a point on each axis at the contacts, base frame.
    tcp : ndarray, shape (n_contacts, 3)
        Probe centre at the contacts, base frame [m].
    """
    label = f"joint {joint + 1}"
    axis = axes[:, joint]
    lever = np.linalg.norm(np.cross(axis, tcp - origins[:, joint]), axis=1)
    if np.all(lever < PARALLEL_TOLERANCE):
        return (
            f"{label}: the probe centre lies on its axis, so turning it does not move the probe "
            "— mount the probe off the flange axis"
        )
    used = sorted(set(plate_index.tolist()))
    normals = np.array([setup.plates[k].normal for k in plate_index])
    parallel = np.linalg.norm(np.cross(axis, normals), axis=1) < PARALLEL_TOLERANCE
    names = ", ".join(setup.plates[k].name for k in used)
    if np.all(parallel):
        vertical = np.all(np.abs(axis[:, 2]) > 1.0 - PARALLEL_TOLERANCE)
        about = "a vertical axis" if vertical else "its axis, which stays along the plate normal,"
        return (
            f"{label}: rotating about {about} does not change the height above {names} "
            "— add a non-parallel plate"
        )
    on_estimated = np.isin(plate_index, estimated_planes)
    if np.all(parallel | on_estimated):
        est = ", ".join(setup.plates[k].name for k in used if k in estimated_planes)
        known = [setup.plates[k].name for k in used if k not in estimated_planes]
        blind = (
            f"; the known plates ({', '.join(known)}) have normals along its axis" if known else ""
        )
        return (
            f"{label}: the plates that could see it have estimated poses ({est}), and turning "
            f"them with {label} explains the contacts as well{blind} — give a tilted plate's "
            "pose (estimate = false) or add a known non-parallel plate"
        )
    return (
        f"{label}: with these poses its effect on the contact heights is a combination of "
        "the other unknowns' effects — add contacts in more varied poses or another plate"
    )


def nominal_information(
    setup: CellSetup, plate_index: np.ndarray, q_model: np.ndarray, noise: NoiseModel
) -> tuple[np.ndarray, np.ndarray, Problem]:
    """Return the Jacobian and row weights of contacts at these poses, and their problem.

    Evaluated at the nominal model (offsets 0, planes as the setup gives
    them), where a prediction has to be made before any contact is known.

    Parameters
    ----------
    plate_index : ndarray, shape (n_poses,), int
    q_model : ndarray, shape (n_poses, 6)
        Model joint angles at contact [rad].

    Returns
    -------
    jac : ndarray, shape (n_poses, 6 + 3 * n_estimated)
    weights : ndarray, shape (n_poses,)
        1 / residual variance [1/m^2] under ``noise``.
    problem : Problem
    """
    problem = Problem.at_poses(setup, plate_index, q_model)
    _, jac, _ = problem.nominal()
    return jac, 1.0 / noise.variances(jac[:, :N_OFFSETS]), problem


def predicted_covariance(
    setup: CellSetup, q_model: np.ndarray, plate_index: np.ndarray, noise: NoiseModel
) -> tuple[np.ndarray, np.ndarray]:
    """Return the linearised offset covariance (6, 6) [rad^2] of contacts at these poses.

    The Cramer-Rao bound for unbiased estimates under Gaussian noise of the
    model's standard deviations; plates with ``estimate = true`` are
    estimated too. Also returns the identifiable mask (6,); rows and columns
    of the others are zero.

    Parameters
    ----------
    q_model : ndarray, shape (n_poses, 6)
        Model joint angles at contact [rad].
    plate_index : ndarray, shape (n_poses,)
    """
    jac, weights, problem = nominal_information(setup, plate_index, q_model, noise)
    weighted = jac * np.sqrt(weights)[:, None]
    free = free_offsets(weighted, problem.estimated_planes, setup)
    keep = identified_columns(free, problem.n_params)
    cov = np.zeros((problem.n_params, problem.n_params))
    cov[np.ix_(keep, keep)] = np.linalg.inv(weighted[:, keep].T @ weighted[:, keep])
    return cov[:N_OFFSETS, :N_OFFSETS], free
