"""What a cell controller reports of a robot: events and observed TCP errors, into the monitor.

An **event** (:data:`monitors.drift.EVENTS`): ``collision`` and
``joint_replaced`` may have moved the offsets, so the filter widens them, a
``knock`` alert is raised (it counts in the robot's knock hazard and makes
the jobs since the last check suspect) and a calibration is requested;
``protective_stop`` requests a check; ``power_cycle`` requests a check and
restores the warm-up rate's prior (the arm cooled).

An **observation** is the TCP error the controller measured itself (its
vision, a fixture), with its std: a scalar measurement of the filter
(:func:`monitors.accuracy.observe_position_error`); one that fails the
chi-square test is a knock, as above.

Each report is kept (``controller_events``, append-only) with who reported it
and what it led to, in the same transaction as the new estimate and the
request (and, through ``audit``, the interfaces' audit entry): a report is
applied whole or not at all. A request is a ``planned``
run (:func:`service.store.schedule.forced_requests` serves it in the next
window that holds it); none is added while one that covers it waits (a
planned calibration covers a check).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from calibration.errors import InputError
from monitors.accuracy import observe_position_error
from monitors.drift import EVENTS, DriftFilter, UpdateResult
from service.runs.context import Store
from service.runs.monitor import Monitor, MonitorUpdate
from service.store import registry, schedule
from service.store.models import (
    AlertKind,
    ControllerEvent,
    ControllerEventKind,
    Requester,
    Run,
    RunKind,
    RunState,
)
from service.store.wake import announce

SOURCE = "controller report"
MAX_STD_M = 0.1  # an observation vaguer than 10 cm tells the filter nothing
MAX_ERROR_M = 1.0  # nor does a TCP error over a metre: a wrong unit, most likely
CLOCK_SKEW = timedelta(minutes=5)  # a report may be this far ahead of our clock
KNOCKS = (ControllerEventKind.COLLISION, ControllerEventKind.JOINT_REPLACED)


@dataclass(frozen=True, kw_only=True)
class ReportOutcome:
    """What a report did: the event's id, the new estimate, the run it requested."""

    event_id: int
    kind: str
    at: datetime
    estimate: MonitorUpdate
    request: str | None  # "check", "calibration" or None
    request_run_id: int | None  # the planned run serving it (a new one or one waiting)

    def to_json(self) -> dict[str, object]:
        """Return the outcome as JSON (times ISO 8601 UTC)."""
        return {
            "event_id": self.event_id,
            "kind": self.kind,
            "at": self.at.isoformat(),
            "estimate": self.estimate.to_json(),
            "request": self.request,
            "request_run_id": self.request_run_id,
        }


def event_kinds() -> list[str]:
    """Return the event kinds a controller may report (not ``observation``)."""
    return sorted(EVENTS)


Audit = Callable[[Session, ReportOutcome], None]


def report_event(
    store: Store,
    monitor: Monitor,
    name: str,
    kind: str,
    *,
    at: datetime | None,
    who: str,
    audit: Audit | None = None,
) -> ReportOutcome:
    """Apply event ``kind`` (at ``at``, now if None) reported by ``who`` to robot ``name``."""
    if kind not in EVENTS:
        raise InputError("kind", f"unknown event {kind!r}; expected one of {event_kinds()}")
    return _report(
        store,
        monitor,
        name,
        ControllerEventKind(kind),
        at=at,
        who=who,
        detail={},
        update=lambda filt, _metric, t: filt.event(t, kind),
        audit=audit,
    )


def report_observation(
    store: Store,
    monitor: Monitor,
    name: str,
    *,
    error_m: float,
    std_m: float,
    at: datetime | None,
    who: str,
    audit: Audit | None = None,
) -> ReportOutcome:
    """Apply an observed TCP error ``error_m`` with std ``std_m`` [m] to robot ``name``."""
    for key, value, limit in (("error_m", error_m, MAX_ERROR_M), ("std_m", std_m, MAX_STD_M)):
        if not (isinstance(value, int | float) and math.isfinite(value) and 0 <= value <= limit):
            raise InputError(key, f"expected a length in metres in [0, {limit}], got {value!r}")
    if std_m == 0:
        raise InputError("std_m", "must be > 0: no observation is exact")
    return _report(
        store,
        monitor,
        name,
        ControllerEventKind.OBSERVATION,
        at=at,
        who=who,
        detail={"error_m": float(error_m), "std_m": float(std_m)},
        update=lambda filt, metric, t: observe_position_error(filt, t, error_m, std_m, metric),
        audit=audit,
    )


def _report(
    store: Store,
    monitor: Monitor,
    name: str,
    kind: ControllerEventKind,
    *,
    at: datetime | None,
    who: str,
    detail: dict[str, object],
    update: Callable[[DriftFilter, np.ndarray, datetime], UpdateResult],
    audit: Audit | None,
) -> ReportOutcome:
    now = store.clock()
    when = now if at is None else at
    if when.tzinfo is None:
        raise InputError("at", "a time needs its zone (UTC: a trailing Z or +00:00)")
    if when > now + CLOCK_SKEW:
        raise InputError("at", f"{when.isoformat()} is in the future (now {now.isoformat()})")
    with store.sessions.begin() as session:
        added = registry.robot_row(session, name).created_at
        if when < added:  # the filter would start from then: a wrong date, most likely
            raise InputError(
                "at", f"{when.isoformat()} is before robot {name!r} was added ({added.isoformat()})"
            )
        estimate = monitor.apply(session, name, when, update)
        result = estimate.update
        robot_id = registry.robot_row(session, name).id
        run_id = _request(session, robot_id, result.request, kind, who, now)
        event = ControllerEvent(
            robot_id=robot_id,
            kind=kind.value,
            at=when,
            received_at=now,
            reported_by=who,
            detail=detail | _verdict(result),
            request_run_id=run_id,
        )
        session.add(event)
        announce(session, name)
        if result.knock_suspected or kind in KNOCKS:
            schedule.raise_alert(
                session,
                name,
                AlertKind.KNOCK,
                f"{kind.value} reported by {who} at {when.isoformat()}"[:500],
                at=now,
                run_id=None,
            )
        session.flush()
        outcome = ReportOutcome(
            event_id=event.id,
            kind=kind.value,
            at=when,
            estimate=estimate,
            request=result.request,
            request_run_id=run_id,
        )
        if audit is not None:
            audit(session, outcome)
        return outcome


def _request(
    session: Session,
    robot_id: int,
    request: str | None,
    kind: ControllerEventKind,
    who: str,
    now: datetime,
) -> int | None:
    """Return the planned run serving ``request`` (a waiting one that covers it, or a new one)."""
    if request is None:
        return None
    covering = [RunKind.CALIBRATION.value] + ([RunKind.CHECK.value] if request == "check" else [])
    waiting = session.scalar(
        select(Run.id)
        .where(
            Run.robot_id == robot_id,
            Run.state == RunState.PLANNED.value,
            Run.kind.in_(covering),
        )
        .order_by(Run.created_at, Run.id)
    )
    if waiting is not None:
        return int(waiting)
    run = Run(
        robot_id=robot_id,
        kind=RunKind.CALIBRATION.value if request == "calibration" else RunKind.CHECK.value,
        requested_by=Requester.API.value,
        requester=who,
        reason=f"{kind.value} reported by {who}",
        state=RunState.PLANNED.value,
        created_at=now,
    )
    session.add(run)
    session.flush()
    return run.id


def _verdict(result: UpdateResult) -> dict[str, object]:
    """Return the filter's verdict on a report, for its record."""
    verdict: dict[str, object] = {"knock_suspected": result.knock_suspected}
    if result.nis is not None:
        verdict |= {"nis": result.nis, "limit": result.limit}
    return verdict
