"""The drift monitor in the service: each robot's filter fed by its runs, kept in the store.

After every check (and every calibration) the robot's :class:`monitors.drift.DriftFilter`
is loaded from its latest accuracy estimate, updated with the run's stored
contacts under the active version, and written back as a new estimate (the
TCP error over the working volume with its std, and the filter state). When
the active version is not the one the filter's error is relative to (a
calibration was activated, an operator rolled back), the filter restarts from
that version's covariance first. A restarted service continues from the
stored state.

The monitored offsets are those the active version identified, or for
version 0 those the setup can identify (from a pool of candidate poses).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from calibration.design.design import candidate_pool
from calibration.identify.observability import free_offsets
from calibration.identify.problem import Problem
from calibration.io.setup import CellSetup
from monitors.accuracy import TcpError, cell_metric, current_error
from monitors.drift import FORMAT, READABLE, DriftFilter, UpdateResult
from monitors.measurement import check_measurement
from service.drivers.connect import load_stored_setup
from service.runs.journal import RunRobot, stored_samples
from service.runs.provenance import version_planes, version_setup
from service.store import history, registry
from service.store.models import ContactRole, RobotRow, Run
from service.store.registry import StoredRobot, UnknownRobot, VersionRecord

log = logging.getLogger("zerocal.monitor")
POOL = 400  # candidate poses that tell which offsets a setup identifies


@dataclass(frozen=True, kw_only=True)
class MonitorUpdate:
    """What a run told the monitor: the estimate written and what the filter asks for."""

    robot: str
    t: datetime
    tcp_error_m: float
    tcp_error_std_m: float
    update: UpdateResult
    restarted: bool

    def to_json(self) -> dict[str, object]:
        """Return the estimate and the filter's verdict on the run."""
        return {
            "robot": self.robot,
            "t": self.t.isoformat(),
            "tcp_error_m": self.tcp_error_m,
            "tcp_error_std_m": self.tcp_error_std_m,
            "restarted": self.restarted,
            "nis": self.update.nis,
            "dof": self.update.dof,
            "knock_suspected": self.update.knock_suspected,
            "request": self.update.request,
        }


class Monitor:
    """Feeds each robot's drift filter from its stored runs (see the module docstring)."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions
        self._metrics: dict[str, np.ndarray] = {}  # per setup sha256

    def after_run(self, robot: RunRobot, run_id: int) -> MonitorUpdate:
        """Update ``robot``'s filter with run ``run_id``'s contacts; store the new estimate.

        ``robot`` is the run's own record (its setup and config as the run read
        them): the robot is not looked up again, only its row locked.
        """
        with self.sessions.begin() as session:
            lock_robot(session, robot.stored)
            setup, config = robot.setup, robot.config
            active = registry.active_version(session, robot.stored)
            run = session.get_one(Run, run_id)
            t = run.ended_at or run.started_at or run.created_at
            filt, restarted = self._filter(session, robot.id, setup, active, t)
            roles = [ContactRole.CHECK, ContactRole.FIT, ContactRole.HELD_OUT]
            samples, _ = stored_samples(session, run_id, [p.name for p in setup.plates], roles)
            # A calibration whose version is now active is in that version's
            # covariance already: the restart is its update. Otherwise every
            # contact measures the error of the active version.
            fitted = run.kind == "calibration" and active.run == run_id
            if len(samples) and not fitted:
                measurement = check_measurement(
                    version_setup(setup, active),
                    samples,
                    active.offsets,
                    config.noise,
                    version_planes(setup, active),
                )
                update = filt.update_contacts(t, measurement)
            else:
                update = UpdateResult(kind="restart" if fitted else "none")
            error = current_error(filt, self.metric(robot.stored.setup_sha256, setup))
            history.add_estimates(session, robot.id, [_estimate(filt, error)], FORMAT)
        return MonitorUpdate(
            robot=robot.name,
            t=filt.time,
            tcp_error_m=error.rms_m,
            tcp_error_std_m=error.std_m,
            update=update,
            restarted=restarted,
        )

    def apply(
        self,
        session: Session,
        robot: str,
        t: datetime,
        update: Callable[[DriftFilter, np.ndarray, datetime], UpdateResult],
    ) -> MonitorUpdate:
        """Apply ``update(filter, metric, t)`` to ``robot``'s filter at ``t``; store the estimate.

        For what the cell controller reports (:mod:`service.runs.controller_inputs`):
        an event or an observed TCP error. In the caller's transaction, the
        robot's row locked (on PostgreSQL) so that no run's update is lost.
        ``t`` before the filter's state is taken as the state's time.
        """
        row = locked_robot(session, robot)
        setup = load_stored_setup(row)
        active = registry.active_version(session, registry.stored_robot(row))
        filt, restarted = self._filter(session, row.id, setup, active, t)
        metric = self.metric(row.setup_sha256, setup)
        result = update(filt, metric, max(t, filt.time))
        error = current_error(filt, metric)
        history.add_estimates(session, row.id, [_estimate(filt, error)], FORMAT)
        return MonitorUpdate(
            robot=robot,
            t=filt.time,
            tcp_error_m=error.rms_m,
            tcp_error_std_m=error.std_m,
            update=result,
            restarted=restarted,
        )

    def _filter(
        self, session: Session, robot_id: int, setup: CellSetup, active: VersionRecord, t: datetime
    ) -> tuple[DriftFilter, bool]:
        """Return the robot's filter, relative to ``active`` (restarted if it was not)."""
        latest = history.latest_estimate(session, robot_id)
        if latest is not None and latest.state_version in READABLE and latest.filter_state:
            state = latest.filter_state
            checks = DriftFilter.window_size(state)
            window = history.learning_window(session, robot_id, checks) if checks else []
            if len(window) < checks:  # terms lost (a downgrade past 0010): learn on from the rest
                log.warning(
                    "learning window incomplete",
                    extra={
                        "event": "learning_window_short",
                        "robot_id": robot_id,
                        "counted": checks,
                        "found": len(window),
                    },
                )
                state = {**state, "checks": len(window)}  # the learned walk scale is kept
            filt = DriftFilter.from_state_dict(state, window)
            if filt.version_id == active.version:
                return filt, False
            filt.restart(max(t, filt.time), active.version, active.covariance)
            return filt, True
        mask = _identified(active) if active.run is not None else _setup_identifies(setup)
        return DriftFilter(mask, t, version_id=active.version, covariance=active.covariance), True

    def metric(self, key: str, setup: CellSetup) -> np.ndarray:
        """Return the working-volume metric of ``setup`` (cached by ``key``, its sha256)."""
        if key not in self._metrics:
            self._metrics[key] = cell_metric(setup, np.random.default_rng(0))
        return self._metrics[key]


def _estimate(filt: DriftFilter, error: TcpError) -> tuple[object, ...]:
    """Return the estimate row of ``filt``: its state, and the checks it added since the last."""
    return (filt.time, error.rms_m, error.std_m, filt.state_dict(), filt.take_joined())


def locked_robot(session: Session, name: str) -> RobotRow:
    """Return robot ``name``'s row, locked for this transaction on PostgreSQL.

    Every filter update reads the latest estimate and appends the next: two at
    once (a run's and a reported event's) would lose one. SQLite's
    transactions are serial already (BEGIN IMMEDIATE); FOR UPDATE is not
    emitted there.
    """
    row = session.scalar(select(RobotRow).where(RobotRow.name == name).with_for_update())
    if row is None:
        raise UnknownRobot(name)
    return row


def lock_robot(session: Session, robot: StoredRobot) -> None:
    """Lock ``robot``'s row for this transaction on PostgreSQL, by its id (as :func:`locked_robot`).

    For a caller that has the robot's record already: the row is locked, not read.
    """
    locked = session.scalar(select(RobotRow.id).where(RobotRow.id == robot.id).with_for_update())
    if locked is None:
        raise UnknownRobot(robot.name)


def _identified(version: VersionRecord) -> np.ndarray:
    """Return the offsets ``version``'s solve identified (all six if it does not say)."""
    listed = (version.observability or {}).get("identifiable")
    return np.asarray(listed, dtype=bool) if listed is not None else np.ones(6, dtype=bool)


def _setup_identifies(setup: CellSetup) -> np.ndarray:
    """Return the offsets contacts on ``setup``'s plates can identify (a candidate pool's)."""
    pool = candidate_pool(setup, POOL, np.random.default_rng(0))
    problem = Problem.at_poses(setup, pool.plate_index, pool.q)
    _, jac, _ = problem.nominal()
    return free_offsets(jac, problem.estimated_planes, setup)
