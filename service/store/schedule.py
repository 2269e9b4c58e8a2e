"""The scheduler's truth in the store: plans and their jobs, bookings, alerts.

A newer plan for a robot replaces the older ones from its horizon start on:
their jobs that start at or after it are dropped (those already started,
with their traceability recorded, are kept: they happened), and each plan
speaks for its horizon up to the start of a later one (:func:`windows`).
One booking per robot is live (``booked``); booking anew moves the old one.
Forced requests are the robot's runs in state ``planned``.

The jobs' traceability (version, error bound, suspect jobs) is in
:mod:`service.store.traceability`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session, aliased

from service.core.clock import Clock
from service.scheduling.decision import Decision, ForcedRequest
from service.scheduling.plan import Job, Plan, Window, free_windows
from service.store import registry
from service.store.models import (
    AlertKind,
    Booking,
    BookingState,
    Contact,
    EventKind,
    OffsetVersion,
    PlannedJob,
    ProductionPlan,
    Requester,
    Run,
    RunKind,
    RunState,
    ScheduleAlert,
    VersionEvent,
)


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
        ForcedRequest(
            kind=r.kind,
            created_at=r.created_at,
            run_id=r.id,
            reason=r.reason,
            at_once=r.requested_by != Requester.SCHEDULER,  # the monitor's: see decide
        )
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


def spent_runs(
    session: Session, robot: str, *, since: datetime, now: datetime
) -> list[tuple[datetime, timedelta]]:
    """Return (start, robot time) of the service's own runs started after ``since`` (the budget's).

    Its own: requested by the scheduler (the policy's and the monitor's), not
    serving a person's request (an operator's, a controller's; revision
    0009). A run still going counts until ``now``.
    """
    robot_id = registry.robot_row(session, robot).id
    served = aliased(Run)
    rows = session.execute(
        select(Run.started_at, Run.ended_at)
        .outerjoin(served, served.id == Run.serves_run_id)
        .where(
            Run.robot_id == robot_id,
            Run.requested_by == Requester.SCHEDULER,
            Run.started_at.is_not(None),
            Run.started_at > since,
            (served.id.is_(None)) | (served.requested_by == Requester.SCHEDULER),
        )
    ).all()
    return [(start, (end or now) - start) for start, end in rows if start is not None]


def recent_robot_times(
    session: Session, robot: str, *, last: int = 40
) -> list[tuple[str, timedelta]]:
    """Return (kind, robot time) of the robot's ``last`` succeeded runs, newest first."""
    robot_id = registry.robot_row(session, robot).id
    rows = session.execute(
        select(Run.kind, Run.started_at, Run.ended_at)
        .where(
            Run.robot_id == robot_id,
            Run.state == RunState.SUCCEEDED,
            Run.started_at.is_not(None),
            Run.ended_at.is_not(None),
        )
        .order_by(Run.ended_at.desc())
        .limit(last)
    ).all()
    return [(str(kind), end - start) for kind, start, end in rows if start and end]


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


def plan_horizons(session: Session, robot: str) -> list[tuple[datetime, datetime]]:
    """Return the horizons of the robot's stored plans, (start, end), in no order."""
    robot_id = registry.robot_row(session, robot).id
    spans = session.execute(
        select(ProductionPlan.horizon_start, ProductionPlan.horizon_end).where(
            ProductionPlan.robot_id == robot_id
        )
    ).all()
    return [(a, b) for a, b in spans]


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
