"""The policy's view of a robot, built from its drift filter: the daemon's and the bench's one home.

:func:`scheduling_state` turns a :class:`monitors.drift.DriftFilter` into the
:class:`~service.scheduling.decision.RobotSchedulingState` that
:func:`service.scheduling.policy.decide` reads: three risk curves over time and the run estimates.

- ``exceedance(t)``: the probability that the RMS TCP error over the working
  volume exceeds the threshold at ``t``, the filter propagated without an
  update (:func:`monitors.accuracy.exceedance_at`);
- ``exceedance_after_calibration(t_cal, t)``: the same after a calibration
  ending at ``t_cal``: the filter restarted there from the calibration's
  covariance (as the monitor does after an activation), the rates kept;
- ``exceedance_after_check(t_check, t)``: the same probability after a check
  made at ``t_check`` that reads what the filter predicts (the
  *preposterior*): the state is propagated to ``t_check``, the check's
  information is added to its covariance (the mean unchanged, the Kalman
  covariance update with the check's offset rows and variances), and the
  result is propagated to ``t``. The risk that comes from uncertainty
  (the warm-up rate not yet seen) falls under it; the risk that comes from
  the mean does not.

With a knock hazard (:class:`monitors.knock_hazard.KnockHazard`, the
posterior of the robot's knock rate) each curve is combined with the
probability that a knock has happened since the last measurement ``t0``:
``1 - (1 - p_drift(t)) (1 - p_knock(t0, t))``. ``t0`` is the last check or
calibration (``last_check``; the filter's time when there is none) for
``exceedance``; a check at ``t_check`` (it would see a knock) and a
calibration ending at ``t_cal`` reset it there for their curves. So a calm
robot gets a check about every ``-ln(1 - risk) / lambda`` of time, a robot
knocked before sooner. The knock probability alone is the state's
``knock_since`` (the scheduler's check after a job).

The check's information: the rows of the robot's check poses
(:func:`check_information`), those the operations use (stored with the
robot after its first check, or designed by :func:`design_check_poses` the
same way before).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from filterpy.kalman import update as kalman_update
from sqlalchemy.orm import Session

from calibration.design.check import choose_check_poses
from calibration.design.design import candidate_pool
from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import N_OFFSETS, Problem
from calibration.io.setup import CellSetup
from monitors.accuracy import exceedance_at
from monitors.drift import DriftFilter
from monitors.knock_hazard import WALL_TIME, Exposure, KnockHazard, combined, job_exposure
from monitors.noise_learning import N_STATE
from service.config.robot import RobotConfig
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.durations import Durations
from service.store import schedule
from service.store.models import RobotRow

SOURCE = "policy state"
CHECK_POSE_POOL = (
    2000  # the candidates the check poses are chosen from (as service.runs.operations)
)
CHECK_POSE_SEED = 0xC4EC  # with the robot id: the generator of its check poses


@dataclass(frozen=True, eq=False)
class CheckInformation:
    """A check's contacts as the filter sees them before they are made.

    ``rows`` (n_contacts, 6) [m/rad]: each contact's plane-residual offset row;
    ``variances`` (n_contacts,) [m^2]: the noise model's variance of each.
    """

    rows: np.ndarray
    variances: np.ndarray

    def __post_init__(self) -> None:
        rows, var = np.asarray(self.rows, dtype=float), np.asarray(self.variances, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != N_OFFSETS or var.shape != (len(rows),):
            raise InputError(
                SOURCE, f"check rows must be (n, 6), variances (n,), got {rows.shape}, {var.shape}"
            )
        if not len(rows):
            raise InputError(SOURCE, "a check has at least one contact, got none")
        if not (np.all(np.isfinite(rows)) and np.all(var > 0)):
            raise InputError(SOURCE, "check rows must be finite and variances positive")


def check_information(
    setup: CellSetup, plate_index: np.ndarray, q: np.ndarray, noise: NoiseModel
) -> CheckInformation:
    """Return the information of contacts at ``q`` (n_contacts, 6) [rad] on ``plate_index``."""
    _, jac, _ = Problem.at_poses(setup, np.asarray(plate_index), np.asarray(q, float)).nominal()
    rows = jac[:, :N_OFFSETS]
    return CheckInformation(rows, noise.variances(rows))


def design_check_poses(
    setup: CellSetup, robot_id: int, n: int, sigma_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Return the plate indices (n,) and joints (n, 6) [rad] of a robot's check poses.

    The rule :class:`service.runs.operations.Operations` uses the first time it
    checks the robot (its pool of :data:`CHECK_POSE_POOL` candidates from the
    generator ``[robot_id, CHECK_POSE_SEED]``, :func:`choose_check_poses`):
    the same poses it then stores. A few seconds: cache the result.
    """
    rng = np.random.default_rng([robot_id, CHECK_POSE_SEED])
    pool = candidate_pool(setup, CHECK_POSE_POOL, rng)
    chosen = choose_check_poses(setup, pool, n, sigma_m=sigma_m)
    return pool.plate_index[chosen], pool.q[chosen]


_designed: dict[tuple[int, str, int], tuple[np.ndarray, np.ndarray]] = {}


def robot_check_information(row: RobotRow, setup: CellSetup) -> CheckInformation:
    """Return the information of a stored robot's check: its stored poses, else designed.

    The robot's settings give the count and the noise model
    (:class:`service.config.robot.RobotConfig`); poses not stored yet are
    designed as the operations will (:func:`design_check_poses`), once per
    process and robot.
    """
    config = RobotConfig.from_thresholds(row.thresholds, f"robot {row.name!r} config")
    n = config.check_contacts
    stored = row.check_poses
    if stored is not None and len(stored["plate"]) >= n:
        plate_index = np.array(stored["plate"][:n], dtype=int)
        q = np.array(stored["q"][:n], dtype=float)
    else:
        key = (row.id, row.setup_sha256, n)
        if key not in _designed:
            _designed[key] = design_check_poses(setup, row.id, n, config.contact_sigma_m)
        plate_index, q = _designed[key]
    return check_information(setup, plate_index, q, config.noise)


def scheduling_state(
    filt: DriftFilter,
    metric: np.ndarray,
    threshold_m: float,
    *,
    last_check: datetime | None,
    durations: Durations,
    check: CheckInformation | None = None,
    calibration_covariance: np.ndarray | None = None,
    knock: KnockHazard | None = None,
) -> RobotSchedulingState:
    """Return the policy's input from ``filt`` (see the module docstring).

    ``metric`` (6, 6) [m^2/rad^2]: :func:`monitors.accuracy.cell_metric`;
    ``threshold_m`` [m]; ``check``: the robot's check information (without
    it, no curve after a check: the policy then judges as before);
    ``calibration_covariance`` (6, 6) [rad^2]: the offset covariance a
    calibration leaves (the active version's; without it, no curve after a
    calibration); ``knock``: the robot's knock hazard (without it, the
    drift alone, as before the hazard).
    """
    start = filt.time
    measured = start if last_check is None else last_check

    def drift(t: datetime) -> float:
        return exceedance_at(filt, max(t, start), metric, threshold_m)

    after = None if check is None else _after_check(filt, metric, threshold_m, check)
    recalibrated = (
        None
        if calibration_covariance is None
        else _after_calibration(filt, metric, threshold_m, calibration_covariance)
    )
    if knock is not None:
        hazard = knock

        def exceedance(t: datetime) -> float:
            return combined(drift(t), hazard.since(measured, t))

        def knock_since(t: datetime) -> float:
            return hazard.since(measured, t)

        after = None if after is None else _with_knocks(after, hazard)
        recalibrated = None if recalibrated is None else _with_knocks(recalibrated, hazard)
    else:
        exceedance = drift
    return RobotSchedulingState(
        exceedance=exceedance,
        exceedance_after_check=after,
        exceedance_after_calibration=recalibrated,
        last_check=last_check,
        durations=durations,
        knock_since=None if knock is None else knock_since,
    )


def _with_knocks(
    curve: Callable[[datetime, datetime], float], hazard: KnockHazard
) -> Callable[[datetime, datetime], float]:
    """Return ``curve`` with the knock hazard from its run's end (the new ``t0``)."""

    def probability(t_run: datetime, t: datetime) -> float:
        return combined(curve(t_run, t), hazard.since(t_run, t))

    return probability


def _after_calibration(
    filt: DriftFilter, metric: np.ndarray, threshold_m: float, covariance: np.ndarray
) -> Callable[[datetime, datetime], float]:
    """Return ``(t_cal, t) -> P(exceed at t)`` after a calibration ending at ``t_cal``."""
    calibrated: dict[float, DriftFilter] = {}

    def probability(t_cal: datetime, t: datetime) -> float:
        at = max(t_cal, filt.time)
        key = at.timestamp()
        if key not in calibrated:
            copy = DriftFilter.from_state_dict(filt.state_dict())
            copy.restart(at, filt.version_id, covariance)  # as the monitor after an activation
            calibrated[key] = copy
        return exceedance_at(calibrated[key], max(t, at), metric, threshold_m)

    return probability


def _after_check(
    filt: DriftFilter, metric: np.ndarray, threshold_m: float, check: CheckInformation
) -> Callable[[datetime, datetime], float]:
    """Return ``(t_check, t) -> P(exceed at t)`` after a check at ``t_check`` reading the mean."""
    h = np.zeros((len(check.rows), N_STATE))
    h[:, :N_OFFSETS] = -np.asarray(check.rows) * filt.monitored
    r = np.diag(np.asarray(check.variances, dtype=float))
    checked: dict[float, DriftFilter] = {}  # decide asks the same check time many times

    def probability(t_check: datetime, t: datetime) -> float:
        at = max(t_check, filt.time)
        key = at.timestamp()
        if key not in checked:
            x, p = filt.predicted(at)
            x_post, p_post = kalman_update(x, p, h @ x, r, h)  # innovation 0: the mean stays
            copy = DriftFilter.from_state_dict(filt.state_dict())
            copy.x_, copy.P_, copy.t_ = x_post, 0.5 * (p_post + p_post.T), key
            checked[key] = copy
        copy = checked[key]
        return exceedance_at(copy, max(t, at), metric, threshold_m)

    return probability


def plan_exposure(session: Session, robot: str) -> Exposure:
    """Return the robot's knock exposure: the time its plans cover, wall time outside them all.

    A plan's horizon is when its cell runs (jobs, and the moves between
    them); between the first plan's start and the last one's end the time no
    plan covers (a night, a weekend) is not exposed
    (:func:`monitors.knock_hazard.job_exposure`); no plan: wall time.
    """
    spans = schedule.plan_horizons(session, robot)
    if not spans:
        return WALL_TIME
    return job_exposure(spans, min(a for a, _ in spans), max(b for _, b in spans))
