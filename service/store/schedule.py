"""The scheduler's truth in the store: plans and their jobs, bookings, alerts, traceability.

A newer plan for a robot replaces the older ones from its horizon start on:
their jobs that start at or after it are dropped (those already started,
with their traceability recorded, are kept: they happened), and each plan
speaks for its horizon up to the start of a later one (:func:`windows`).
One booking per robot is live (``booked``); booking anew moves the old one.
Forced requests are the robot's runs in state ``planned``.

Traceability: :func:`record_job_start` writes, on each job, the offset
version active when it starts and the estimated TCP error's upper bound
(mean + 2 std). :func:`suspect_jobs` lists the jobs that ran with that bound
over a threshold, or between a detected knock and the check before it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.orm import Session

from service.plan import Job, Plan, Window, free_windows
from service.scheduler import Decision, ForcedRequest
from service.store import registry
from service.store.models import (
    AccuracyEstimate,
    AlertKind,
    Booking,
    BookingState,
    Contact,
    EventKind,
    OffsetVersion,
    PlannedJob,
    ProductionPlan,
    Run,
    RunKind,
    RunState,
    ScheduleAlert,
    VersionEvent,
)
from service.store.records import RegistryError

Clock = Callable[[], datetime]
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


@dataclass(frozen=True, kw_only=True)
class BookingRecord:
    """A booked operation: kind, window, start, deadline, estimate, the job after it."""

    id: int
    robot: str
    kind: str
    state: str
    window: Window
    start: datetime
    deadline: datetime
    duration: timedelta
    reason: str
    request_run_id: int | None


@dataclass(frozen=True, kw_only=True)
class AlertRecord:
    """An alert of the scheduler; ``cleared_at`` None while it stands."""

    id: int
    robot: str
    kind: str
    at: datetime
    reason: str
    run_id: int | None
    cleared_at: datetime | None


# -- plans -------------------------------------------------------------------
def store_plan(session: Session, plan: Plan, *, clock: Clock) -> int:
    """Store ``plan`` for its robot, replacing older plans from its horizon start; return its id."""
    robot = registry.robot_row(session, plan.robot)
    row = ProductionPlan(
        robot_id=robot.id,
        horizon_start=plan.horizon_start,
        horizon_end=plan.horizon_end,
        document=plan.to_json(),
        received_at=clock(),
    )
    session.add(row)
    session.flush()
    session.execute(
        delete(PlannedJob).where(
            PlannedJob.robot_id == robot.id,
            PlannedJob.start_at >= plan.horizon_start,
            PlannedJob.recorded_at.is_(None),
        )
    )
    session.add_all(
        PlannedJob(robot_id=robot.id, plan_id=row.id, job=j.id, start_at=j.start, end_at=j.end)
        for j in plan.jobs
    )
    session.flush()
    return row.id


def windows(session: Session, robot: str, *, since: datetime) -> list[Window]:
    """Return the robot's idle windows ending after ``since``, over all its stored plans."""
    robot_id = registry.robot_row(session, robot).id
    plans = session.scalars(
        select(ProductionPlan)
        .where(ProductionPlan.robot_id == robot_id, ProductionPlan.horizon_end > since)
        .order_by(ProductionPlan.id)
    ).all()
    # A plan speaks for its horizon up to the start of any later plan.
    spans = []
    for k, plan in enumerate(plans):
        end = min([plan.horizon_end] + [p.horizon_start for p in plans[k + 1 :]])
        if end > plan.horizon_start:
            spans.append((plan.horizon_start, end))
    if not spans:
        return []
    # Every job in the spans counts (one that ended before ``since`` still
    # bounds the window ``since`` is in, and makes it warm).
    jobs = stored_jobs(session, robot_id, since=min(start for start, _ in spans))
    return [w for w in free_windows(spans, jobs) if w.end > since]


def horizon_end(session: Session, robot: str) -> datetime | None:
    """Return the end of the robot's latest plan's horizon (None: no plan)."""
    robot_id = registry.robot_row(session, robot).id
    return session.scalar(
        select(ProductionPlan.horizon_end)
        .where(ProductionPlan.robot_id == robot_id)
        .order_by(ProductionPlan.id.desc())
        .limit(1)
    )


def stored_jobs(session: Session, robot_id: int, *, since: datetime) -> list[Job]:
    """Return the robot's jobs ending after ``since`` as plan jobs, in time order."""
    rows = session.scalars(
        select(PlannedJob)
        .where(PlannedJob.robot_id == robot_id, PlannedJob.end_at > since)
        .order_by(PlannedJob.start_at)
    ).all()
    return [Job(id=r.job, start=r.start_at, end=r.end_at) for r in rows]


# -- requests and durations --------------------------------------------------
def forced_requests(session: Session, robot: str) -> list[ForcedRequest]:
    """Return the robot's runs waiting in state ``planned`` as forced requests, oldest first."""
    robot_id = registry.robot_row(session, robot).id
    rows = session.scalars(
        select(Run)
        .where(Run.robot_id == robot_id, Run.state == RunState.PLANNED)
        .order_by(Run.created_at, Run.id)
    ).all()
    return [
        ForcedRequest(kind=r.kind, created_at=r.created_at, run_id=r.id, reason=r.reason)
        for r in rows
    ]


def measured_runs(session: Session, robot: str) -> list[tuple[float | None, int]]:
    """Return (cell_time_s, contacts) of the robot's ended runs, for the per-contact time."""
    robot_id = registry.robot_row(session, robot).id
    counted = (
        select(Run.cell_time_s, func.count(Contact.id))
        .join(Contact, Contact.run_id == Run.id)
        .where(Run.robot_id == robot_id, Run.cell_time_s.is_not(None))
        .where(Run.state.in_([RunState.SUCCEEDED, RunState.REJECTED]))
        .group_by(Run.id, Run.cell_time_s)
    )
    return [(t, int(n)) for t, n in session.execute(counted).all()]


def knock_history(session: Session, robot: str) -> tuple[int, datetime]:
    """Return the robot's flagged knocks (its ``knock`` alerts, cleared or not) and since when.

    The second item is when the robot was added to the store: the start of
    the time its knocks have been observed over (:mod:`monitors.knock_hazard`).
    """
    row = registry.robot_row(session, robot)
    count = session.scalar(
        select(func.count(ScheduleAlert.id)).where(
            ScheduleAlert.robot_id == row.id, ScheduleAlert.kind == AlertKind.KNOCK
        )
    )
    return int(count or 0), row.created_at


def last_check(session: Session, robot: str) -> datetime | None:
    """Return when the robot's last succeeded check or calibration ended."""
    robot_id = registry.robot_row(session, robot).id
    return session.scalar(
        select(func.max(Run.ended_at)).where(
            Run.robot_id == robot_id, Run.state == RunState.SUCCEEDED
        )
    )


# -- bookings ----------------------------------------------------------------
def book(session: Session, robot: str, decision: Decision, *, clock: Clock) -> BookingRecord | None:
    """Apply ``decision``: book its operation (moving the live booking), raise its alert.

    An ``idle`` decision cancels the live booking; an ``alert`` raises a
    ``no_window`` alert (once while it stands) and books the calibration in
    the window it names, if any. Returns the new booking, or None.
    """
    robot_id = registry.robot_row(session, robot).id
    now = clock()
    live = BookingState.MOVED if decision.kind is not None else BookingState.CANCELLED
    session.execute(
        update(Booking)
        .where(Booking.robot_id == robot_id, Booking.state == BookingState.BOOKED)
        .values(state=live)
    )
    if decision.action == "alert":
        raise_alert(session, robot, AlertKind.NO_WINDOW, decision.reason, at=now)
    else:
        clear_alerts(session, robot, AlertKind.NO_WINDOW, at=now)
    kind = decision.kind
    if kind is None or decision.window is None:
        return None
    assert decision.start is not None and decision.deadline is not None
    assert decision.duration is not None
    row = Booking(
        robot_id=robot_id,
        kind=RunKind(kind),
        state=BookingState.BOOKED,
        window_start=decision.window.start,
        window_end=decision.window.end,
        start_at=decision.start,
        deadline=decision.deadline,
        duration_s=decision.duration.total_seconds(),
        before_job=decision.window.before_job,
        reason=decision.reason,
        request_run_id=decision.run_id,
        created_at=now,
    )
    session.add(row)
    session.flush()
    return _booking(row, robot)


def close_started_bookings(session: Session, robot: str) -> int:
    """Mark the robot's ``started`` bookings ``done``; return how many there were.

    For the process that serves the robot, between its own runs: a booking
    still ``started`` then belongs to a run of a process that died (the run
    itself is ``aborted`` by the recovery at start).
    """
    robot_id = registry.robot_row(session, robot).id
    result = session.execute(
        update(Booking)
        .where(Booking.robot_id == robot_id, Booking.state == BookingState.STARTED)
        .values(state=BookingState.DONE)
    )
    return int(result.rowcount or 0)  # type: ignore[attr-defined]


def live_booking(session: Session, robot: str) -> BookingRecord | None:
    """Return the robot's booked operation waiting for its window, if any."""
    robot_id = registry.robot_row(session, robot).id
    row = session.scalar(
        select(Booking).where(Booking.robot_id == robot_id, Booking.state == BookingState.BOOKED)
    )
    return None if row is None else _booking(row, robot)


def set_booking_state(session: Session, booking_id: int, state: BookingState) -> None:
    """Move a booking to ``state`` (``started`` when its run begins, ``done`` after)."""
    session.get_one(Booking, booking_id).state = BookingState(state)


def rebook_on_plan_change(
    session: Session,
    robot: str,
    decide_again: Callable[[list[Window]], Decision],
    *,
    stop_s: float,
    clock: Clock,
) -> BookingRecord | None:
    """Keep the live booking if the plan still leaves it room, else book ``decide_again``'s.

    The booking keeps its start when the window around it (the plan as now
    stored) still holds its estimate before the window's deadline (end minus
    ``stop_s``), its deadline updated to that window; otherwise the policy
    decides again over the new windows and that decision is booked (a later
    window, or an alert).
    """
    current = live_booking(session, robot)
    now = clock()
    found = windows(session, robot, since=now)
    if current is not None:
        for window in found:
            deadline = window.end - timedelta(seconds=stop_s)
            start = max(current.start, now)
            if window.start <= start and start + current.duration <= deadline:
                row = session.get_one(Booking, current.id)
                row.window_start, row.window_end = window.start, window.end
                row.deadline, row.start_at, row.before_job = deadline, start, window.before_job
                session.flush()
                return _booking(row, robot)
    return book(session, robot, decide_again(found), clock=clock)


def _booking(row: Booking, robot: str) -> BookingRecord:
    return BookingRecord(
        id=row.id,
        robot=robot,
        kind=row.kind,
        state=row.state,
        window=Window(start=row.window_start, end=row.window_end, before_job=row.before_job),
        start=row.start_at,
        deadline=row.deadline,
        duration=timedelta(seconds=row.duration_s),
        reason=row.reason,
        request_run_id=row.request_run_id,
    )


# -- alerts ------------------------------------------------------------------
def raise_alert(
    session: Session,
    robot: str,
    kind: AlertKind,
    reason: str,
    *,
    at: datetime,
    run_id: int | None = None,
) -> AlertRecord:
    """Record an alert; a ``no_window`` alert already standing is kept (its reason updated)."""
    robot_id = registry.robot_row(session, robot).id
    row = None
    if kind == AlertKind.NO_WINDOW:
        row = session.scalar(
            select(ScheduleAlert).where(
                ScheduleAlert.robot_id == robot_id,
                ScheduleAlert.kind == kind,
                ScheduleAlert.cleared_at.is_(None),
            )
        )
    if row is None:
        row = ScheduleAlert(robot_id=robot_id, kind=AlertKind(kind), at=at, reason=reason)
        session.add(row)
    row.reason, row.run_id = reason, run_id
    session.flush()
    return _alert(row, robot)


def calibration_hold(session: Session, robot: str, *, at: datetime) -> AlertRecord | None:
    """Return the standing ``calibration_rejected`` alert that holds automatic calibrations.

    A version activated (or rolled back to) after it was raised clears it (at
    ``at``): an operator has acted, or a calibration has passed its gates.
    """
    standing = [a for a in alerts(session, robot) if a.kind == AlertKind.CALIBRATION_REJECTED]
    if not standing:
        return None
    robot_id = registry.robot_row(session, robot).id
    moved = session.scalar(
        select(func.max(VersionEvent.at))
        .join(OffsetVersion, VersionEvent.version_id == OffsetVersion.id)
        .where(OffsetVersion.robot_id == robot_id)
        .where(VersionEvent.kind.in_([EventKind.ACTIVATE.value, EventKind.ROLLBACK.value]))
    )
    if moved is not None and moved > max(a.at for a in standing):
        clear_alerts(session, robot, AlertKind.CALIBRATION_REJECTED, at=at)
        return None
    return standing[-1]


def requested_by(session: Session, run_ids: Sequence[int]) -> dict[int, str]:
    """Return who asked for each planned run (``operator``, ``scheduler``, ...)."""
    rows = session.execute(select(Run.id, Run.requested_by).where(Run.id.in_(run_ids))).all()
    return {int(i): str(by) for i, by in rows}


def clear_alerts(session: Session, robot: str, kind: AlertKind, *, at: datetime) -> int:
    """Clear the robot's standing alerts of ``kind``; return how many."""
    robot_id = registry.robot_row(session, robot).id
    result = session.execute(
        update(ScheduleAlert)
        .where(
            ScheduleAlert.robot_id == robot_id,
            ScheduleAlert.kind == kind,
            ScheduleAlert.cleared_at.is_(None),
        )
        .values(cleared_at=at)
    )
    return int(getattr(result, "rowcount", 0) or 0)


def alerts(session: Session, robot: str, *, standing: bool = True) -> list[AlertRecord]:
    """Return the robot's alerts (only those not cleared when ``standing``), oldest first."""
    robot_id = registry.robot_row(session, robot).id
    query = select(ScheduleAlert).where(ScheduleAlert.robot_id == robot_id)
    if standing:
        query = query.where(ScheduleAlert.cleared_at.is_(None))
    rows = session.scalars(query.order_by(ScheduleAlert.at, ScheduleAlert.id)).all()
    return [_alert(r, robot) for r in rows]


def _alert(row: ScheduleAlert, robot: str) -> AlertRecord:
    return AlertRecord(
        id=row.id,
        robot=robot,
        kind=row.kind,
        at=row.at,
        reason=row.reason,
        run_id=row.run_id,
        cleared_at=row.cleared_at,
    )


# -- traceability ------------------------------------------------------------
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
