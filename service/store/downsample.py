"""The downsampled history of a robot: one row per interval that has estimates, in SQL.

A year of one-minute estimates is half a million rows per robot; a chart of
it asks for one :class:`EstimateBucket` per hour or day, aggregated by the
database over the covering index on ``(robot_id, t, tcp_error_m,
tcp_error_std_m)`` (revision 0004). PostgreSQL groups the rows by
``date_bin``; SQLite would sort them all for a GROUP BY, so there each
interval of the calendar is looked up in the index instead (see
``_PROBES``), unless there are more than :data:`MAX_PROBES` intervals, when
it groups too.

Buckets are aligned to the Unix epoch (UTC) in whole multiples of ``every``:
with ``every`` = 1 h a bucket starts on the hour, with 1 d at midnight UTC.
Times are aware UTC; the range is checked as :func:`service.store.history.estimates`
checks it.

A dashboard asks for the same last 30 days every few seconds, each time
from a ``since`` a few seconds later. With a :class:`BucketCache` the whole
intervals of the range are kept, under the robot, ``every`` and their span,
with how many estimates they hold: the next read counts the estimates in
that span (an index-only count) and reuses them while the count is the
same. Estimates are never changed or deleted, so any estimate added in the
span, late or out of order, changes the count. The partial intervals at the
range's ends are read anew each time.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, bindparam, func, literal_column, select, text
from sqlalchemy.orm import Session

from service.store.history import in_range, postgres_reads
from service.store.intervals import MAX_EVERY, checked_every, parse_every
from service.store.models import AccuracyEstimate
from service.store.types import UTCDateTime

__all__ = [
    "MAX_EVERY",
    "MAX_PROBES",
    "BucketCache",
    "EstimateBucket",
    "downsampled",
    "parse_every",
]

EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
MAX_PROBES = 200_000  # SQLite: calendar intervals probed at most, else one GROUP BY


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


class BucketCache:
    """The whole intervals of recent downsampled reads, checked by a count (see the module).

    Keyed by (robot, ``every``, span); the ``size`` most recent spans are
    kept. Thread-safe: entries are immutable and replaced whole under a
    lock. ``hits`` and ``misses`` count the reads that reused a span or
    read it.
    """

    def __init__(self, *, size: int = 64) -> None:
        if size < 1:
            raise ValueError(f"size must be at least 1, got {size!r}")
        self.size = size
        self.hits = self.misses = 0
        self._lock = threading.Lock()
        self._known: OrderedDict[tuple[int, int, int, int], tuple[int, list[EstimateBucket]]] = (
            OrderedDict()
        )

    def buckets(
        self, session: Session, robot_id: int, step: int, first_s: int, end_s: int
    ) -> list[EstimateBucket]:
        """Return the buckets of the whole intervals ``[first_s, end_s)`` [s after the epoch]."""
        key = (robot_id, step, first_s, end_s)
        lo, hi = _at(first_s), _at(end_s)
        count = session.scalar(in_range(select(func.count()), robot_id, lo, hi))
        with self._lock:
            known = self._known.get(key)
            if known is not None and known[0] == count:
                self._known.move_to_end(key)
                self.hits += 1
                return known[1]
            self.misses += 1
        buckets = _read(session, robot_id, since=lo, until=hi, step=step)
        with self._lock:  # the buckets' own count: the snapshot they were read in
            self._known[key] = (sum(b.n for b in buckets), buckets)
            self._known.move_to_end(key)
            while len(self._known) > self.size:
                self._known.popitem(last=False)
        return buckets


def _at(seconds: int) -> datetime:
    return EPOCH + timedelta(seconds=seconds)


def downsampled(
    session: Session,
    robot_id: int,
    *,
    since: datetime | None,
    until: datetime | None,
    every: timedelta,
    cache: BucketCache | None = None,
) -> list[EstimateBucket]:
    """Return one :class:`EstimateBucket` per ``every`` of ``[since, until)`` that has estimates.

    Buckets are aligned to the Unix epoch in whole multiples of ``every`` (so
    a bucket may begin before ``since``; it then holds only the estimates at
    or after ``since``). Oldest first. Raises :class:`HistoryError` as
    :func:`estimates` does, or for an ``every`` that :func:`parse_every`
    would refuse. ``cache``: reuse the range's whole intervals (the module
    says how); the answer is the same.
    """
    step = int(checked_every(every, "every").total_seconds())
    if cache is None or since is None:
        return _read(session, robot_id, since=since, until=until, step=step)
    e = AccuracyEstimate
    top = until
    if top is None:  # the newest estimate's interval is the open end
        newest = in_range(select(e.t), robot_id, since, None).order_by(e.t.desc()).limit(1)
        top = session.scalar(newest)
        if top is None:
            return []
    first_s = -(-(since - EPOCH) // timedelta(seconds=step)) * step  # the first whole interval
    end_s = _floor(top, step)
    if end_s - first_s < 2 * step:  # too short to be worth a count
        return _read(session, robot_id, since=since, until=until, step=step)
    head = _read(session, robot_id, since=since, until=_at(first_s), step=step)
    middle = cache.buckets(session, robot_id, step, first_s, end_s)
    tail = _read(session, robot_id, since=_at(end_s), until=until, step=step)
    return head + middle + tail


def _read(
    session: Session, robot_id: int, *, since: datetime | None, until: datetime | None, step: int
) -> list[EstimateBucket]:
    """Return the buckets of ``[since, until)`` from the store (no cache)."""
    e = AccuracyEstimate
    first = session.scalar(in_range(select(e.t), robot_id, since, until).order_by(e.t).limit(1))
    if first is None:
        return []
    if session.get_bind().dialect.name == "sqlite":
        last = session.scalar(
            in_range(select(e.t), robot_id, since, until).order_by(e.t.desc()).limit(1)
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
    groups = in_range(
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
    with postgres_reads(session):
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
