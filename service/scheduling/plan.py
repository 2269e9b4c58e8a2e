"""The cell controller's production plan: its jobs, parsed strictly, and the idle windows between.

A plan (ARCHITECTURE.md) is JSON::

    {"robot": "cell7-ur5",
     "horizon": {"start": "2026-12-14T06:00:00Z", "end": "2026-12-14T14:00:00Z"},
     "jobs": [{"id": "J1042", "start": "2026-12-14T06:00:00Z", "end": "2026-12-14T06:45:00Z"}]}

Times are ISO 8601 with a zone (a naive time is refused: a plan read in
another zone would move every job); jobs lie inside the horizon, do not
overlap, and have unique ids. The idle windows are the gaps between the jobs
inside the horizon, with the horizon's start and end as the outer edges. A
window that follows a job is *warm*: the arm has just worked, its gearboxes
are at their running temperature.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from itertools import pairwise
from typing import Any

from calibration.errors import InputError
from service.core.clock import iso

SOURCE = "plan"
JOB_ID_LENGTH = 200  # a job id's characters at most; the store's column is sized from it
# A plan's times lie in these years: far from the ends of datetime, so that the
# windows, durations and deadlines computed from them never overflow.
EARLIEST = datetime(1970, 1, 1, tzinfo=UTC)
LATEST = datetime(9000, 1, 1, tzinfo=UTC)


@dataclass(frozen=True, kw_only=True)
class Job:
    """A planned production job of the robot: its id and interval (aware UTC)."""

    id: str
    start: datetime
    end: datetime


@dataclass(frozen=True, kw_only=True)
class Plan:
    """A robot's production plan over ``[horizon_start, horizon_end]``, jobs in time order."""

    robot: str
    horizon_start: datetime
    horizon_end: datetime
    jobs: tuple[Job, ...]

    def to_json(self) -> dict[str, object]:
        """Return the plan in the cell controller's format (times ISO UTC)."""
        return {
            "robot": self.robot,
            "horizon": {"start": iso(self.horizon_start), "end": iso(self.horizon_end)},
            "jobs": [{"id": j.id, "start": iso(j.start), "end": iso(j.end)} for j in self.jobs],
        }


@dataclass(frozen=True, kw_only=True)
class Window:
    """An idle window ``[start, end)``; ``after_job``/``before_job`` the jobs around it."""

    start: datetime
    end: datetime
    after_job: str | None = None
    before_job: str | None = None

    @property
    def length(self) -> timedelta:
        """Return the window's length."""
        return self.end - self.start

    @property
    def warm(self) -> bool:
        """Return whether the window follows a job (the arm warm from production)."""
        return self.after_job is not None


def parse_plan(document: str | dict[str, Any], *, robot: str, source: str = SOURCE) -> Plan:
    """Return the plan in ``document`` (JSON text or parsed), checked strictly for ``robot``.

    Raises
    ------
    InputError
        Naming the field or job that is wrong: not JSON, a missing or extra
        field, a naive or unreadable time, another robot's plan, a job outside
        the horizon, two jobs that overlap, an id given twice.
    """
    data = _loaded(document, source)
    _keys(data, {"robot", "horizon", "jobs"}, "the plan", source)
    if data["robot"] != robot:
        raise InputError(source, f"the plan is for robot {data['robot']!r}, not {robot!r}")
    horizon = data["horizon"]
    if not isinstance(horizon, dict):
        raise InputError(source, "horizon must be an object with start and end")
    _keys(horizon, {"start", "end"}, "horizon", source)
    start = _time(horizon["start"], "horizon.start", source)
    end = _time(horizon["end"], "horizon.end", source)
    if end <= start:
        raise InputError(source, f"horizon.end {iso(end)} is not after horizon.start {iso(start)}")
    if not isinstance(data["jobs"], list):
        raise InputError(source, "jobs must be a list")
    jobs = [_job(item, k, source) for k, item in enumerate(data["jobs"])]
    _check_jobs(jobs, start, end, source)
    return Plan(
        robot=robot,
        horizon_start=start,
        horizon_end=end,
        jobs=tuple(sorted(jobs, key=lambda j: j.start)),
    )


def idle_windows(plan: Plan) -> list[Window]:
    """Return the gaps between ``plan``'s jobs inside its horizon, in time order (none empty)."""
    return free_windows([(plan.horizon_start, plan.horizon_end)], plan.jobs)


def free_windows(covered: Sequence[tuple[datetime, datetime]], jobs: Sequence[Job]) -> list[Window]:
    """Return the parts of the ``covered`` intervals no job occupies, in time order.

    ``covered``: the spans some plan speaks for (outside them nothing is
    known, so nothing is idle); jobs may come from several plans. A window
    names the job that ends at its start (warm) and the one at its end.
    """
    ordered = sorted(jobs, key=lambda j: j.start)
    windows: list[Window] = []
    for span_start, span_end in sorted(covered):
        edge, previous = span_start, _ending_at(ordered, span_start)
        for job in ordered:
            if job.end <= edge or job.start >= span_end:
                continue
            if job.start > edge:
                windows.append(
                    Window(start=edge, end=job.start, after_job=previous, before_job=job.id)
                )
            edge, previous = max(edge, job.end), job.id
        if span_end > edge:
            windows.append(Window(start=edge, end=span_end, after_job=previous))
    return _merged(windows)


def _merged(windows: list[Window]) -> list[Window]:
    """Return ``windows`` with the ones that touch (two plans' spans meeting) joined."""
    merged: list[Window] = []
    for window in windows:
        if merged and merged[-1].end >= window.start:
            last = merged[-1]
            merged[-1] = Window(
                start=last.start,
                end=max(last.end, window.end),
                after_job=last.after_job,
                before_job=window.before_job,
            )
        else:
            merged.append(window)
    return merged


def _ending_at(jobs: Sequence[Job], moment: datetime) -> str | None:
    """Return the id of a job that ends exactly at ``moment`` (the arm warm then), if any."""
    return next((j.id for j in jobs if j.end == moment), None)


def _loaded(document: str | dict[str, Any], source: str) -> dict[str, Any]:
    """Return the plan's top-level object."""
    if isinstance(document, str):
        try:
            document = json.loads(document)
        except json.JSONDecodeError as exc:
            raise InputError(source, f"not JSON: {exc.msg}", exc.lineno) from None
    if not isinstance(document, dict):
        raise InputError(source, "a plan must be a JSON object with robot, horizon and jobs")
    return document


def _keys(data: dict[str, Any], expected: set[str], what: str, source: str) -> None:
    """Refuse a missing or an unknown field of ``what``."""
    missing, extra = expected - data.keys(), data.keys() - expected
    if missing:
        raise InputError(source, f"{what} lacks {', '.join(sorted(missing))}")
    if extra:
        raise InputError(source, f"{what} has unknown field(s) {', '.join(sorted(extra))}")


def _time(value: object, field: str, source: str) -> datetime:
    """Return ``value`` as an aware UTC time; refuse a naive or malformed one."""
    if not isinstance(value, str):
        raise InputError(source, f"{field} must be an ISO 8601 time string, got {value!r}")
    try:
        moment = datetime.fromisoformat(value)
    except ValueError:
        raise InputError(source, f"{field} is not an ISO 8601 time: {value!r}") from None
    if moment.tzinfo is None or moment.utcoffset() is None:
        raise InputError(source, f"{field} {value!r} has no zone (write Z or +hh:mm)")
    if not EARLIEST <= moment < LATEST:  # compared aware: no conversion that could overflow
        raise InputError(
            source, f"{field} {value!r} is not between {EARLIEST.year} and {LATEST.year}"
        )
    return moment.astimezone(UTC)


def _job(item: object, k: int, source: str) -> Job:
    """Return the ``k``-th job of the list."""
    if not isinstance(item, dict):
        raise InputError(source, f"jobs[{k}] must be an object with id, start and end")
    name = item.get("id")
    label = f"job {name!r}" if isinstance(name, str) and name else f"jobs[{k}]"
    _keys(item, {"id", "start", "end"}, label, source)
    if not isinstance(name, str) or not name.strip():
        raise InputError(source, f"jobs[{k}].id must be a non-empty string, got {name!r}")
    if len(name) > JOB_ID_LENGTH or not name.isprintable():
        raise InputError(
            source,
            f"jobs[{k}].id must be printable text of at most {JOB_ID_LENGTH} characters",
        )
    start = _time(item["start"], f"{label}.start", source)
    end = _time(item["end"], f"{label}.end", source)
    if end <= start:
        raise InputError(source, f"{label} ends ({iso(end)}) before it starts ({iso(start)})")
    return Job(id=name, start=start, end=end)


def _check_jobs(jobs: list[Job], start: datetime, end: datetime, source: str) -> None:
    """Refuse a job outside the horizon, two jobs with one id, or two that overlap."""
    seen: set[str] = set()
    for job in jobs:
        if job.id in seen:
            raise InputError(source, f"job id {job.id!r} is given twice")
        seen.add(job.id)
        if job.start < start or job.end > end:
            raise InputError(
                source,
                f"job {job.id!r} ({iso(job.start)} to {iso(job.end)}) is outside the horizon "
                f"{iso(start)} to {iso(end)}",
            )
    ordered = sorted(jobs, key=lambda j: j.start)
    for first, second in pairwise(ordered):
        if second.start < first.end:
            raise InputError(
                source, f"jobs {first.id!r} and {second.id!r} overlap (at {iso(second.start)})"
            )
