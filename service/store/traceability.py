"""Traceability: each production job with the offset version active and the error bound.

:func:`record_job_start` writes, on each job, the offset version active when
it started and the estimated TCP error's upper bound (mean + 2 std); the
daemon records each job at the first tick after its start
(:func:`unrecorded_jobs`). :func:`suspect_jobs` lists the jobs to inspect:
the bound over the threshold, or run between the check before a knock and
the check that found it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import datetime

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from service.scheduling.plan import Job
from service.store import registry
from service.store.models import (
    AccuracyEstimate,
    AlertKind,
    OffsetVersion,
    PlannedJob,
    Run,
    RunKind,
    RunState,
)
from service.store.registry import RegistryError
from service.store.schedule import AlertRecord, alerts

BOUND_STDS = 2.0  # the error's upper bound: mean + 2 std


@dataclass(frozen=True, kw_only=True)
class JobRecord:
    """A stored production job and its traceability (None until its start is recorded)."""

    robot: str
    job: str
    start: datetime
    end: datetime
    version: int | None
    error_bound_m: float | None
    suspect: str | None = None  # why the job is suspect, when asked

    def to_json(self) -> dict[str, object]:
        """Return the job as a JSON-ready dict (times ISO UTC, SI)."""
        return {
            "robot": self.robot,
            "job": self.job,
            "start": self.start.isoformat(),
            "end": self.end.isoformat(),
            "version": self.version,
            "error_bound_m": self.error_bound_m,
            "suspect": self.suspect,
        }


def record_job_start(
    session: Session, robot: str, job: str, *, at: datetime, error_bound_m: float | None = None
) -> JobRecord:
    """Write on ``job`` the active version and the error bound (given, else the last estimate's).

    The last estimate at or before ``at`` gives ``tcp_error_m + 2 tcp_error_std_m``
    when no bound is given; with no estimate the bound stays unknown (None).
    """
    robot_row = registry.robot_row(session, robot)
    row = session.scalar(
        select(PlannedJob)
        .where(PlannedJob.robot_id == robot_row.id, PlannedJob.job == job)
        .order_by(PlannedJob.plan_id.desc())
    )
    if row is None:
        raise RegistryError(f"robot {robot!r}", f"no planned job {job!r}")
    active = registry.active_version(session, robot)
    row.version_id = session.scalar(
        select(OffsetVersion.id).where(
            OffsetVersion.robot_id == robot_row.id, OffsetVersion.version == active.version
        )
    )
    if error_bound_m is None:
        last = session.execute(
            select(AccuracyEstimate.tcp_error_m, AccuracyEstimate.tcp_error_std_m)
            .where(AccuracyEstimate.robot_id == robot_row.id, AccuracyEstimate.t <= at)
            .order_by(AccuracyEstimate.t.desc())
            .limit(1)
        ).first()
        if last is not None:
            error_bound_m = last[0] + BOUND_STDS * last[1]
    row.error_bound_m, row.recorded_at = error_bound_m, at
    session.flush()
    return _job(row, robot, active.version)


def unrecorded_jobs(session: Session, robot: str, *, until: datetime) -> list[Job]:
    """Return the robot's jobs started by ``until`` whose start is not recorded yet, by start."""
    robot_id = registry.robot_row(session, robot).id
    rows = session.scalars(
        select(PlannedJob)
        .where(
            PlannedJob.robot_id == robot_id,
            PlannedJob.start_at <= until,
            PlannedJob.recorded_at.is_(None),
        )
        .order_by(PlannedJob.start_at, PlannedJob.id)
    ).all()
    return [Job(id=r.job, start=r.start_at, end=r.end_at) for r in rows]


def jobs(session: Session, robot: str) -> list[JobRecord]:
    """Return the robot's stored jobs in time order, with their traceability."""
    robot_id = registry.robot_row(session, robot).id
    rows = session.execute(
        select(PlannedJob, OffsetVersion.version)
        .outerjoin(OffsetVersion, OffsetVersion.id == PlannedJob.version_id)
        .where(PlannedJob.robot_id == robot_id)
        .order_by(PlannedJob.start_at, PlannedJob.id)
    ).all()
    return [_job(row, robot, version) for row, version in rows]


def suspect_jobs(session: Session, robot: str, threshold_m: float) -> list[JobRecord]:
    """Return the jobs that ran with the error bound over ``threshold_m`` or across a knock.

    A knock alert at ``t`` (the check that found it) makes suspect every
    recorded job overlapping the span from the check before it to ``t``.
    """
    robot_id = registry.robot_row(session, robot).id
    spans = [
        (_check_before(session, robot_id, knock), knock.at)
        for knock in alerts(session, robot, standing=False)
        if knock.kind == AlertKind.KNOCK
    ]
    found = []
    for record in jobs(session, robot):
        if record.version is None:
            continue  # not run yet (or not recorded): nothing to inspect
        why = _suspect_reason(record, threshold_m, spans)
        if why is not None:
            found.append(replace(record, suspect=why))
    return found


def _suspect_reason(
    record: JobRecord, threshold_m: float, spans: Sequence[tuple[datetime | None, datetime]]
) -> str | None:
    """Return why ``record`` is suspect, or None."""
    if record.error_bound_m is not None and record.error_bound_m > threshold_m:
        return (
            f"error bound {record.error_bound_m * 1e3:.3f} mm over the threshold "
            f"{threshold_m * 1e3:.3f} mm"
        )
    for checked, knock in spans:
        if record.start < knock and (checked is None or record.end > checked):
            since = "the first check" if checked is None else checked.isoformat()
            return f"ran between {since} and the knock detected at {knock.isoformat()}"
    return None


def _check_before(session: Session, robot_id: int, knock: AlertRecord) -> datetime | None:
    """Return when the last succeeded run before the knock's check ended (None: none before)."""
    at = knock.at
    if knock.run_id is not None:
        found = session.get_one(Run, knock.run_id)
        at = found.started_at or found.created_at
    return session.scalar(
        select(func.max(Run.ended_at)).where(
            Run.robot_id == robot_id,
            Run.state == RunState.SUCCEEDED,
            Run.ended_at < at,
            or_(Run.kind == RunKind.CHECK, Run.kind == RunKind.CALIBRATION),
        )
    )


def _job(row: PlannedJob, robot: str, version: int | None) -> JobRecord:
    return JobRecord(
        robot=robot,
        job=row.job,
        start=row.start_at,
        end=row.end_at,
        version=version if row.version_id is not None else None,
        error_bound_m=row.error_bound_m,
    )
