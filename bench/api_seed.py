"""The store of bench/api.py: robots with a year of accuracy estimates, and a read token.

Density. The service writes an estimate after every check, calibration and
controller report (service.runs.monitor), not on a timer. A busy cell: a
check every 4 h (the policy's ``check_every``) and a controller that reports
an observed TCP error (its vision or a fixture) every 10 minutes in between;
that is one estimate every ``every`` (10 min) for ``days`` (365) for each
robot, 52,560 a robot-year. A cell without observations writes a few dozen
a day: this is the dense end.

The rows are the real rows. Each robot is added with
:func:`service.commands.robot.robot_add` (a sim robot of the example cell,
examples/cell.toml); its first estimate is written by the monitor itself
(:meth:`service.runs.monitor.Monitor.apply`, a power cycle a year ago), so the
filter has the robot's own monitored joints, version and covariance. From
there a real :class:`monitors.drift.DriftFilter` is run through the year:
the true offset error walks at the filter's default intensity; a check
applies the robot's 5 check contacts
(:func:`service.runs.policy_view.robot_check_information`, the rows the daemon
uses) with residuals ``-row . e_true`` plus the noise model's noise; an
observation is ``sqrt(e_true^T M e_true)`` plus 50 um of noise
(:func:`monitors.accuracy.observe_position_error`, as the API's observation
endpoint applies it). Every row carries the filter's ``state_dict()`` (about
4 kB of JSON) and a check's row the terms it added to the learned walk's
window (``take_joined``), as the monitor writes them, so the size is the
real one. (Before revision 0010 every state held the whole window of up to
200 checks, about 50 kB once full.)
Calibrations are not emulated (the estimates stay relative to version 0; a
year's walk reaches several mm, which changes no row's size).

Rows go in through :func:`service.store.history.add_estimates`, one day of
the fleet per transaction, as bench/store.py does; then ANALYZE (VACUUM
ANALYZE on PostgreSQL).
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from sqlalchemy import String, cast, func, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from monitors.accuracy import current_error, observe_position_error
from monitors.drift import FORMAT, DriftFilter
from monitors.measurement import Measurement
from service.commands.robot import robot_add
from service.drivers.connect import load_stored_setup
from service.runs.context import Store, open_store
from service.runs.monitor import Monitor
from service.runs.policy_view import CheckInformation, robot_check_information
from service.store import history, registry
from service.store.models import AccuracyEstimate, RobotRow, TokenRole
from service.store.tokens import add_token

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
CHECK_EVERY = timedelta(hours=4)
OBSERVATION_STD_M = 5e-5  # the controller's observed TCP error: 50 um (a vision check)
TOKEN_NAME = "bench"
PREFIX = "bench-"  # the robots' names: bench-0, bench-1 ...
Row = tuple[datetime, float, float, dict[str, object], list[object] | None]


@dataclass(frozen=True, kw_only=True)
class Seeded:
    """What the bench's store holds and what it took to fill it.

    ``start``/``end``: the estimates' range (aware UTC); ``state_bytes``: the
    mean size of a row's filter state as stored (JSON text); ``store_bytes``: the
    database's size on disk after ANALYZE; ``seconds``: the wall time of the
    whole seeding (the filter runs and the inserts).
    """

    robots: tuple[str, ...]
    rows: int
    start: datetime
    end: datetime
    every: timedelta
    state_bytes: float
    store_bytes: int
    seconds: float
    token: str


@dataclass(eq=False)
class _Emulated:
    """One robot's year in the making: the true error, its filter, its metric and check."""

    name: str
    robot_id: int
    filt: DriftFilter
    metric: np.ndarray
    check: CheckInformation
    e_true: np.ndarray
    last_check: datetime


def seed(
    url: str,
    *,
    robots: int,
    days: float,
    every: timedelta,
    end: datetime,
    rng: np.random.Generator,
    progress: Callable[[str], None] | None = None,
) -> Seeded:
    """Fill the (empty) store at ``url``: robots, ``days`` of estimates up to ``end``, a token.

    ``progress`` is called with a line every 30 days of the fleet (None: quiet).
    """
    started = time.perf_counter()
    start = end - timedelta(days=days)
    with open_store(url, environ={}, config={}, clock=lambda: start) as store:
        fleet = [_add_robot(store, f"{PREFIX}{index}", start) for index in range(robots)]
        rows = _fill(store, fleet, start, end, every, rng, progress)
        with store.sessions.begin() as session:
            _, secret = add_token(session, TOKEN_NAME, TokenRole.READ, clock=lambda: end)
            state_bytes = mean_state_bytes(session)
        analyze(store.engine)
        size = store_bytes(store.engine)
    return Seeded(
        robots=tuple(robot.name for robot in fleet),
        rows=rows,
        start=start,
        end=end,
        every=every,
        state_bytes=state_bytes,
        store_bytes=size,
        seconds=time.perf_counter() - started,
        token=secret,
    )


def reuse(url: str, *, every: timedelta) -> Seeded | None:
    """Return what the store at ``url`` holds if :func:`seed` filled it before (None: it did not).

    A token's secret is not kept (only its hash), so a new read token
    ``bench-XXXXXXXX`` is added. ``seconds`` is NaN (the seeding is not
    measured again); ``state_bytes`` is the mean over about a thousand rows
    spread over the range; ``every`` is taken as given (the store does not
    say it).
    """
    with open_store(url, environ={}, config={}) as store, store.sessions.begin() as session:
        names = session.scalars(
            select(RobotRow.name).where(RobotRow.name.like(f"{PREFIX}%")).order_by(RobotRow.id)
        ).all()
        if not names:
            return None
        e = AccuracyEstimate
        rows, start, end = session.execute(select(func.count(), func.min(e.t), func.max(e.t))).one()
        state = mean_state_bytes(session)
        name = f"{TOKEN_NAME}-{uuid.uuid4().hex[:8]}"
        _, secret = add_token(session, name, TokenRole.READ, clock=store.clock)
        size = store_bytes(store.engine)
    return Seeded(
        robots=tuple(names),
        rows=int(rows),
        start=start,
        end=end,
        every=every,
        state_bytes=state,
        store_bytes=size,
        seconds=float("nan"),
        token=secret,
    )


def mean_state_bytes(session: Session) -> float:
    """Return the mean size of the stored filter states [bytes of JSON text] (0 for none).

    Over about a thousand rows spread over the table (every n-th id).
    """
    e = AccuracyEstimate
    rows = session.scalar(select(func.count()).select_from(e)) or 0
    step = max(rows // 1000, 1)
    mean = session.scalar(
        select(func.avg(func.length(cast(e.filter_state, String)))).where(e.id % step == 0)
    )
    return float(mean or 0.0)


def _add_robot(store: Store, name: str, start: datetime) -> _Emulated:
    """Add a sim robot of the example cell; its first estimate by the monitor (a power cycle)."""
    robot_add(store, name, setup=EXAMPLE, driver="sim", who="bench")
    monitor = Monitor(store.sessions)
    with store.sessions.begin() as session:
        monitor.apply(session, name, start, lambda filt, metric, t: filt.event(t, "power_cycle"))
        row = registry.robot_row(session, name)
        latest = history.latest_estimate(session, row.id)
        assert latest is not None and latest.filter_state is not None
        setup = load_stored_setup(row)
        return _Emulated(
            name=name,
            robot_id=row.id,
            filt=DriftFilter.from_state_dict(latest.filter_state),
            metric=monitor.metric(row.setup_sha256, setup),
            check=robot_check_information(row, setup),
            e_true=np.zeros(6),
            last_check=start,
        )


def _fill(
    store: Store,
    fleet: list[_Emulated],
    start: datetime,
    end: datetime,
    every: timedelta,
    rng: np.random.Generator,
    progress: Callable[[str], None] | None,
) -> int:
    """Write the fleet's estimates day by day; return the rows written (first ones included)."""
    rows = len(fleet)  # the monitor's first estimates
    day = start
    while day < end:
        until = min(day + timedelta(days=1), end)
        with store.sessions.begin() as session:
            for robot in fleet:
                batch = _robot_rows(robot, day, until, every, rng)
                rows += history.add_estimates(session, robot.robot_id, batch, FORMAT)
        day = until
        if progress is not None and (day - start).days % 30 == 0 and day < end:
            progress(f"  seeded {(day - start).days} days: {rows:,} rows")
    return rows


def _robot_rows(
    robot: _Emulated, since: datetime, until: datetime, every: timedelta, rng: np.random.Generator
) -> list[Row]:
    """Return the robot's estimates in ``(since, until]``: a check or an observation each."""
    batch: list[Row] = []
    walk_std = robot.filt.model.walk_std
    monitored = robot.filt.monitored
    t = robot.filt.time + every
    while t <= until:
        dt = every.total_seconds()
        robot.e_true = robot.e_true + monitored * rng.normal(0.0, walk_std * math.sqrt(dt), 6)
        if t - robot.last_check >= CHECK_EVERY:
            rows, var = robot.check.rows, robot.check.variances
            residuals = -rows @ robot.e_true + rng.normal(0.0, np.sqrt(var))
            robot.filt.update_contacts(t, Measurement(residuals, rows, var))
            robot.last_check = t
        else:
            true_m = float(np.sqrt(robot.e_true @ robot.metric @ robot.e_true))
            seen = abs(true_m + rng.normal(0.0, OBSERVATION_STD_M))
            observe_position_error(robot.filt, t, seen, OBSERVATION_STD_M, robot.metric)
        error = current_error(robot.filt, robot.metric)
        batch.append(
            (t, error.rms_m, error.std_m, robot.filt.state_dict(), robot.filt.take_joined())
        )
        t += every
    return batch


def analyze(engine: Engine) -> None:
    """Refresh the planner's statistics (and PostgreSQL's visibility map)."""
    if engine.dialect.name == "postgresql":
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
            connection.exec_driver_sql("VACUUM ANALYZE")
    else:
        with engine.begin() as connection:
            connection.exec_driver_sql("ANALYZE")


def store_bytes(engine: Engine) -> int:
    """Return the database's size on disk [bytes] (SQLite: the file and its WAL)."""
    if engine.dialect.name == "postgresql":
        with engine.connect() as connection:
            return int(connection.scalar(text("SELECT pg_database_size(current_database())")))
    database = engine.url.database
    assert database is not None
    return sum(
        path.stat().st_size for path in (Path(database), Path(database + "-wal")) if path.exists()
    )


def now_utc() -> datetime:
    """Return now (aware UTC) to the whole second: the end of the seeded year."""
    return datetime.now(UTC).replace(microsecond=0)
