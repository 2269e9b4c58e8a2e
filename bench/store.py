"""Accuracy-estimate history at fleet size on SQLite and PostgreSQL (printed, not asserted).

Builds its own databases: a SQLite file in a temporary folder, and a fresh
PostgreSQL database on the server at ``--postgres`` (dropped afterwards).
Both are migrated to head. Then ``--robots`` robots get one estimate a minute
for ``--days`` days (a year of 10 robots is 5,256,000 rows), written through
``service.store.history.add_estimates`` one robot-day (1,440 rows) at a time,
day by day across the fleet as the service would, committed once a day.
Each filter state is a small JSON object (12 floats: a mean and a variance
per joint). After the insert: ANALYZE (VACUUM ANALYZE on PostgreSQL, which
autovacuum would do on its own).

Figures: the insert rate [rows/s] (wall time of the whole insert, commits
included), then for a robot in the middle of the fleet the median and p95
over ``--repeats`` runs (after one warm-up) of, each in a new session:

- latest: ``latest_estimate`` (with its filter state); target < 5 ms;
- day: ``estimates`` over one day in the middle of the range; target < 20 ms;
- downsampled: ``downsampled`` over the whole range, every 1 h; target < 200 ms.

PASS/MISS is the median against the target; the p95 is shown beside it. The
machine's load average is printed with the figures: they are wall times.

    .venv/bin/python bench/store.py [--robots 10] [--days 365] [--repeats 30]
        [--backend sqlite|postgresql|both] [--postgres URL]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from sqlalchemy import create_engine, select
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import Session

from service.store import migrate, registry
from service.store.downsample import downsampled
from service.store.engine import make_engine
from service.store.history import add_estimates, estimates, latest_estimate
from service.store.models import RobotRow

CELL = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
START = datetime(2026, 1, 1, tzinfo=UTC)
MINUTES_PER_DAY = 1440
TARGETS_MS = {"latest": 5.0, "day": 20.0, "downsampled 1h": 200.0}


@contextmanager
def sqlite_url() -> Iterator[str]:
    """Yield the URL of a SQLite file in a new temporary folder (removed afterwards)."""
    with tempfile.TemporaryDirectory(prefix="zerocal-bench-") as folder:
        yield f"sqlite:///{Path(folder) / 'store.db'}"


@contextmanager
def postgres_url(admin_url: str) -> Iterator[str]:
    """Yield the URL of a new PostgreSQL database on the server of ``admin_url``; drop it after."""
    name = f"zerocal_bench_{uuid.uuid4().hex[:12]}"
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'CREATE DATABASE "{name}"')
        yield make_url(admin_url).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


def each_backend(backend: str, postgres: str) -> Iterator[tuple[str, str]]:
    """Yield (name, URL) of a fresh store per backend ``backend`` names ("both": SQLite first).

    Each store lives until the caller asks for the next one (or the loop ends).
    """
    if backend in ("sqlite", "both"):
        with sqlite_url() as url:
            yield "sqlite", url
    if backend in ("postgresql", "both"):
        with postgres_url(postgres) as url:
            yield "postgresql", url


def add_robots(engine: Engine, n_robots: int) -> list[int]:
    """Store ``n_robots`` emulated robots of the example cell; return their ids."""
    with Session(engine) as session, session.begin():
        for index in range(n_robots):
            registry.add_robot(
                session,
                name=f"bench-{index}",
                setup_path_or_text=CELL,
                driver="sim",
                who="bench",
                clock=lambda: START,
            )
        return list(session.scalars(select(RobotRow.id).order_by(RobotRow.id)))


def robot_day(rng: np.random.Generator, day: int, error_m: float) -> tuple[list, float]:
    """Return one day of one-minute estimates (a slow random walk) and the last error [m]."""
    steps = rng.normal(0.0, 2e-6, MINUTES_PER_DAY)
    errors = np.abs(error_m + np.cumsum(steps))
    stds = 1e-4 + 1e-6 * rng.random(MINUTES_PER_DAY)
    means = rng.normal(0.0, 1e-3, (MINUTES_PER_DAY, 6)).round(9)
    day_start = START + timedelta(days=day)
    rows = [
        (
            day_start + timedelta(minutes=minute),
            float(errors[minute]),
            float(stds[minute]),
            {"mean_rad": means[minute].tolist(), "var_rad2": [1e-8] * 6},
        )
        for minute in range(MINUTES_PER_DAY)
    ]
    return rows, float(errors[-1])


def insert_fleet(
    engine: Engine, robot_ids: list[int], days: int, rng: np.random.Generator
) -> float:
    """Insert ``days`` days of estimates for every robot; return the insert rate [rows/s]."""
    errors = dict.fromkeys(robot_ids, 5e-4)
    rows_written = 0
    seconds = 0.0
    for day in range(days):
        batches = {}
        for robot_id in robot_ids:  # built before the clock starts: the bench times the store
            batches[robot_id], errors[robot_id] = robot_day(rng, day, errors[robot_id])
        start = time.perf_counter()
        with Session(engine) as session, session.begin():
            for robot_id, rows in batches.items():
                rows_written += add_estimates(session, robot_id, rows, state_version=1)
        seconds += time.perf_counter() - start
    return rows_written / seconds


def analyze(engine: Engine) -> None:
    """Refresh the planner's statistics (and PostgreSQL's visibility map)."""
    if engine.dialect.name == "postgresql":
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
            connection.exec_driver_sql("VACUUM ANALYZE accuracy_estimates")
    else:
        with engine.begin() as connection:
            connection.exec_driver_sql("ANALYZE")


def timed_ms(engine: Engine, query: Callable[[Session], object], repeats: int) -> list[float]:
    """Return the wall times [ms] of ``repeats`` runs of ``query``, each in a new session."""
    with Session(engine) as session:
        query(session)  # warm-up: connection, statement cache, pages
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        with Session(engine) as session:
            query(session)
        times.append(1e3 * (time.perf_counter() - start))
    return times


def queries(robot_id: int, days: int) -> dict[str, Callable[[Session], object]]:
    """Return the timed queries of one robot: latest, one day, the range every hour."""
    day_start = START + timedelta(days=days // 2)
    end = START + timedelta(days=days)
    return {
        "latest": lambda s: latest_estimate(s, robot_id),
        "day": lambda s: estimates(
            s, robot_id, since=day_start, until=day_start + timedelta(days=1)
        ),
        "downsampled 1h": lambda s: downsampled(
            s, robot_id, since=START, until=end, every=timedelta(hours=1)
        ),
    }


def check_answers(engine: Engine, robot_id: int, days: int) -> str:
    """Return a line saying whether the answers have the expected sizes."""
    with Session(engine) as session:
        found = {name: query(session) for name, query in queries(robot_id, days).items()}
    day, buckets = found["day"], found["downsampled 1h"]
    assert isinstance(day, list) and isinstance(buckets, list)
    ok = len(day) == MINUTES_PER_DAY and len(buckets) == 24 * days
    ok = ok and all(b.n == 60 for b in buckets) and found["latest"] is not None
    return (
        f"answers: day {len(day)} rows, {len(buckets)} hourly buckets ({'ok' if ok else 'WRONG'})"
    )


def run(backend: str, url: str, args: argparse.Namespace) -> None:
    """Build, fill and query one backend's database; print its figures."""
    engine = make_engine(url)
    try:
        migrate.upgrade(engine)
        robot_ids = add_robots(engine, args.robots)
        rate = insert_fleet(engine, robot_ids, args.days, np.random.default_rng(7))
        analyze(engine)
        robot_id = robot_ids[len(robot_ids) // 2]
        n_rows = args.robots * args.days * MINUTES_PER_DAY
        load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
        print(f"\n{backend}: {n_rows:,} rows, insert {rate:,.0f} rows/s (load average {load})")
        print("  " + check_answers(engine, robot_id, args.days))
        print(f"  {'query':16s} {'median ms':>10s} {'p95 ms':>8s} {'target':>8s}")
        for name, query in queries(robot_id, args.days).items():
            times = timed_ms(engine, query, args.repeats)
            median = statistics.median(times)
            p95 = float(np.percentile(times, 95))
            verdict = "PASS" if median < TARGETS_MS[name] else "MISS"
            print(f"  {name:16s} {median:10.2f} {p95:8.2f} {TARGETS_MS[name]:8.0f}  {verdict}")
    finally:
        engine.dispose()


def main() -> None:
    """Run the bench on the backends asked for."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    parser.add_argument(
        "--postgres",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/postgres",
        help="an admin URL on the server where the bench database is made",
    )
    args = parser.parse_args()
    print(f"{args.robots} robots x {args.days} days of one-minute estimates")
    for backend, url in each_backend(args.backend, args.postgres):
        run(backend, url, args)


if __name__ == "__main__":
    main()
