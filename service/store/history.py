"""The accuracy-estimate history of a robot: add estimates, read them back.

An estimate is the drift filter's predicted TCP error of a robot at time
``t`` [m], its standard deviation [m] and the filter state behind it. A year
of one-minute estimates is half a million rows per robot, so reads ask the
database for what they show: the latest row by the ``(robot_id, t)`` index,
a time range by the same index, and a downsampled history aggregated in SQL
(:mod:`service.store.downsample`), never the rows themselves. The index on
``(robot_id, t, tcp_error_m, tcp_error_std_m)`` covers these reads (revision
0004).

The caller owns the transaction: :func:`add_estimates` flushes but never
commits, and writes all of its rows or none (a savepoint), even when the rows
are streamed and a bad one comes late. Times are aware UTC.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Select, bindparam, insert, select, text
from sqlalchemy.orm import Session

from service.store.errors import HistoryError
from service.store.models import AccuracyEstimate, RobotRow
from service.store.registry import UnknownRobot

__all__ = [
    "CHUNK_ROWS",
    "EstimateRecord",
    "HistoryError",
    "add_estimates",
    "estimate_by_id",
    "estimate_rows",
    "estimates",
    "in_range",
    "latest_estimate",
    "latest_estimate_id",
    "postgres_reads",
    "robot_id_of",
]

CHUNK_ROWS = 5_000  # rows per INSERT statement: bounded memory for any length of input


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


def add_estimates(
    session: Session,
    robot_id: int,
    rows: Iterable[tuple[Any, ...]],
    state_version: int,
) -> int:
    """Store the estimates ``rows`` of robot ``robot_id``; return how many were stored.

    Parameters
    ----------
    rows : iterable of (t, tcp_error_m, tcp_error_std_m, filter_state[, walk_terms])
        ``t`` aware (any zone, stored as UTC), errors finite and >= 0 [m],
        ``filter_state`` a JSON-able mapping, ``walk_terms`` the checks the
        update added to the filter's learning window (a non-empty list, or
        None: none; :meth:`monitors.drift.DriftFilter.take_joined`). May be a
        generator: it is read once and written in chunks of :data:`CHUNK_ROWS`.
    state_version : int
        Format of the filter states, >= 0.

    Raises :class:`HistoryError` for an unknown robot or a bad row (naming its
    index and what is wrong); then none of ``rows`` is written.
    """
    if isinstance(state_version, bool) or not isinstance(state_version, int) or state_version < 0:
        raise HistoryError("state_version", f"expected an int >= 0, got {state_version!r}")
    if session.scalar(select(RobotRow.id).where(RobotRow.id == robot_id)) is None:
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
        t, error, std, state, *more = row
    except (TypeError, ValueError) as exc:
        raise HistoryError(source, "expected (t, tcp_error_m, tcp_error_std_m, state)") from exc
    if len(more) > 1:
        raise HistoryError(
            source, "expected (t, tcp_error_m, tcp_error_std_m, state[, walk_terms])"
        )
    walk_terms = more[0] if more else None
    if walk_terms is not None and (not isinstance(walk_terms, list) or not walk_terms):
        raise HistoryError(
            source, f"walk_terms must be a non-empty list or None, got {walk_terms!r}"
        )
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
        "walk_terms": walk_terms,
    }


def _check_aware(t: Any, source: str) -> None:
    if not isinstance(t, datetime):
        raise HistoryError(source, f"time must be a datetime, got {type(t).__name__}")
    if t.tzinfo is None or t.utcoffset() is None:
        raise HistoryError(source, f"naive time {t.isoformat()} refused: give it a time zone")


def robot_id_of(session: Session, name: str) -> int:
    """Return the id of the robot named ``name`` (the command line's NAME); UnknownRobot if none."""
    found = session.scalar(select(RobotRow.id).where(RobotRow.name == name))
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


def learning_window(session: Session, robot_id: int, checks: int) -> list[Any]:
    """Return the newest ``checks`` checks of robot ``robot_id``'s learning window, oldest first.

    From the ``walk_terms`` of its newest estimates (revision 0010), through
    their partial index; what they do not hold comes from the window inside
    the newest filter state of format 1 (written before 0010, when every state
    held its window). Fewer when the store holds fewer (a store taken back
    past 0010 and up again lost its terms): the caller says so.
    """
    e = AccuracyEstimate
    rows = session.scalars(
        select(e.walk_terms)
        .where(e.robot_id == robot_id, e.walk_terms.is_not(None))
        .order_by(e.t.desc(), e.id.desc())
        .limit(checks)
    ).all()
    newest_first = [terms for row in rows for terms in reversed(row)][:checks]
    window = newest_first[::-1]
    if len(window) < checks:
        state = session.scalar(
            select(e.filter_state)
            .where(e.robot_id == robot_id, e.state_version == 1)
            .order_by(e.t.desc(), e.id.desc())
            .limit(1)
        )
        inside = state.get("window") if isinstance(state, dict) else None
        if isinstance(inside, list) and inside:
            window = inside[-(checks - len(window)) :] + window
    return window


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
    query = in_range(select(*columns), robot_id, since, until).order_by(e.t, e.id)
    if limit is not None:
        query = query.limit(limit)
    # Plain tuples: building a dict of each Row would take most of a day's read time.
    with postgres_reads(session):
        return session.execute(query).all()


def in_range(
    query: Select[Any], robot_id: int, since: datetime | None, until: datetime | None
) -> Select[Any]:
    """Return ``query`` restricted to robot ``robot_id``'s estimates with ``since <= t < until``.

    Raises :class:`HistoryError` for a naive bound or ``since`` after ``until``.
    """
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


@contextmanager
def postgres_reads(session: Session) -> Iterator[None]:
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
