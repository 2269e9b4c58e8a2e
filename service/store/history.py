"""The accuracy-estimate history of a robot: add estimates, read them back, downsample them.

An estimate is the drift filter's predicted TCP error of a robot at time
``t`` [m], its standard deviation [m] and the filter state behind it. A year
of one-minute estimates is half a million rows per robot, so reads ask the
database for what they show: the latest row by the ``(robot_id, t)`` index,
a time range by the same index, and a downsampled history aggregated in SQL
(one row per interval that has data), never the rows themselves. The index on
``(robot_id, t, tcp_error_m, tcp_error_std_m)`` covers these reads (revision
0004). PostgreSQL groups the rows by ``date_bin``; SQLite would sort them all
for a GROUP BY, so there each interval of the calendar is looked up in the
index instead (see ``_PROBES``), unless there are more than :data:`MAX_PROBES`
intervals, when it groups too.

Buckets are aligned to the Unix epoch (UTC) in whole multiples of ``every``:
with ``every`` = 1 h a bucket starts on the hour, with 1 d at midnight UTC.

The caller owns the transaction: :func:`add_estimates` flushes but never
commits, and writes all of its rows or none (a savepoint), even when the rows
are streamed and a bad one comes late. Times are aware UTC.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, Select, bindparam, func, insert, literal_column, select, text
from sqlalchemy.orm import Session

from calibration.errors import InputError
from service.store.models import AccuracyEstimate, Robot
from service.store.records import UnknownRobot
from service.store.types import UTCDateTime

__all__ = [
    "CHUNK_ROWS",
    "MAX_EVERY",
    "MAX_PROBES",
    "EstimateBucket",
    "EstimateRecord",
    "HistoryError",
    "add_estimates",
    "downsampled",
    "estimate_by_id",
    "estimate_rows",
    "estimates",
    "latest_estimate",
    "latest_estimate_id",
    "parse_every",
    "robot_id_of",
]

CHUNK_ROWS = 5_000  # rows per INSERT statement: bounded memory for any length of input
MAX_EVERY = timedelta(days=366)  # one bucket a year at the coarsest
EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
MAX_PROBES = 200_000  # SQLite: calendar intervals probed at most, else one GROUP BY
_UNITS = {"s": 1, "m": 60, "min": 60, "h": 3600, "d": 86400}
_EVERY = re.compile(r"\s*(\d+)\s*(s|min|m|h|d)\s*")


class HistoryError(InputError):
    """An estimate, a time range or an interval that cannot be stored or asked for."""


@dataclass(frozen=True, kw_only=True)
class EstimateRecord:
    """One accuracy estimate of a robot, as stored.

    Attributes
    ----------
    t : datetime
        When the estimate holds (aware UTC).
    tcp_error_m, tcp_error_std_m : float
        Predicted TCP error and its standard deviation [m].
    filter_state : dict or None
        The filter state behind it; only in the full-row form
        (:func:`latest_estimate`, or :func:`estimates` with ``with_state``).
    state_version : int or None
        Format of ``filter_state``; None when ``filter_state`` is.
    """

    t: datetime
    tcp_error_m: float
    tcp_error_std_m: float
    filter_state: dict[str, Any] | None = None
    state_version: int | None = None


@dataclass(frozen=True, kw_only=True)
class EstimateBucket:
    """The estimates of a robot in one interval ``[start, end)`` that has data.

    Attributes
    ----------
    start, end : datetime
        The interval (aware UTC); ``start`` is a whole multiple of ``every``
        after the Unix epoch and ``end - start == every``.
    n : int
        How many estimates fall in it (at least 1).
    tcp_error_mean_m, tcp_error_max_m : float
        Mean and largest predicted TCP error over them [m].
    tcp_error_std_m : float
        The standard deviation of the *last* estimate in the interval [m]
        (of several at that same last time, the largest): the filter's
        uncertainty where the interval ends, not a spread of the interval's
        errors (those are ``mean`` and ``max``).
    last_t : datetime
        Time of the last estimate in the interval (aware UTC).
    """

    start: datetime
    end: datetime
    n: int
    tcp_error_mean_m: float
    tcp_error_max_m: float
    tcp_error_std_m: float
    last_t: datetime


def parse_every(text: str) -> timedelta:
    """Return the interval that ``text`` names: ``30s``, ``15min`` (or ``15m``), ``1h``, ``1d``.

    One whole number and one unit; more than zero and at most :data:`MAX_EVERY`.
    Raises :class:`HistoryError` naming the value otherwise.
    """
    match = _EVERY.fullmatch(text) if isinstance(text, str) else None
    if match is None:
        raise HistoryError(
            f"interval {text!r}", "expected a whole number and a unit: 30s, 15min, 1h, 1d"
        )
    every = timedelta(seconds=int(match[1]) * _UNITS[match[2]])
    return _checked_every(every, f"interval {text!r}")


def _checked_every(every: timedelta, source: str) -> timedelta:
    if not isinstance(every, timedelta):
        raise HistoryError(source, f"expected a timedelta, got {type(every).__name__}")
    if every <= timedelta(0) or every > MAX_EVERY:
        raise HistoryError(source, f"must be more than 0 s and at most {MAX_EVERY.days} days")
    if every.microseconds:
        raise HistoryError(source, "must be a whole number of seconds")
    return every


def add_estimates(
    session: Session,
    robot_id: int,
    rows: Iterable[tuple[datetime, float, float, Mapping[str, Any]]],
    state_version: int,
) -> int:
    """Store the estimates ``rows`` of robot ``robot_id``; return how many were stored.

    Parameters
    ----------
    rows : iterable of (t, tcp_error_m, tcp_error_std_m, filter_state)
        ``t`` aware (any zone, stored as UTC), errors finite and >= 0 [m],
        ``filter_state`` a JSON-able mapping. May be a generator: it is read
        once and written in chunks of :data:`CHUNK_ROWS`.
    state_version : int
        Format of the filter states, >= 0.

    Raises :class:`HistoryError` for an unknown robot or a bad row (naming its
    index and what is wrong); then none of ``rows`` is written.
    """
    if isinstance(state_version, bool) or not isinstance(state_version, int) or state_version < 0:
        raise HistoryError("state_version", f"expected an int >= 0, got {state_version!r}")
    if session.scalar(select(Robot.id).where(Robot.id == robot_id)) is None:
        raise HistoryError(f"robot id {robot_id!r}", "no robot with this id in the store")
    statement = insert(AccuracyEstimate)
    count = 0
    with session.begin_nested():  # a bad row late in a stream undoes the chunks before it
        chunk: list[dict[str, Any]] = []
        for index, row in enumerate(rows):
            chunk.append(_checked_row(index, row, robot_id, state_version))
            if len(chunk) == CHUNK_ROWS:
                session.execute(statement, chunk)
                count += len(chunk)
                chunk = []
        if chunk:
            session.execute(statement, chunk)
            count += len(chunk)
    return count


def _checked_row(index: int, row: Any, robot_id: int, state_version: int) -> dict[str, Any]:
    source = f"estimate {index}"
    try:
        t, error, std, state = row
    except (TypeError, ValueError) as exc:
        raise HistoryError(source, "expected (t, tcp_error_m, tcp_error_std_m, state)") from exc
    _check_aware(t, source)
    for name, value in (("tcp_error_m", error), ("tcp_error_std_m", std)):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise HistoryError(source, f"{name} must be a number, got {type(value).__name__}")
        if not math.isfinite(value) or value < 0:
            raise HistoryError(source, f"{name} must be finite and >= 0 [m], got {value!r}")
    if not isinstance(state, Mapping):
        raise HistoryError(source, f"filter state must be a mapping, got {type(state).__name__}")
    return {
        "robot_id": robot_id,
        "t": t,
        "tcp_error_m": float(error),
        "tcp_error_std_m": float(std),
        "filter_state": dict(state),
        "state_version": state_version,
    }


def _check_aware(t: Any, source: str) -> None:
    if not isinstance(t, datetime):
        raise HistoryError(source, f"time must be a datetime, got {type(t).__name__}")
    if t.tzinfo is None or t.utcoffset() is None:
        raise HistoryError(source, f"naive time {t.isoformat()} refused: give it a time zone")


def robot_id_of(session: Session, name: str) -> int:
    """Return the id of the robot named ``name`` (the command line's NAME); UnknownRobot if none."""
    found = session.scalar(select(Robot.id).where(Robot.name == name))
    if found is None:
        raise UnknownRobot(name)
    return found


def latest_estimate(session: Session, robot_id: int) -> EstimateRecord | None:
    """Return the newest estimate of robot ``robot_id`` with its filter state; None if none."""
    e = AccuracyEstimate
    row = session.execute(
        select(e.t, e.tcp_error_m, e.tcp_error_std_m, e.filter_state, e.state_version)
        .where(e.robot_id == robot_id)
        .order_by(e.t.desc(), e.id.desc())
        .limit(1)
    ).one_or_none()
    if row is None:
        return None
    return EstimateRecord(**row._asdict())  # not row.t: a Row's .t is the row as a tuple


def latest_estimate_id(session: Session, robot_id: int) -> int | None:
    """Return the id of the estimate :func:`latest_estimate` would read; None if there is none.

    From the ``(robot_id, t)`` index, without the row's filter state: a
    cache of what that state gives checks it is still the newest this way.
    """
    found: int | None = session.scalar(_LATEST_ID, {"robot_id": robot_id})
    return found


# Built once (an accuracy read asks it every time): building a statement and its
# cache key cost more than the index read.
_LATEST_ID = (
    select(AccuracyEstimate.id)
    .where(AccuracyEstimate.robot_id == bindparam("robot_id"))
    .order_by(AccuracyEstimate.t.desc(), AccuracyEstimate.id.desc())
    .limit(1)
)


def estimate_by_id(session: Session, estimate_id: int) -> EstimateRecord | None:
    """Return the estimate ``estimate_id`` with its filter state; None if there is none."""
    e = AccuracyEstimate
    row = session.execute(
        select(e.t, e.tcp_error_m, e.tcp_error_std_m, e.filter_state, e.state_version).where(
            e.id == estimate_id
        )
    ).one_or_none()
    return None if row is None else EstimateRecord(**row._asdict())


def estimates(
    session: Session,
    robot_id: int,
    *,
    since: datetime | None,
    until: datetime | None,
    limit: int | None = None,
    with_state: bool = False,
) -> list[EstimateRecord]:
    """Return the estimates of robot ``robot_id`` with ``since <= t < until``, oldest first.

    ``since`` or ``until`` None leaves that side open; ``limit`` keeps the
    first (oldest) ``limit`` of them. The filter state is read only with
    ``with_state`` (it is most of a row's size). Raises :class:`HistoryError`
    for a naive bound, ``since`` after ``until`` or a ``limit`` below 1.
    """
    rows = _range_rows(session, robot_id, since, until, limit, with_state=with_state)
    if with_state:
        return [
            EstimateRecord(
                t=t, tcp_error_m=error, tcp_error_std_m=std, filter_state=state, state_version=v
            )
            for t, error, std, state, v in rows
        ]
    return [EstimateRecord(t=t, tcp_error_m=error, tcp_error_std_m=std) for t, error, std in rows]


def estimate_rows(
    session: Session,
    robot_id: int,
    *,
    since: datetime | None,
    until: datetime | None,
    limit: int | None = None,
) -> list[tuple[datetime, float, float]]:
    """Return what :func:`estimates` does as plain ``(t, tcp_error_m, tcp_error_std_m)`` tuples.

    For a page served as it is read (the API's history): building a frozen
    record of each row takes more time than reading the rows (a 1,000-row
    page: about 60 % of it).
    """
    return [
        (t, error, std) for t, error, std in _range_rows(session, robot_id, since, until, limit)
    ]


def _range_rows(
    session: Session,
    robot_id: int,
    since: datetime | None,
    until: datetime | None,
    limit: int | None,
    *,
    with_state: bool = False,
) -> Sequence[Any]:
    """Return the rows of ``[since, until)`` in ``(t, id)`` order (see :func:`estimates`)."""
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise HistoryError("limit", f"expected an int >= 1 or None, got {limit!r}")
    e = AccuracyEstimate
    columns: list[Any] = [e.t, e.tcp_error_m, e.tcp_error_std_m]
    if with_state:
        columns += [e.filter_state, e.state_version]
    query = _in_range(select(*columns), robot_id, since, until).order_by(e.t, e.id)
    if limit is not None:
        query = query.limit(limit)
    # Plain tuples: building a dict of each Row would take most of a day's read time.
    with _postgres_reads(session):
        return session.execute(query).all()


def _in_range(
    query: Select[Any], robot_id: int, since: datetime | None, until: datetime | None
) -> Select[Any]:
    for bound, name in ((since, "since"), (until, "until")):
        if bound is not None:
            _check_aware(bound, name)
    if since is not None and until is not None and since > until:
        raise HistoryError(
            "since", f"{since.isoformat()} is after until {until.isoformat()}: nothing between"
        )
    e = AccuracyEstimate
    query = query.where(e.robot_id == robot_id)
    if since is not None:
        query = query.where(e.t >= since)
    if until is not None:
        query = query.where(e.t < until)
    return query


def downsampled(
    session: Session,
    robot_id: int,
    *,
    since: datetime | None,
    until: datetime | None,
    every: timedelta,
) -> list[EstimateBucket]:
    """Return one :class:`EstimateBucket` per ``every`` of ``[since, until)`` that has estimates.

    Buckets are aligned to the Unix epoch in whole multiples of ``every`` (so
    a bucket may begin before ``since``; it then holds only the estimates at
    or after ``since``). Oldest first. Raises :class:`HistoryError` as
    :func:`estimates` does, or for an ``every`` that :func:`parse_every`
    would refuse.
    """
    step = int(_checked_every(every, "every").total_seconds())
    e = AccuracyEstimate
    first = session.scalar(_in_range(select(e.t), robot_id, since, until).order_by(e.t).limit(1))
    if first is None:
        return []
    if session.get_bind().dialect.name == "sqlite":
        last = session.scalar(
            _in_range(select(e.t), robot_id, since, until).order_by(e.t.desc()).limit(1)
        )
        if last is None:  # only if the rows went away between the two reads
            return []
        first_s = _floor(first, step)
        if (_floor(last, step) - first_s) // step < MAX_PROBES:
            lo = since if since is not None else first
            return _probed(session, robot_id, lo, until, first_s, last, step)
    return _grouped(session, robot_id, since, until, step)


def _floor(t: datetime, step: int) -> int:
    """Return the start [s after the epoch] of the bucket of ``step`` seconds that holds ``t``."""
    return (t - EPOCH) // timedelta(seconds=step) * step  # exact: timedelta // is integer


def _grouped(
    session: Session, robot_id: int, since: datetime | None, until: datetime | None, step: int
) -> list[EstimateBucket]:
    """Return the buckets by one GROUP BY over the rows (PostgreSQL; SQLite for fine ``every``)."""
    e = AccuracyEstimate
    key, start_s = _bucket_key(session.get_bind().dialect.name, step)
    groups = _in_range(
        select(
            start_s.label("start_s"),
            func.count().label("n"),
            func.avg(e.tcp_error_m).label("mean"),
            func.max(e.tcp_error_m).label("max"),
            func.max(e.t).label("last_t"),
        ),
        robot_id,
        since,
        until,
    ).group_by(key)
    grouped = groups.subquery()
    # The last estimate's std: one index-only lookup per bucket, not a second pass over the rows.
    last_std = (
        select(func.max(e.tcp_error_std_m))
        .where(e.robot_id == robot_id, e.t == grouped.c.last_t)
        .scalar_subquery()
    )
    query = select(grouped, last_std.label("std")).order_by(grouped.c.start_s)
    fromtimestamp = datetime.fromtimestamp  # a year of hours is 8,760 buckets: keep the loop lean
    with _postgres_reads(session):
        return [
            EstimateBucket(
                start=fromtimestamp(int(start_s), UTC),
                end=fromtimestamp(int(start_s) + step, UTC),
                n=n,
                tcp_error_mean_m=float(mean),
                tcp_error_max_m=largest,
                tcp_error_std_m=std,
                last_t=last_t,
            )
            for start_s, n, mean, largest, last_t, std in session.execute(query)
        ]


@contextmanager
def _postgres_reads(session: Session) -> Iterator[None]:
    """Run a large read on PostgreSQL with JIT off and times in UTC, then as they were.

    JIT: the planner costs the per-bucket lookup as if there were a group per
    few rows, so a year of one robot passes ``jit_above_cost``, and compiling
    the plan (~0.2 s) would cost more than running it (~0.1 s). TimeZone: in
    UTC psycopg hands back times in ``datetime.UTC``; in a named zone (the
    server's ``Etc/UTC``) each one is a ZoneInfo time whose conversion to UTC
    costs ~5 us, most of the time of a day's read. On SQLite: nothing.
    """
    if session.get_bind().dialect.name != "postgresql":
        yield
        return
    was = session.execute(text("SELECT current_setting('jit'), current_setting('TimeZone')")).one()
    session.execute(
        text("SELECT set_config('jit', 'off', true), set_config('TimeZone', 'UTC', true)")
    )
    try:
        yield
    finally:
        session.execute(
            text("SELECT set_config('jit', :jit, true), set_config('TimeZone', :zone, true)"),
            {"jit": was[0], "zone": was[1]},
        )


def _bucket_key(dialect: str, step: int) -> tuple[ColumnElement[Any], ColumnElement[Any]]:
    """Return the SQL of a row's bucket (to group by) and of its start [s after the epoch].

    ``step`` is written into the SQL as a number (an int we checked): as a
    bound parameter, PostgreSQL would not see the GROUP BY in the SELECT.
    """
    e = AccuracyEstimate
    if dialect == "sqlite":
        # The stored text is naive UTC with microseconds; its first 19 characters
        # are the whole second (unixepoch() of the full text rounds to the
        # millisecond: 23:59:59.9999 would land in the next day). The floor by
        # modulo stays right for times before 1970.
        epoch = func.unixepoch(func.substr(e.t, 1, 19))
        n: ColumnElement[int] = literal_column(str(int(step)))
        key = epoch - (epoch % n + n) % n
        return key, key
    # date_bin bins a timestamptz in C (extract(epoch) per row would be numeric
    # arithmetic); the origin is the epoch, so the bins align to it.
    interval: ColumnElement[Any] = literal_column(f"INTERVAL '{int(step)} seconds'")
    origin: ColumnElement[Any] = literal_column("TIMESTAMPTZ '1970-01-01 00:00:00+00'")
    key = func.date_bin(interval, e.t, origin)
    return key, func.extract("epoch", key)


# SQLite sorts all the rows for a GROUP BY (a year of one robot: ~0.3 s). Instead,
# for each interval of the calendar between the first and last estimate, two
# seeks into the covering index: the count, mean and max of its rows, and its
# last row. The reals go through printf('%!.17g'), which gives them back exactly.
_PROBES = text(
    """
WITH RECURSIVE calendar(s) AS (
    SELECT :first_s UNION ALL SELECT s + :step FROM calendar WHERE s + :step <= :last_s
), bounds(s, lo, hi) AS (
    SELECT s, max(datetime(s, 'unixepoch'), :lo), min(datetime(s + :step, 'unixepoch'), :hi)
    FROM calendar
)
SELECT s,
    (SELECT printf('%d %!.17g %!.17g', count(*), avg(e.tcp_error_m), max(e.tcp_error_m))
     FROM accuracy_estimates e
     WHERE e.robot_id = :robot_id AND e.t >= lo AND e.t < hi) AS aggregates,
    (SELECT printf('%!.17g %s', e.tcp_error_std_m, e.t)
     FROM accuracy_estimates e
     WHERE e.robot_id = :robot_id AND e.t >= lo AND e.t < hi
     ORDER BY e.t DESC, e.tcp_error_std_m DESC LIMIT 1) AS last
FROM bounds
"""
).bindparams(bindparam("lo", type_=UTCDateTime()), bindparam("hi", type_=UTCDateTime()))


def _probed(
    session: Session,
    robot_id: int,
    lo: datetime,
    until: datetime | None,
    first_s: int,
    last: datetime,
    step: int,
) -> list[EstimateBucket]:
    """Return the buckets by probing each interval of the calendar in the index (SQLite)."""
    hi = until if until is not None else last + timedelta(microseconds=1)
    parameters = {
        "robot_id": robot_id,
        "first_s": first_s,
        "last_s": _floor(last, step),
        "step": step,
        "lo": lo,
        "hi": hi,
    }
    buckets = []
    fromtimestamp = datetime.fromtimestamp  # a year of hours is 8,760 buckets: keep the loop lean
    for start_s, aggregates, last_row in session.execute(_PROBES, parameters).all():
        if last_row is None:  # an interval without estimates
            continue
        n, mean, largest = aggregates.split()
        std, last_t = last_row.split(" ", 1)
        buckets.append(
            EstimateBucket(
                start=fromtimestamp(start_s, UTC),
                end=fromtimestamp(start_s + step, UTC),
                n=int(n),
                tcp_error_mean_m=float(mean),
                tcp_error_max_m=float(largest),
                tcp_error_std_m=float(std),
                last_t=datetime.fromisoformat(last_t + "+00:00"),
            )
        )
    return buckets
