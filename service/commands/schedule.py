"""The schedule commands as typed functions: store a production plan, list a robot's jobs.

``zerocal robot plan NAME plan.json`` calls :func:`robot_plan`; ``zerocal robot
jobs NAME [--suspect]`` calls :func:`robot_jobs`. Both take an open
:class:`service.runs.context.Store` and return records, never text. A plan
that changes the windows re-plans the live booking (a booking whose window
shrank below its estimate moves, or becomes an alert) when the caller gives
the policy to decide again with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from calibration.errors import InputError
from service.runs.context import Store
from service.scheduling.config import SchedulerConfig
from service.scheduling.decision import Decision
from service.scheduling.plan import Plan, Window, parse_plan
from service.store import schedule, traceability
from service.store.schedule import BookingRecord
from service.store.traceability import JobRecord
from service.store.wake import announce


@dataclass(frozen=True, kw_only=True)
class PlanStored:
    """What storing a plan did: its id, the plan, its windows, the booking after re-planning."""

    plan_id: int
    plan: Plan
    windows: list[Window]
    booking: BookingRecord | None

    def to_json(self) -> dict[str, object]:
        """Return the stored plan and its idle windows as a JSON-ready dict."""
        return {
            "plan_id": self.plan_id,
            "plan": self.plan.to_json(),
            "windows": [
                {
                    "start": w.start.isoformat(),
                    "end": w.end.isoformat(),
                    "after_job": w.after_job,
                    "before_job": w.before_job,
                }
                for w in self.windows
            ],
            "booking": None
            if self.booking is None
            else {
                "kind": self.booking.kind,
                "start": self.booking.start.isoformat(),
                "deadline": self.booking.deadline.isoformat(),
                "duration_s": self.booking.duration.total_seconds(),
            },
        }


def robot_plan(
    store: Store,
    name: str,
    path: Path,
    *,
    decide_again: Callable[[list[Window]], Decision] | None = None,
    config: SchedulerConfig | None = None,
) -> PlanStored:
    """Store the plan in ``path`` for robot ``name`` (replacing older ones from its start).

    With ``decide_again`` (the policy over the robot's current risk, as the
    daemon builds it) the live booking is re-planned in the same transaction.

    Raises
    ------
    InputError
        The file cannot be read, or the plan is wrong (naming the job or field).
    UnknownRobot
        No robot ``name`` in the store.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror}") from exc
    return robot_plan_document(
        store, name, text, source=str(path), decide_again=decide_again, config=config
    )


def robot_plan_document(
    store: Store,
    name: str,
    document: str | dict[str, Any],
    *,
    source: str,
    decide_again: Callable[[list[Window]], Decision] | None = None,
    config: SchedulerConfig | None = None,
    audit: Callable[[Session, PlanStored], None] | None = None,
) -> PlanStored:
    """Store the plan ``document`` (JSON text or parsed; errors name ``source``) for ``name``.

    As :func:`robot_plan`; ``audit`` (the interfaces' audit log) is called in
    the same transaction with what was stored.
    """
    plan = parse_plan(document, robot=name, source=source)
    stop_s = (config or SchedulerConfig()).stop_s
    with store.sessions.begin() as session:
        plan_id = schedule.store_plan(session, plan, clock=store.clock)
        announce(session, name)
        booking = None
        if decide_again is not None:
            booking = schedule.rebook_on_plan_change(
                session, name, decide_again, stop_s=stop_s, clock=store.clock
            )
        found = schedule.windows(session, name, since=plan.horizon_start)
        stored = PlanStored(plan_id=plan_id, plan=plan, windows=found, booking=booking)
        if audit is not None:
            audit(session, stored)
    return stored


def robot_jobs(
    store: Store, name: str, *, suspect: bool = False, threshold_m: float | None = None
) -> list[JobRecord]:
    """Return robot ``name``'s jobs, or with ``suspect`` only those to inspect.

    Suspect: run while the error's upper bound was over ``threshold_m`` [m],
    or between a detected knock and the check before it.

    Raises
    ------
    InputError
        ``suspect`` without a positive ``threshold_m``.
    """
    if suspect and (threshold_m is None or not threshold_m > 0):
        raise InputError("--threshold", f"a positive threshold [m] is needed, got {threshold_m!r}")
    with store.sessions() as session:
        if suspect:
            assert threshold_m is not None
            return traceability.suspect_jobs(session, name, threshold_m)
        return traceability.jobs(session, name)
