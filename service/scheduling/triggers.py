"""The daemon's APScheduler 3.x triggers, derived from the store's truth and never stored.

:func:`wakeups` derives them from the idle windows and the live booking;
:func:`install_triggers` puts them in the scheduler as one-off date triggers;
the daemon rebuilds them after every tick (:meth:`service.daemon.loop.Daemon.ticks`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

from apscheduler.schedulers.base import BaseScheduler
from apscheduler.triggers.date import DateTrigger

from service.core.clock import iso
from service.scheduling.config import SchedulerConfig
from service.scheduling.plan import Window


@dataclass(frozen=True, kw_only=True)
class Wakeup:
    """When the daemon must act: decide at a window's start, or start a booked run.

    ``grace``: how late it may still fire (APScheduler's ``misfire_grace_time``);
    past that the moment is missed, not run late (a window's slack, or a
    booking's time before its run would no longer fit).
    """

    id: str
    at: datetime
    grace: timedelta


def wakeups(
    now: datetime,
    windows: Sequence[Window],
    booking: tuple[datetime, datetime, timedelta] | None,
    config: SchedulerConfig,
) -> list[Wakeup]:
    """Return the daemon's triggers from the store's truth: window starts and the booking.

    ``booking``: the live booking's (start, deadline, duration), if any. A
    window already open counts from ``now``. Rebuilt at every start and after
    every change, never stored themselves.
    """
    stop = timedelta(seconds=config.stop_s)
    found = []
    for window in windows:
        at = max(window.start, now)
        if window.end - stop > at:
            found.append(
                Wakeup(id=f"window {iso(window.start)}", at=at, grace=window.end - stop - at)
            )
    if booking is not None:
        start, deadline, duration = booking
        slack = deadline - duration - max(start, now)
        if slack >= timedelta(0):
            found.append(Wakeup(id=f"booking {iso(start)}", at=max(start, now), grace=slack))
    return sorted(found, key=lambda w: w.at)


def install_triggers(
    apscheduler: BaseScheduler,
    found: Sequence[Wakeup],
    call: Callable[[Wakeup], None],
    jobstore: str = "default",
) -> None:
    """Replace the jobs of ``apscheduler``'s ``jobstore`` by one-off date triggers at ``found``.

    APScheduler 3.x. ``coalesce`` and ``max_instances=1``: a trigger fires
    once, never twice at a time; one past its grace is missed, not run late.
    Jobs of other jobstores (the daemon's interval tick) stay.
    """
    apscheduler.remove_all_jobs(jobstore=jobstore)
    for wakeup in found:
        apscheduler.add_job(
            call,
            DateTrigger(run_date=wakeup.at),
            args=[wakeup],
            id=wakeup.id,
            jobstore=jobstore,
            misfire_grace_time=max(1, int(wakeup.grace.total_seconds())),
            coalesce=True,
            max_instances=1,
            replace_existing=True,
        )
