"""A robot's estimate history in pages: ``limit`` rows a page, an opaque cursor to the next.

Every estimate (no ``every``): rows in ``(t, id)`` order; the cursor holds
the last row's time and how many rows at that time were given already (an
estimate may share its time with another), so no row is skipped or repeated
between pages, and a page costs one index range read of ``limit`` rows.

Downsampled (``every``, :func:`service.store.downsample.parse_every`): the
buckets are aligned to the Unix epoch, so a page is the ``limit`` intervals
from the bucket of the first estimate at or after the page's start, and the
cursor is the next interval's start; a gap in the data is jumped, never
served as empty pages. A page is then one downsampled read of its own span.

A cursor carries a fingerprint of the query it belongs to: one passed with
other ``since``/``until``/``every`` is refused (422), as is one that is not
ours at all.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from sqlalchemy.orm import Session

from service.core.clock import iso_json
from service.store import downsample, history
from service.store.downsample import BucketCache, EstimateBucket
from service.store.history import HistoryError

EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
MAX_LIMIT = 10_000
DEFAULT_LIMIT = 1_000
NOT_OURS = "not a cursor this API gave (pass next_cursor as it came)"
MAX_SKIP = 100_000  # estimates at one time that a cursor may step over (a forged one: refused)


@dataclass(frozen=True, kw_only=True)
class HistoryQuery:
    """What was asked: the range, the interval (None: every estimate), the page size."""

    since: datetime | None
    until: datetime | None
    every: timedelta | None
    limit: int

    def fingerprint(self) -> str:
        """Return a short hash of the range and interval (a cursor belongs to one query)."""
        text = f"{(iso_json(self.since) or '')}|{(iso_json(self.until) or '')}|{self.every}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True, kw_only=True)
class Page:
    """One page: estimates or buckets, and the cursor to the next page (None: the last).

    ``estimates`` are ``(t, tcp_error_m, tcp_error_std_m)`` tuples
    (:func:`service.store.history.estimate_rows`).
    """

    estimates: list[tuple[datetime, float, float]]
    buckets: list[EstimateBucket]
    next_cursor: str | None


def query_of(
    since: datetime | None, until: datetime | None, every: str | None, limit: int
) -> HistoryQuery:
    """Return the checked query; HistoryError naming what is wrong."""
    if since is not None and until is not None and until <= since:
        raise HistoryError(
            "until", f"{until.isoformat()} is not after since {since.isoformat()}: nothing between"
        )
    if not 1 <= limit <= MAX_LIMIT:
        raise HistoryError("limit", f"must be in [1, {MAX_LIMIT}], got {limit}")
    interval = None if every is None else downsample.parse_every(every)
    return HistoryQuery(since=since, until=until, every=interval, limit=limit)


def page(
    session: Session,
    robot_id: int,
    query: HistoryQuery,
    cursor: str | None,
    cache: BucketCache | None = None,
) -> Page:
    """Return the page of ``query`` that ``cursor`` points to (the first without one).

    ``cache``: the downsampled reads' whole intervals (the answer is the same).
    """
    start, skip = (query.since, 0) if cursor is None else _decoded(cursor, query)
    if query.every is None:
        return _estimates(session, robot_id, query, start, skip)
    return _buckets(session, robot_id, query, start, query.every, cache)


def _estimates(
    session: Session, robot_id: int, query: HistoryQuery, start: datetime | None, skip: int
) -> Page:
    found = history.estimate_rows(
        session, robot_id, since=start, until=query.until, limit=query.limit + skip + 1
    )[skip:]
    rows = found[: query.limit]
    if len(found) <= query.limit:
        return Page(estimates=rows, buckets=[], next_cursor=None)
    last = rows[-1][0]
    given = sum(1 for t, _, _ in rows if t == last) + (skip if last == start else 0)
    return Page(estimates=rows, buckets=[], next_cursor=_encoded(last, given, query))


def _buckets(
    session: Session,
    robot_id: int,
    query: HistoryQuery,
    start: datetime | None,
    every: timedelta,
    cache: BucketCache | None,
) -> Page:
    first = history.estimates(session, robot_id, since=start, until=query.until, limit=1)
    if not first:
        return Page(estimates=[], buckets=[], next_cursor=None)
    bucket = EPOCH + (first[0].t - EPOCH) // every * every
    try:
        end: datetime | None = bucket + every * query.limit
    except OverflowError:  # past the last year a datetime holds: the rest is one page
        end = None
    if end is not None and query.until is not None and end >= query.until:
        end = None
    until = query.until if end is None else end
    lo = first[0].t if start is None else start
    buckets = downsample.downsampled(
        session, robot_id, since=lo, until=until, every=every, cache=cache
    )
    more = end is not None and bool(
        history.estimates(session, robot_id, since=end, until=query.until, limit=1)
    )
    cursor = _encoded(end, 0, query) if more and end is not None else None
    return Page(estimates=[], buckets=buckets, next_cursor=cursor)


def _encoded(t: datetime, skip: int, query: HistoryQuery) -> str:
    doc = {"t": t.isoformat(), "s": skip, "q": query.fingerprint()}
    return base64.urlsafe_b64encode(json.dumps(doc).encode()).decode().rstrip("=")


def _decoded(cursor: str, query: HistoryQuery) -> tuple[datetime, int]:
    """Return the cursor's start and rows to skip; HistoryError for a cursor not of ``query``."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        doc = json.loads(raw)
        t = datetime.fromisoformat(doc["t"])
        skip, fingerprint = doc["s"], doc["q"]
    except (binascii.Error, ValueError, TypeError, KeyError, UnicodeDecodeError):
        raise HistoryError("cursor", NOT_OURS) from None
    if fingerprint != query.fingerprint():
        raise HistoryError(
            "cursor", "belongs to another query: keep since, until and every as on the first page"
        )
    if not isinstance(skip, int) or not 0 <= skip <= MAX_SKIP or t.tzinfo is None:
        raise HistoryError("cursor", NOT_OURS)
    return (t if query.since is None else max(t, query.since)), skip
