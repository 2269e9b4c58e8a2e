"""Choose the contact poses: optimal experiment design over a candidate pool.

Lind (2012) probes random poses and notes that the error falls as the minimum
singular value rises. Here the poses are chosen to make the identification as
good as possible for a given number of contacts: greedy selection, then
exchange refinement (Fedorov/DETMAX style: swap a chosen pose for a candidate
while the criterion improves), on the Fisher information of the
identifiable offsets (estimated plate parameters are nuisance parameters).

Criteria (on the information matrix ``M = sum_i w_i r_i r_i^T`` with
``w_i = 1 / variance_i`` from the noise model):

- ``A``: minimise the trace of the offset covariance (the mean squared error);
- ``D``: maximise ``log det M`` (Hollerbach and Wampler's O1);
- ``E``: maximise the smallest eigenvalue of the offset information (O3, the
  paper's measure).

For a model level beyond the offsets (``select(..., level=...)``) the same
greedy and exchange run on the level's MAP information at the nominal model
(``J^T W J`` of the chosen contacts plus the known distances' rows and the
prior's precision; :mod:`calibration.identify.prediction`), and ``A``
minimises the predicted mean squared TCP error over the working volume,
``trace(A C)`` with ``A`` the mean of ``T^T T`` over its configurations and
``C`` the level's posterior covariance: the poses that make the arm's model
good where the arm works, not its parameters one by one. Estimated plates
first get seven contacts each (MIN_PLATE_POSES) that fix their pose (one on such
a plate tells nothing about the arm, so the greedy alone would never start
on one: a step gauge's faces, for instance).

Candidates are put in a canonical order first, so that the selection does not
depend on the order they arrive in. The candidate pool (:func:`candidate_pool`)
allows the tool axis up to 40 deg from the plate normal, wider than the 25 deg
of random probing: with a probe off the flange axis, tilt is what makes the
wrist-3 offset observable (a turn about a tool axis along the normal keeps the
probe's height), and the hemispherical tip touches correctly at any tilt
below 90 deg.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from calibration.design.sampler import ContactPoses, approachable, sample_contact_poses
from calibration.design.tour import canonical_order, nearest_neighbour_route, visiting_order
from calibration.errors import InputError
from calibration.identify.bounds import MAX_CONTACTS, MAX_POOL
from calibration.identify.kinematic import working_volume
from calibration.identify.levels import Level
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import free_offsets, nominal_information
from calibration.identify.prediction import (
    MapRows,
    PosteriorPrediction,
    map_rows,
    predict_posterior,
    tcp_weight,
)
from calibration.identify.problem import N_OFFSETS, PLANE_PARAMS, identified_columns
from calibration.identify.verdict import MIN_PLATE_POSES
from calibration.io.setup import CellSetup

Criterion = Literal["A", "D", "E"]
RIDGE = 1e-9  # relative regulariser so that the greedy start is defined
SCREEN = 64  # E-criterion: candidates ranked exactly after a first-order screen
# A level's exchange stops after a pass that lowered the predicted mean squared
# TCP error by 1 % or less (0.5 % of the RMS): another pass costs as much, gains less.
LEVEL_PASS_TOLERANCE = 1e-2
CANDIDATE_CONE_DEG = 40.0  # tool-axis cone of the candidate pool (see the module docstring)


@dataclass(frozen=True)
class CellTime:
    """Cell-time model of a probing run [s]: a time per run and per contact, plus transit.

    Fitted by least squares (``python -m bench.sim --fit``) on the emulated
    example cells (ideal and realistic) with the default probing procedure
    (:class:`calibration.probing.procedure.ProbingConfig`), runs of 10-60 designed
    contacts and 5-contact checks from HOME: 1.85 s per contact (joint move
    to just above the predicted surface, touch, confirming touch, retract),
    0.34 s per radian of the largest joint move between poses (joint moves
    at 3 rad/s, 8 rad/s^2), and 3.8 s per run (the first touches, slow while
    the surface is not yet predicted). The ideal cell takes about 5 % less
    than the estimate, the realistic one (125 Hz, compliant joints) about
    5 % more.
    """

    per_contact_s: float = 1.85
    per_radian_s: float = 0.34
    per_run_s: float = 3.8

    def of(self, q: np.ndarray, q_start: np.ndarray | None = None) -> float:
        """Return the estimated cell time [s] of visiting poses ``q`` (n, 6) in their tour.

        The tour is :func:`calibration.design.tour.visiting_order`, the route the design
        returns and the probing drives; from ``q_start`` (6,) when given.
        """
        _, transit = visiting_order(q, q_start)
        return self.route(len(q), transit)

    def within(self, q: np.ndarray, budget_s: float, q_start: np.ndarray | None = None) -> bool:
        """Return whether :meth:`of` is at most ``budget_s`` [s], mostly without the 2-opt.

        The tour never exceeds the nearest-neighbour route it starts from, so
        when that route fits the tour fits; only otherwise is the tour made.
        """
        if self.route(len(q), 0.0) > budget_s:
            return False
        _, nn_rad = nearest_neighbour_route(q, q_start)
        return self.route(len(q), nn_rad) <= budget_s or self.of(q, q_start) <= budget_s

    def route(self, n_contacts: int, transit_rad: float) -> float:
        """Return the estimated cell time [s] of ``n_contacts`` and ``transit_rad`` of moves."""
        if n_contacts == 0:
            return transit_rad * self.per_radian_s
        return self.per_run_s + n_contacts * self.per_contact_s + transit_rad * self.per_radian_s


@dataclass(frozen=True, eq=False, kw_only=True)
class Design:
    """Chosen poses and what they are predicted to achieve.

    Attributes
    ----------
    poses : ContactPoses
        The chosen poses, in visiting order (``in_visiting_order``): the
        route :func:`calibration.probing.procedure.probe_contacts` drives.
    chosen : ndarray, shape (n_chosen,), int
        Their indices into the candidate pool, in visiting order.
    covariance : ndarray, shape (6, 6)
        Predicted offset covariance [rad^2] (zero for unidentifiable offsets).
    identifiable : ndarray, shape (6,), bool
    criterion : str
    transit_rad : float
        Sum over the route of the largest joint move of each move [rad],
        including the move from the start configuration when one was given.
    cell_time_s : float
        Estimated cell time of that route [s] (:class:`CellTime`).
    prediction : PosteriorPrediction or None
        For a level's design (``select(..., level=...)``): the level's
        predicted posterior at the chosen poses, its identified parameters and
        the predicted TCP error over the working volume. ``covariance`` and
        ``identifiable`` are then its offsets' (an offset is identifiable when
        the contacts know it better than its prior). None for the offsets'
        design.
    """

    poses: ContactPoses
    chosen: np.ndarray
    covariance: np.ndarray
    identifiable: np.ndarray
    criterion: str
    transit_rad: float
    cell_time_s: float
    prediction: PosteriorPrediction | None = None

    @property
    def std(self) -> np.ndarray:
        """Predicted std per offset [rad]; NaN where not identifiable."""
        return np.where(self.identifiable, np.sqrt(np.diag(self.covariance)), np.nan)

    @property
    def rms_error(self) -> float:
        """Predicted RMS error of the identifiable offsets [rad]."""
        return float(np.sqrt(np.trace(self.covariance) / max(int(self.identifiable.sum()), 1)))


def check_counts(n_contacts: int | None = None, pool: int | None = None) -> None:
    """Refuse a number of contacts or a pool size beyond the documented bounds.

    Raises
    ------
    InputError
        Naming the option (``count``, ``pool``), the value and the bound
        (:data:`MAX_CONTACTS`, :data:`MAX_POOL`).
    """
    if n_contacts is not None and n_contacts > MAX_CONTACTS:
        raise InputError(
            "count",
            f"{n_contacts} contacts is more than the bound of {MAX_CONTACTS} "
            "(MAX_CONTACTS: the cell time and the design's cost grow with it, the accuracy "
            "hardly)",
        )
    if pool is not None and pool > MAX_POOL:
        raise InputError(
            "pool",
            f"a pool of {pool} candidates is more than the bound of {MAX_POOL} "
            "(MAX_POOL: sampling time and memory grow with it, the design hardly)",
        )


def candidate_pool(
    setup: CellSetup,
    n: int,
    rng: np.random.Generator,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> ContactPoses:
    """Return up to ``n`` reachable, collision-free candidate poses for the design.

    Candidates that cannot be reached or stood off from are skipped and counted
    in ``skipped`` (see :func:`calibration.design.sampler.sample_contact_poses`, which
    also calls ``progress``).

    Raises
    ------
    InputError
        When ``n`` is beyond :data:`MAX_POOL` (:func:`check_counts`).
    IKFailed
        When a plate gets no candidate at all.
    """
    check_counts(pool=n)
    # Stand-offs checked afterwards, without retries: the pool's random stream
    # (and so every design drawn from a seed) does not depend on them.
    pool = sample_contact_poses(
        setup, n, rng, cone_deg=CANDIDATE_CONE_DEG, standoffs=(), progress=progress
    )
    return approachable(setup, pool)


def _score(info: np.ndarray, n_off: int, criterion: str, weight: np.ndarray | None) -> float:
    """Return the criterion of an information matrix; larger is better.

    With ``weight`` (p, p), A is ``-trace(weight info^-1)`` (a level's
    predicted mean squared TCP error).
    """
    if criterion == "D":
        sign, logdet = np.linalg.slogdet(info)
        return float(logdet) if sign > 0 else -np.inf
    if weight is not None:
        return -float(np.sum(weight * np.linalg.inv(info)))
    cov = np.linalg.inv(info)[:n_off, :n_off]
    if criterion == "A":
        return -float(np.trace(cov))
    return float(1.0 / np.linalg.eigvalsh(cov)[-1])  # smallest eigenvalue of the information


def _gains(
    info_inv: np.ndarray,
    x: np.ndarray,
    w: np.ndarray,
    n_off: int,
    criterion: str,
    weight: np.ndarray | None = None,
) -> np.ndarray:
    """Return the criterion gain of adding each candidate row of ``x`` (m, p)."""
    if weight is not None and criterion == "A":
        # trace(weight info^-1) falls by w y^T weight y / (1 + w x^T y), y = info^-1 x
        # (Sherman-Morrison): one product gives y and weight y.
        p = x.shape[1]
        both = x @ np.hstack([info_inv, info_inv @ weight])
        y, weighted = both[:, :p], both[:, p:]
        leverage = np.einsum("ij,ij->i", y, x)
        return w * np.einsum("ij,ij->i", weighted, y) / (1.0 + w * leverage)
    y = x @ info_inv  # (m, p)
    leverage = np.einsum("ij,ij->i", y, x)
    if criterion == "D":
        return np.log1p(w * leverage)
    if criterion == "A":
        return w * np.einsum("ij,ij->i", y[:, :n_off], y[:, :n_off]) / (1.0 + w * leverage)
    # E: the largest covariance eigenvalue falls, to first order, by the update's
    # share along its eigenvector u; screen with that, then rank the best
    # SCREEN exactly (smallest information eigenvalue after the rank-one update).
    shrink = w / (1.0 + w * leverage)
    _, vectors = np.linalg.eigh(info_inv[:n_off, :n_off])
    first_order = shrink * (y[:, :n_off] @ vectors[:, -1]) ** 2
    top = np.argsort(-first_order, kind="stable")[:SCREEN]
    y_off = y[top, :n_off]
    cov = info_inv[None, :n_off, :n_off] - shrink[top, None, None] * (
        y_off[:, :, None] * y_off[:, None]
    )
    gains = np.full(len(x), -np.inf)
    gains[top] = 1.0 / np.linalg.eigvalsh(cov)[:, -1]
    return gains


def select(
    setup: CellSetup,
    candidates: ContactPoses,
    n: int,
    *,
    criterion: Criterion = "A",
    q_std: float = 0.0005 / np.sqrt(3),
    p_std: float = 0.001 / np.sqrt(3),
    exchange_passes: int = 3,
    time_budget_s: float | None = None,
    cell_time: CellTime | None = None,
    q_start: np.ndarray | None = None,
    level: Level | None = None,
    workspace: np.ndarray | None = None,
) -> Design:
    """Return ``n`` poses chosen from ``candidates`` by optimal design, in visiting order.

    Parameters
    ----------
    candidates : ContactPoses
        The pool (reachable, collision-free), e.g. from ``sample_contact_poses``.
    n : int
        Number of contacts to choose; with ``time_budget_s`` the most to choose.
    criterion : {"A", "D", "E"}
        Without ``level``: on the identifiable offsets' covariance (the module
        docstring). With ``level``: ``"A"`` minimises the predicted TCP error
        over ``workspace`` (``trace(A C)``, :func:`calibration.identify.prediction.tcp_weight`),
        ``"D"`` maximises the log-determinant of the level's MAP information;
        ``"E"`` is refused.
    time_budget_s : float, optional
        Cell time the run may take [s] under ``cell_time``: the greedy stops
        before the estimate exceeds it, and no exchange may break it.
    q_std, p_std : float
        Noise model for the weights [rad], [m]; the default is the paper's
        realistic uniform noise (+-0.0005 rad, +-0.001 m).
    q_start : ndarray, shape (6,), optional
        Model joint angles the robot starts from [rad]. When given, the tour
        starts there and ``transit_rad`` and ``cell_time_s`` include the move
        to the first pose; when not (the start is not known at planning
        time), they cover the route from the first pose on.
    level : Level, optional
        Design for this model level (:func:`calibration.identify.levels.level`)
        rather than the offsets alone: its MAP posterior at the nominal model,
        the prior, the estimated plates and the known distances included
        (:mod:`calibration.identify.prediction`). The design's ``prediction``
        then holds that posterior at the chosen poses.
    workspace : ndarray, shape (k, 6), optional
        With ``level``: the configurations of the predicted TCP error [rad]
        (default :func:`calibration.identify.kinematic.working_volume`).

    Every plate whose pose is estimated gets at least ``MIN_PLATE_POSES``
    (7) contacts, chosen first to fix it (no single contact on such a plate tells anything about
    the arm, so a one-at-a-time greedy would never start on it).

    Raises
    ------
    InputError
        When ``n`` is beyond :data:`MAX_CONTACTS`, or more than the pool holds
        (after the sampler skipped what it could not reach), fewer than the
        unknowns, or ``criterion`` is ``"E"`` with a ``level``.
    """
    _check_request(criterion, level, n, candidates)
    noise = NoiseModel(q_std, p_std)
    order = canonical_order(candidates.q)
    if level is not None and workspace is None:
        workspace = working_volume(setup.robot)
    score, estimated, free = _scorer_of(
        setup, candidates, order, noise, level, workspace, criterion
    )
    x = score.x
    planes_first = _check_unknowns(n, x.shape[1], level, estimated)
    timing = cell_time or CellTime()
    q_sorted = candidates.q[order]
    plate_sorted = candidates.plate_index[order]

    def fits(rows: list[int]) -> bool:
        return time_budget_s is None or timing.within(q_sorted[rows], time_budget_s, q_start)

    def keeps_planes(rows: list[int]) -> bool:
        on = plate_sorted[rows]
        return all(np.sum(on == plate) >= MIN_PLATE_POSES for plate in estimated) and fits(rows)

    seeds = _plane_seeds(score, plate_sorted, estimated, x.shape[1] - PLANE_PARAMS * len(estimated))
    chosen, info = _greedy(score, n, fits, seeds)
    needed = x.shape[1] if level is None else planes_first
    if len(chosen) < max(needed, 1):
        raise InputError(
            "budget",
            f"the time budget of {time_budget_s} s allows {len(chosen)} contacts, "
            f"fewer than the {needed} unknowns",
        )
    tolerance = 0.0 if level is None else LEVEL_PASS_TOLERANCE
    sel = np.array(_exchange(score, chosen, info, exchange_passes, keeps_planes, tolerance))
    if level is None:
        assert free is not None
        return _offsets_design(score, sel, free, candidates, order, criterion, timing, q_start)
    picked = order[sel]
    prediction = predict_posterior(
        setup,
        level,
        candidates.plate_index[picked],
        candidates.q[picked],
        noise,
        workspace=workspace,
    )
    offsets = level.is_offsets()
    seen = prediction.identified[offsets]
    cov = np.where(np.outer(seen, seen), prediction.covariance[np.ix_(offsets, offsets)], 0.0)
    design = _design(candidates, order, sel, cov, seen, criterion, timing, q_start)
    return replace(design, prediction=prediction)


def _offsets_design(
    score: _Scorer,
    sel: np.ndarray,
    free: np.ndarray,
    candidates: ContactPoses,
    order: np.ndarray,
    criterion: str,
    timing: CellTime,
    q_start: np.ndarray | None,
) -> Design:
    """Return the offsets' design of the chosen rows ``sel``: their covariance, the free ones."""
    cov = np.zeros((N_OFFSETS, N_OFFSETS))
    if score.n_off:
        free_idx = np.flatnonzero(free)
        block = np.linalg.inv(score.information(sel))[: score.n_off, : score.n_off]
        cov[np.ix_(free_idx, free_idx)] = block
    return _design(candidates, order, sel, cov, free, criterion, timing, q_start)


def _check_unknowns(n: int, unknowns: int, level: Level | None, estimated: tuple) -> int:
    """Refuse fewer contacts than the unknowns (offsets) or the plates need; return the latter."""
    if n < unknowns and level is None:
        raise InputError(
            "count", f"{n} contacts are fewer than the {unknowns} unknowns of this setup"
        )
    planes_first = MIN_PLATE_POSES * len(estimated)
    if n < planes_first:
        raise InputError(
            "count",
            f"{n} contacts are fewer than the {planes_first} that fix the poses of the "
            f"{len(estimated)} estimated plates ({MIN_PLATE_POSES} each, as the solve needs)",
        )
    return planes_first


def _check_request(criterion: str, level: Level | None, n: int, candidates: ContactPoses) -> None:
    """Refuse a criterion, a level or a count the design cannot serve, naming it."""
    if criterion not in ("A", "D", "E"):
        raise ValueError(f"criterion must be 'A', 'D' or 'E', got {criterion!r}")
    if level is not None and criterion == "E":
        raise InputError(
            "criterion",
            "E (the offsets' smallest eigenvalue) is for the offsets alone; a level's design "
            "takes A (its predicted TCP error) or D",
        )
    check_counts(n_contacts=n)
    if not 1 <= n <= len(candidates):
        raise InputError(
            "count",
            f"{n} contacts asked for, but the candidate pool holds {len(candidates)} "
            f"(the pool size; {candidates.n_skipped} candidates were skipped as unreachable)",
        )


def _scorer_of(
    setup: CellSetup,
    candidates: ContactPoses,
    order: np.ndarray,
    noise: NoiseModel,
    level: Level | None,
    workspace: np.ndarray | None,
    criterion: str,
) -> tuple[_Scorer, tuple[int, ...], np.ndarray | None]:
    """Return the candidates' scorer, the estimated plates, and the free offsets (offsets only).

    Without a level: the information of the offsets the setup identifies and
    of the estimated plates. With one: its MAP rows at the nominal model,
    scored by the predicted TCP error over ``workspace``.
    """
    if level is None:
        jac, weights, problem = nominal_information(
            setup, candidates.plate_index, candidates.q, noise
        )
        free = free_offsets(jac * np.sqrt(weights)[:, None], problem.estimated_planes, setup)
        keep = identified_columns(free, problem.n_params)
        score = _Scorer(
            x=jac[order][:, keep], w=weights[order], n_off=int(free.sum()), criterion=criterion
        )
        return score, problem.estimated_planes, free
    assert workspace is not None
    rows = map_rows(setup, level, candidates.plate_index, candidates.q, noise)
    score = _level_scorer(rows, order, tcp_weight(setup, level, workspace), criterion)
    return score, rows.estimated_planes, None


def _level_scorer(rows: MapRows, order: np.ndarray, weight: np.ndarray, criterion: str) -> _Scorer:
    """Return the scorer of a level's design over the canonically ``order``-ed candidates.

    The columns are scaled for a well-conditioned information: the level's by
    their prior std (the prior becomes the identity), the planes' by their
    mean information per candidate; the criterion does not depend on it.
    """
    m = rows.level.size
    weights = 1.0 / rows.variance[order]
    jac = rows.jac[order]
    scale = np.ones(rows.n_params)
    scale[:m] = rows.level.prior_std
    per_contact = np.sqrt(np.mean(weights[:, None] * jac[:, m:] ** 2, axis=0))
    scale[m:] = 1.0 / np.where(per_contact > 0, per_contact, 1.0)
    base = rows.information(np.zeros(0, dtype=int))  # the prior and the known distances
    full_weight = np.zeros((rows.n_params, rows.n_params))
    full_weight[:m, :m] = weight
    return _Scorer(
        x=jac * scale,
        w=weights,
        n_off=m,
        criterion=criterion,
        base=base * np.outer(scale, scale),
        weight=full_weight * np.outer(scale, scale),
    )


def _plane_seeds(
    score: _Scorer, plate_index: np.ndarray, estimated: tuple[int, ...], first_col: int
) -> list[int]:
    """Return the candidates per estimated plate that fix its pose (D-optimal on its own).

    :data:`~calibration.identify.verdict.MIN_PLATE_POSES` of them: the solve
    refuses an estimated plate with fewer distinct poses (its three
    parameters and a margin), so a design that gave it three would be refused.

    ``plate_index`` (m,) is the candidates' plate in the scorer's order; the
    plates' columns start at ``first_col``, three each.
    """
    seeds: list[int] = []
    for slot, plate in enumerate(estimated):
        on = np.flatnonzero(plate_index == plate)
        cols = slice(first_col + PLANE_PARAMS * slot, first_col + PLANE_PARAMS * (slot + 1))
        x, w = score.x[on, cols], score.w[on]
        info = RIDGE * float(np.max(np.einsum("ij,ij->i", x, x) * w)) * np.eye(PLANE_PARAMS)
        taken: list[int] = []
        for _ in range(min(MIN_PLATE_POSES, len(on))):
            y = x @ np.linalg.inv(info)
            gains = np.log1p(w * np.einsum("ij,ij->i", y, x))
            gains[taken] = -np.inf
            best = int(np.argmax(gains))
            taken.append(best)
            info = info + w[best] * np.outer(x[best], x[best])
        seeds += [int(on[i]) for i in taken]
    return seeds


@dataclass(frozen=True, eq=False, kw_only=True)
class _Scorer:
    """The candidates' information rows ``x`` (m, p), weights ``w`` (m,) and the criterion."""

    x: np.ndarray
    w: np.ndarray
    n_off: int  # identifiable offsets: the first n_off columns of x
    criterion: str
    base: np.ndarray | None = None  # (p, p) information without contacts: prior, distances
    weight: np.ndarray | None = None  # (p, p): A minimises trace(weight info^-1)

    def information(self, rows: list[int] | np.ndarray) -> np.ndarray:
        """Return the information matrix (p, p) of these candidate rows, no ridge."""
        x = self.x[rows]
        info = (x * self.w[rows][:, None]).T @ x
        return info if self.base is None else info + self.base

    def add(self, info: np.ndarray, row: int, sign: float = 1.0) -> np.ndarray:
        """Return ``info`` with candidate ``row`` added (or removed with ``sign = -1``)."""
        return info + sign * self.w[row] * np.outer(self.x[row], self.x[row])

    def best(self, info: np.ndarray, taken: list[int]) -> int:
        """Return the candidate not in ``taken`` whose addition to ``info`` gains most."""
        gains = _gains(np.linalg.inv(info), self.x, self.w, self.n_off, self.criterion, self.weight)
        gains[taken] = -np.inf
        return int(np.argmax(gains))

    def value(self, info: np.ndarray) -> float:
        """Return the criterion of ``info``; larger is better."""
        return _score(info, self.n_off, self.criterion, self.weight)


def _greedy(
    score: _Scorer, n: int, fits: Callable[[list[int]], bool], seeds: list[int]
) -> tuple[list[int], np.ndarray]:
    """Return up to ``n`` candidates chosen one by one for the largest gain, and their information.

    The choice starts from ``seeds`` (taken while they fit the budget). A
    relative ridge makes the first steps defined; the greedy stops early when
    the next pose would break the time budget (``fits``).
    """
    x, w = score.x, score.w
    info = RIDGE * float(np.max(np.einsum("ij,ij->i", x, x) * w)) * np.eye(x.shape[1])
    if score.base is not None:
        info = info + score.base
    chosen: list[int] = []
    for seed in seeds[:n]:
        if not fits([*chosen, seed]):
            break
        chosen.append(seed)
        info = score.add(info, seed)
    for _ in range(n - len(chosen)):
        best = score.best(info, chosen)
        if not fits([*chosen, best]):
            break
        chosen.append(best)
        info = score.add(info, best)
    return chosen, info


def _exchange(
    score: _Scorer,
    chosen: list[int],
    info: np.ndarray,
    passes: int,
    fits: Callable[[list[int]], bool],
    pass_tolerance: float = 0.0,
) -> list[int]:
    """Return ``chosen`` improved by swapping one pose at a time while the criterion rises.

    Passes stop when one improved nothing, or the criterion by no more than
    ``pass_tolerance`` of its size.
    """
    chosen = list(chosen)
    for _ in range(passes):
        improved = False
        start = score.value(info)
        for slot in range(len(chosen)):
            reduced = score.add(info, chosen[slot], -1.0)
            best = score.best(reduced, chosen)
            trial = score.add(reduced, best)
            before = score.value(info)
            after = score.value(trial)
            swapped = [*chosen[:slot], best, *chosen[slot + 1 :]]
            if after > before + 1e-9 * abs(before) and fits(swapped):
                chosen[slot] = best
                info = trial
                improved = True
        if not improved or score.value(info) - start <= pass_tolerance * abs(start):
            break
    return chosen


def _design(
    candidates: ContactPoses,
    order: np.ndarray,
    sel: np.ndarray,
    covariance: np.ndarray,
    free: np.ndarray,
    criterion: str,
    timing: CellTime,
    q_start: np.ndarray | None,
) -> Design:
    """Return the design of the chosen rows ``sel`` of the canonically ``order``-ed pool.

    ``covariance`` (6, 6) is the offsets' predicted covariance at the chosen
    poses; the poses are toured once, from ``q_start`` when given.
    """
    picked = order[sel]
    # The route: chosen once here, driven as it is by the probing.
    tour, transit = visiting_order(candidates.q[picked], q_start)
    picked = picked[tour]
    poses = ContactPoses(
        plate_index=candidates.plate_index[picked],
        q=candidates.q[picked],
        tcp=candidates.tcp[picked],
        approach=candidates.approach[picked],
        in_visiting_order=True,
    )
    return Design(
        poses=poses,
        chosen=picked,
        covariance=covariance,
        identifiable=free,
        criterion=criterion,
        transit_rad=transit,
        cell_time_s=timing.route(len(picked), transit),
    )
