"""The robot commands on the store, as typed functions: the CLI and the API call these.

Each takes an open :class:`~service.runs.context.Store`
(:func:`~service.runs.context.open_store`: the database resolved
as ``zerocal db`` resolves it, its schema upgraded, runs a dead process left
``running`` marked aborted) and returns records, never text. Errors are the
project's categories: UnknownRobot / RegistryError / ConfigError (bad input),
RobotBusy and StoreError (the store), the calibration's and the robot's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from calibration.errors import InputError
from calibration.io.setup import load_setup
from service.commands.cell import DEFAULT_TRUE_OFFSETS
from service.config.robot import RobotConfig
from service.core.clock import iso_json
from service.core.files import read_toml
from service.drivers.connect import load_stored_setup
from service.drivers.emulated import ArmState, arm_state, create_arm, knock
from service.runs.context import Store
from service.runs.journal import Request
from service.runs.operations import CalibrationOutcome, CheckOutcome
from service.store import downsample, history, registry
from service.store.downsample import EstimateBucket
from service.store.history import EstimateRecord
from service.store.locks import LockInfo, lock_status
from service.store.models import Contact, Driver, Requester, Run, RunKind, RunState
from service.store.registry import RobotRecord, UnknownRun
from service.store.wake import announce


@dataclass(frozen=True, kw_only=True)
class RobotDetail:
    """A robot with its settings, active version, last run and who holds it now."""

    robot: RobotRecord
    config: RobotConfig
    last_run: RunRecord | None
    lock: LockInfo | None
    arm: ArmState | None  # the emulated arm's hidden state (sim robots)


@dataclass(frozen=True, kw_only=True)
class RunRecord:
    """One run as stored."""

    id: int
    robot: str
    kind: str
    requested_by: str
    requester: str
    reason: str
    state: str
    state_reason: str | None
    phase: str | None
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    cell_time_s: float | None
    contacts: int

    def to_json(self) -> dict[str, object]:
        """Return the run as a JSON object, times in ISO 8601 with their zone."""
        return {
            "run": self.id,
            "robot": self.robot,
            "kind": self.kind,
            "requested_by": self.requested_by,
            "requester": self.requester,
            "reason": self.reason,
            "state": self.state,
            "state_reason": self.state_reason,
            "phase": self.phase,
            "created_at": iso_json(self.created_at),
            "started_at": iso_json(self.started_at),
            "ended_at": iso_json(self.ended_at),
            "cell_time_s": self.cell_time_s,
            "contacts": self.contacts,
        }


def robot_add(
    store: Store,
    name: str,
    *,
    setup: Path,
    driver: str,
    who: str,
    host: str | None = None,
    config_path: Path | None = None,
    prior_offsets: np.ndarray | None = None,
    true_offsets: np.ndarray | None = None,
) -> RobotRecord:
    """Store a robot (version 0 active); a sim robot gets its emulated arm.

    ``config_path``: a TOML file of the robot's settings (:mod:`service.config.robot`);
    ``true_offsets`` (sim only): the emulated arm's hidden offsets at time 0 [rad].
    """
    thresholds = _read_config(config_path)
    if driver == Driver.UR and not host:
        raise InputError("--host", "a robot with --driver ur needs the controller's address")
    if driver == Driver.SIM and host:
        raise InputError("--host", "a robot with --driver sim has no controller address")
    if driver != Driver.SIM and true_offsets is not None:
        raise InputError("--true-offsets", "only an emulated arm (--driver sim) has hidden offsets")
    cell = load_setup(setup)
    with store.sessions.begin() as session:
        record = registry.add_robot(
            session,
            name=name,
            setup_path_or_text=setup,
            driver=driver,
            address=host,
            thresholds=thresholds,
            prior_offsets=prior_offsets,
            who=who,
            clock=store.clock,
        )
        if driver == Driver.SIM:
            row = registry.robot_row(session, name)
            truth = DEFAULT_TRUE_OFFSETS if true_offsets is None else true_offsets
            create_arm(session, row, cell, truth, clock=store.clock)
    return record


def _read_config(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    thresholds = read_toml(path)
    RobotConfig.from_thresholds(thresholds, str(path))  # refuse it now, naming the key
    return thresholds


def robot_list(store: Store) -> list[RobotRecord]:
    """Return every robot with its active version."""
    with store.sessions() as session:
        return registry.robots(session)


def robot_show(store: Store, name: str) -> RobotDetail:
    """Return a robot, its settings with defaults, its last run, its lock, its emulated arm."""
    with store.sessions() as session:
        record = registry.robot(session, name)
        row = registry.robot_row(session, name)
        runs = _runs(session, row.id, name, limit=1)
        arm = arm_state(session, row, clock=store.clock) if row.driver == Driver.SIM else None
        lock = lock_status(session, row.id)
    return RobotDetail(
        robot=record,
        config=RobotConfig.from_thresholds(record.thresholds),
        last_run=runs[0] if runs else None,
        lock=lock,
        arm=arm,
    )


def robot_check(store: Store, name: str, *, n: int | None, who: str) -> CheckOutcome:
    """Run a check now (operator)."""
    request = Request(Requester.OPERATOR, who, "operator check")
    return store.operations.run_check(name, n, request=request)


def robot_calibrate(
    store: Store, name: str, *, reason: str, who: str, budget_s: float | None = None
) -> CalibrationOutcome:
    """Run a calibration now (operator)."""
    request = Request(Requester.OPERATOR, who, reason)
    return store.operations.run_calibration(name, request=request, budget_s=budget_s)


class CalibrationWaiting(InputError):
    """A forced calibration is refused: one is planned already (its run is named)."""

    def __init__(self, name: str, run_id: int) -> None:
        self.robot, self.run_id = name, run_id
        super().__init__(
            f"robot {name!r}", f"a forced calibration is already planned: run {run_id}"
        )


def robot_force(
    store: Store,
    name: str,
    *,
    reason: str,
    who: str,
    audit: Callable[[Session, RunRecord], None] | None = None,
) -> RunRecord:
    """Request a calibration that the scheduler serves in the next idle window that fits.

    Stored as a ``planned`` calibration run; a second request while one is
    planned is refused naming it (:class:`CalibrationWaiting`). ``audit`` (the
    interfaces' audit log) is called in the same transaction with the run.
    """
    if not reason.strip():
        raise InputError("--reason", "say why the calibration is forced")
    with store.sessions.begin() as session:
        row = registry.robot_row(session, name)
        waiting = session.scalar(
            select(Run.id).where(
                Run.robot_id == row.id,
                Run.kind == RunKind.CALIBRATION.value,
                Run.state == RunState.PLANNED.value,
            )
        )
        if waiting is not None:
            raise CalibrationWaiting(name, waiting)
        now = store.clock()
        run = Run(
            robot_id=row.id,
            kind=RunKind.CALIBRATION.value,
            requested_by=Requester.OPERATOR.value,
            requester=who,
            reason=reason,
            state=RunState.PLANNED.value,
            created_at=now,
        )
        session.add(run)
        session.flush()
        announce(session, name)
        record = _runs(session, row.id, name, only=run.id)[0]
        if audit is not None:
            audit(session, record)
        return record


def robot_knock(store: Store, name: str, delta: np.ndarray) -> ArmState:
    """Knock a sim robot's emulated arm: its true offsets step by ``delta`` (6,) [rad]."""
    with store.sessions.begin() as session:
        row = registry.robot_row(session, name)
        if row.driver != Driver.SIM:
            raise InputError(
                f"robot {name!r}", "only an emulated arm (--driver sim) can be knocked"
            )
        return knock(session, row, delta, clock=store.clock)


def _runs(
    session: Session, robot_id: int, name: str, *, limit: int | None = None, only: int | None = None
) -> list[RunRecord]:
    counts = select(Contact.run_id, func.count().label("n")).group_by(Contact.run_id).subquery()
    query = (
        select(Run, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.run_id == Run.id)
        .where(Run.robot_id == robot_id)
        .order_by(Run.id.desc())
    )
    if only is not None:
        query = query.where(Run.id == only)
    if limit is not None:
        query = query.limit(limit)
    return [
        RunRecord(
            id=run.id,
            robot=name,
            kind=run.kind,
            requested_by=run.requested_by,
            requester=run.requester,
            reason=run.reason,
            state=run.state,
            state_reason=run.state_reason,
            phase=run.phase,
            created_at=run.created_at,
            started_at=run.started_at,
            ended_at=run.ended_at,
            cell_time_s=run.cell_time_s,
            contacts=int(n),
        )
        for run, n in session.execute(query)
    ]


@dataclass(frozen=True, kw_only=True)
class HistoryListing:
    """A robot's accuracy estimates in a range: every one, or one bucket per interval."""

    robot: str
    since: datetime | None
    until: datetime | None
    every: timedelta | None
    estimates: list[EstimateRecord]
    buckets: list[EstimateBucket]

    def columns(self) -> tuple[str, ...]:
        """Return the CSV columns of :meth:`rows`."""
        if self.every is None:
            return ("t", "tcp_error_m", "tcp_error_std_m")
        return (
            "start",
            "end",
            "n",
            "tcp_error_mean_m",
            "tcp_error_max_m",
            "tcp_error_std_m",
            "last_t",
        )

    def rows(self) -> list[dict[str, object]]:
        """Return one flat row per estimate, or per bucket (times ISO 8601 with their zone)."""
        if self.every is None:
            return [
                {
                    "t": e.t.isoformat(),
                    "tcp_error_m": e.tcp_error_m,
                    "tcp_error_std_m": e.tcp_error_std_m,
                }
                for e in self.estimates
            ]
        return [
            {
                "start": b.start.isoformat(),
                "end": b.end.isoformat(),
                "n": b.n,
                "tcp_error_mean_m": b.tcp_error_mean_m,
                "tcp_error_max_m": b.tcp_error_max_m,
                "tcp_error_std_m": b.tcp_error_std_m,
                "last_t": b.last_t.isoformat(),
            }
            for b in self.buckets
        ]

    def to_json(self) -> dict[str, object]:
        """Return the range, the interval [s] and the rows."""
        return {
            "robot": self.robot,
            "since": iso_json(self.since),
            "until": iso_json(self.until),
            "every_s": None if self.every is None else self.every.total_seconds(),
            "rows": self.rows(),
        }


def robot_history(
    store: Store,
    name: str,
    *,
    since: datetime | None = None,
    until: datetime | None = None,
    every: timedelta | None = None,
) -> HistoryListing:
    """Return the robot's accuracy estimates in ``[since, until)``, downsampled when ``every``."""
    for label, t in (("--since", since), ("--until", until)):
        if t is not None and (t.tzinfo is None or t.utcoffset() is None):
            raise InputError(label, f"{t.isoformat()} has no time zone")
    if since is not None and until is not None and until <= since:
        raise InputError(
            "--since/--until",
            f"--until {until.isoformat()} is not after --since {since.isoformat()}",
        )
    with store.sessions() as session:
        row = registry.robot_row(session, name)
        if every is None:
            found, buckets = history.estimates(session, row.id, since=since, until=until), []
        else:
            found, buckets = (
                [],
                downsample.downsampled(session, row.id, since=since, until=until, every=every),
            )
    return HistoryListing(
        robot=name, since=since, until=until, every=every, estimates=found, buckets=buckets
    )


def robot_runs(store: Store, name: str, *, limit: int | None = None) -> list[RunRecord]:
    """Return the robot's runs, newest first."""
    with store.sessions() as session:
        row = registry.robot_row(session, name)
        return _runs(session, row.id, name, limit=limit)


def robot_run(session: Session, name: str, run_id: int) -> RunRecord:
    """Return robot ``name``'s run ``run_id`` (in the caller's session); UnknownRun if none."""
    found = _runs(session, registry.robot_row(session, name).id, name, only=run_id)
    if not found:
        raise UnknownRun(name, run_id)
    return found[0]


__all__ = [
    "CalibrationWaiting",
    "HistoryListing",
    "RobotDetail",
    "RunRecord",
    "load_stored_setup",
    "robot_add",
    "robot_calibrate",
    "robot_check",
    "robot_force",
    "robot_history",
    "robot_knock",
    "robot_list",
    "robot_run",
    "robot_runs",
    "robot_show",
]
