"""The accuracy-estimate history on SQLite and PostgreSQL: round trips, ranges, downsampling."""

from __future__ import annotations

import math
from collections import defaultdict
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest
from sqlalchemy import func, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from service.store import downsample, history, registry
from service.store.downsample import EstimateBucket, downsampled, parse_every
from service.store.history import HistoryError, add_estimates, estimates, latest_estimate
from service.store.models import AccuracyEstimate, RobotRow
from service.store.registry import UnknownRobot
from tests.support.paths import ROOT

CELL = ROOT / "examples" / "cell.toml"
T0 = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)
STATE = {"mean_rad": [0.001] * 6, "var_rad2": [1e-8] * 6}


def _robot(engine: Engine, name: str = "r1") -> int:
    with Session(engine) as session, session.begin():
        registry.add_robot(
            session, name=name, setup_path_or_text=CELL, driver="sim", who="t", clock=lambda: T0
        )
        return session.scalars(select(RobotRow.id).filter_by(name=name)).one()


def _add(engine: Engine, robot_id: int, rows, state_version: int = 1) -> int:
    with Session(engine) as session, session.begin():
        return add_estimates(session, robot_id, rows, state_version)


def _count(engine: Engine) -> int:
    with Session(engine) as session:
        return session.scalar(select(func.count()).select_from(AccuracyEstimate)) or 0


def _minutes(n: int) -> list[tuple[datetime, float, float, dict]]:
    return [(T0 + timedelta(minutes=i), 1e-4 * i, 1e-5 * (i + 1), {"i": i}) for i in range(n)]


@pytest.fixture
def robot(migrated: Engine) -> int:
    """Return the id of a stored robot without estimates."""
    return _robot(migrated)


@pytest.fixture(params=["probes", "group-by"])
def paths(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run a downsampling test by both SQLite paths (on PostgreSQL both are the GROUP BY)."""
    if request.param == "group-by":
        monkeypatch.setattr(downsample, "MAX_PROBES", 0)
    return str(request.param)


def test_a_round_trip_keeps_the_instants_in_aware_utc_and_the_values(migrated, robot):
    plus2 = timezone(timedelta(hours=2))
    rows = [
        (datetime(2026, 3, 1, 14, 0, 0, 123456, tzinfo=plus2), 0.25e-3, 0.01e-3, STATE),
        (datetime(2026, 3, 1, 14, 1, tzinfo=plus2), 0.3e-3, 0.02e-3, {"n": [1, 2]}),
    ]
    assert _add(migrated, robot, rows, state_version=3) == 2
    with Session(migrated) as session:
        got = estimates(session, robot, since=None, until=None, with_state=True)
        latest = latest_estimate(session, robot)
    assert [r.t for r in got] == [t for t, *_ in rows]
    assert all(r.t.tzinfo is UTC for r in got)
    assert got[0].t == datetime(2026, 3, 1, 12, 0, 0, 123456, tzinfo=UTC)
    assert [(r.tcp_error_m, r.tcp_error_std_m, r.filter_state) for r in got] == [
        (e, s, st) for _, e, s, st in rows
    ]
    assert {r.state_version for r in got} == {3}
    assert latest is not None
    assert (latest.t, latest.filter_state, latest.state_version) == (rows[1][0], {"n": [1, 2]}, 3)


def test_the_light_form_leaves_the_filter_state_out(migrated, robot):
    _add(migrated, robot, _minutes(3))
    with Session(migrated) as session:
        got = estimates(session, robot, since=None, until=None)
    assert [(r.filter_state, r.state_version) for r in got] == [(None, None)] * 3


def test_the_latest_is_the_newest_time_not_the_last_written(migrated, robot):
    rows = _minutes(5)
    _add(migrated, robot, [rows[4], rows[0], rows[2]])
    other = _robot(migrated, "r2")
    _add(migrated, other, [(T0 + timedelta(days=1), 1e-3, 1e-4, {})])
    with Session(migrated) as session:
        latest = latest_estimate(session, robot)
    assert latest is not None and latest.t == rows[4][0]


def test_since_and_until_are_half_open_and_either_may_be_open(migrated, robot):
    rows = _minutes(10)
    _add(migrated, robot, rows)
    t = [r[0] for r in rows]
    with Session(migrated) as session:

        def times(**bounds):
            return [r.t for r in estimates(session, robot, **bounds)]

        assert times(since=t[2], until=t[5]) == t[2:5]
        assert times(since=t[2] + timedelta(microseconds=1), until=t[5]) == t[3:5]
        assert times(since=None, until=t[3]) == t[:3]
        assert times(since=t[7], until=None) == t[7:]
        assert times(since=t[4], until=t[4]) == []
        assert times(since=t[1], until=None, limit=2) == t[1:3]


def test_nothing_stored_reads_as_nothing(migrated, robot):
    with Session(migrated) as session:
        assert latest_estimate(session, robot) is None
        assert estimates(session, robot, since=None, until=None) == []
        assert downsampled(session, robot, since=None, until=None, every=timedelta(hours=1)) == []
    _add(migrated, robot, _minutes(3))
    with Session(migrated) as session:
        later = T0 + timedelta(days=1)
        assert downsampled(session, robot, since=later, until=None, every=timedelta(hours=1)) == []


def _expected(rows, every: timedelta, since=None, until=None) -> list[EstimateBucket]:
    """Return the buckets computed in plain Python from the rows (written in order)."""
    step = every.total_seconds()
    groups: dict[int, list] = defaultdict(list)
    for row in rows:
        t = row[0]
        if (since is None or t >= since) and (until is None or t < until):
            groups[math.floor((t - downsample.EPOCH).total_seconds() / step)].append(row)
    buckets = []
    for k in sorted(groups):
        members = groups[k]
        last = max(range(len(members)), key=lambda i: (members[i][0], members[i][2]))
        start = downsample.EPOCH + k * every
        buckets.append(
            EstimateBucket(
                start=start,
                end=start + every,
                n=len(members),
                tcp_error_mean_m=float(np.mean([m[1] for m in members])),
                tcp_error_max_m=max(m[1] for m in members),
                tcp_error_std_m=members[last][2],
                last_t=members[last][0],
            )
        )
    return buckets


def _random_rows(rng: np.random.Generator, n: int) -> list[tuple[datetime, float, float, dict]]:
    # Irregular times over four days, with a gap of a day, sub-second parts and some ties.
    offsets_s = np.sort(rng.uniform(0, 3 * 86400, n))
    offsets_s[offsets_s > 86400] += 86400
    offsets_s[10:14] = offsets_s[10]
    errors, stds = rng.uniform(0, 1e-3, n), rng.uniform(1e-6, 1e-4, n)
    return [
        (T0 + timedelta(seconds=float(s)), float(e), float(d), {})
        for s, e, d in zip(offsets_s, errors, stds, strict=True)
    ]


def _assert_buckets_equal(got: list[EstimateBucket], want: list[EstimateBucket]) -> None:
    assert [(b.start, b.end, b.n, b.last_t) for b in got] == [
        (b.start, b.end, b.n, b.last_t) for b in want
    ]
    assert [(b.tcp_error_max_m, b.tcp_error_std_m) for b in got] == [
        (b.tcp_error_max_m, b.tcp_error_std_m) for b in want
    ]
    # A mean of <= a few hundred values below 1e-3 m: summation order moves it by ~1e-19 m.
    np.testing.assert_allclose(
        [b.tcp_error_mean_m for b in got], [b.tcp_error_mean_m for b in want], rtol=1e-12
    )


@pytest.mark.parametrize("every", ["1h", "15min", "1d", "7d", "37s"])
def test_downsampling_matches_a_plain_python_count_mean_and_max(migrated, robot, paths, every):
    rows = _random_rows(np.random.default_rng(20261215), 3000)
    _add(migrated, robot, rows)
    _add(migrated, _robot(migrated, "r2"), rows[:500])  # another robot's rows stay out
    step = parse_every(every)
    with Session(migrated) as session:
        got = downsampled(session, robot, since=None, until=None, every=step)
    want = _expected(rows, step)
    assert sum(b.n for b in got) == len(rows)
    _assert_buckets_equal(got, want)


def test_downsampling_keeps_to_since_and_until_inside_a_bucket(migrated, robot, paths):
    rows = _random_rows(np.random.default_rng(7), 2000)
    _add(migrated, robot, rows)
    since, until = T0 + timedelta(hours=5, minutes=20), T0 + timedelta(days=2, hours=3, minutes=7)
    every = timedelta(hours=1)
    with Session(migrated) as session:
        got = downsampled(session, robot, since=since, until=until, every=every)
    want = _expected(rows, every, since, until)
    _assert_buckets_equal(got, want)
    assert got[0].start < since < got[0].last_t  # the first bucket starts on the hour before
    assert got[-1].last_t < until < got[-1].end


def test_buckets_align_to_the_epoch_in_multiples_of_every(migrated, robot, paths):
    times = [
        datetime(1969, 12, 31, 22, 30, tzinfo=UTC),  # before the epoch: floors, not truncates
        datetime(2026, 3, 4, 23, 59, 59, 999999, tzinfo=UTC),
        datetime(2026, 3, 5, 0, 0, tzinfo=UTC),
        datetime(2026, 3, 5, 10, 0, tzinfo=timezone(timedelta(hours=-5))),  # 15:00 UTC
    ]
    _add(migrated, robot, [(t, 1e-4, 1e-5, {}) for t in times])
    with Session(migrated) as session:
        days = downsampled(session, robot, since=None, until=None, every=timedelta(days=1))
        weeks = downsampled(session, robot, since=None, until=None, every=timedelta(days=7))
    assert [(b.start, b.n) for b in days] == [
        (datetime(1969, 12, 31, tzinfo=UTC), 1),
        (datetime(2026, 3, 4, tzinfo=UTC), 1),
        (datetime(2026, 3, 5, tzinfo=UTC), 2),
    ]
    # Weeks from the epoch, a Thursday: 2026-03-04 (Wed) and 03-05 (Thu) fall apart.
    assert [(b.start, b.n) for b in weeks] == [
        (datetime(1969, 12, 25, tzinfo=UTC), 1),
        (datetime(2026, 2, 26, tzinfo=UTC), 1),
        (datetime(2026, 3, 5, tzinfo=UTC), 2),
    ]
    assert all(b.start.tzinfo is UTC and b.last_t.tzinfo is UTC for b in days + weeks)


def test_a_bad_row_late_in_a_stream_writes_nothing(migrated, robot, monkeypatch):
    monkeypatch.setattr(history, "CHUNK_ROWS", 3)  # so that chunks were written before it
    rows = _minutes(10)
    bad = [*rows[:8], (datetime(2026, 3, 1, 13, 0), 1e-4, 1e-5, {}), *rows[8:]]
    with Session(migrated) as session, session.begin():
        with pytest.raises(HistoryError, match=r"estimate 8: naive time 2026-03-01T13:00:00"):
            add_estimates(session, robot, iter(bad), 1)
        assert session.scalar(select(func.count()).select_from(AccuracyEstimate)) == 0
    assert _add(migrated, robot, iter(rows)) == 10  # chunked, all of them
    assert _count(migrated) == 10


@pytest.mark.parametrize(
    ("row", "problem"),
    [
        ((T0, math.nan, 1e-5, {}), "tcp_error_m must be finite and >= 0"),
        ((T0, 1e-4, math.inf, {}), "tcp_error_std_m must be finite and >= 0"),
        ((T0, -1e-4, 1e-5, {}), "tcp_error_m must be finite and >= 0"),
        ((T0, "1", 1e-5, {}), "tcp_error_m must be a number"),
        ((T0, 1e-4, 1e-5, [1]), "filter state must be a mapping"),
        (("2026-03-01", 1e-4, 1e-5, {}), "time must be a datetime"),
        ((T0, 1e-4), "expected \\(t, tcp_error_m"),
    ],
)
def test_bad_rows_are_refused_with_what_is_wrong(migrated, robot, row, problem):
    with Session(migrated) as session, session.begin():
        with pytest.raises(HistoryError, match=f"estimate 1: {problem}"):
            add_estimates(session, robot, [_minutes(1)[0], row], 1)
    assert _count(migrated) == 0


def test_an_unknown_robot_and_a_bad_state_version_are_refused(migrated, robot):
    with Session(migrated) as session:
        with pytest.raises(HistoryError, match="robot id 999: no robot"):
            add_estimates(session, 999, _minutes(1), 1)
        with pytest.raises(HistoryError, match="state_version"):
            add_estimates(session, robot, _minutes(1), -1)


def test_naive_or_crossed_bounds_and_a_bad_limit_are_refused(migrated, robot):
    naive = datetime(2026, 3, 1, 12, 0)
    with Session(migrated) as session:
        with pytest.raises(HistoryError, match="since: naive time"):
            estimates(session, robot, since=naive, until=None)
        with pytest.raises(HistoryError, match="until: naive time"):
            downsampled(session, robot, since=None, until=naive, every=timedelta(hours=1))
        with pytest.raises(HistoryError, match="is after until"):
            estimates(session, robot, since=T0 + timedelta(seconds=1), until=T0)
        with pytest.raises(HistoryError, match="limit"):
            estimates(session, robot, since=None, until=None, limit=0)
        for every in (timedelta(0), timedelta(days=367), timedelta(seconds=1.5)):
            with pytest.raises(HistoryError, match="every"):
                downsampled(session, robot, since=None, until=None, every=every)


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("1h", 3600), ("15min", 900), ("15m", 900), ("30s", 30), ("1d", 86400), (" 2h ", 7200)],
)
def test_parse_every_reads_a_number_and_a_unit(text, seconds):
    assert parse_every(text) == timedelta(seconds=seconds)


@pytest.mark.parametrize("text", ["", "1", "h", "1.5h", "-1h", "1w", "1 hour", "0h", "367d"])
def test_parse_every_refuses_a_bad_value_and_names_it(text):
    with pytest.raises(HistoryError, match=f"interval {text!r}"):
        parse_every(text)


def test_a_robot_is_found_by_its_name(migrated, robot):
    with Session(migrated) as session:
        assert history.robot_id_of(session, "r1") == robot
        with pytest.raises(UnknownRobot):
            history.robot_id_of(session, "nobody")


def test_postgresql_settings_changed_for_the_reads_are_put_back(migrated, robot):
    if migrated.dialect.name != "postgresql":
        pytest.skip("only PostgreSQL reads change settings (JIT, TimeZone)")
    _add(migrated, robot, _minutes(5))
    with Session(migrated) as session:
        session.execute(text("SET TimeZone = 'Europe/Berlin'"))
        before = session.execute(text("SELECT current_setting('jit'), current_setting('TimeZone')"))
        before_row = before.one()
        got = estimates(session, robot, since=None, until=None)
        downsampled(session, robot, since=None, until=None, every=timedelta(minutes=2))
        after = session.execute(text("SELECT current_setting('jit'), current_setting('TimeZone')"))
        assert after.one() == before_row == ("on", "Europe/Berlin")
    assert all(r.t.tzinfo is UTC for r in got)


def test_a_bucket_cache_gives_the_same_buckets_and_sees_an_estimate_added_late(
    migrated, robot, paths
):
    rows = _random_rows(np.random.default_rng(11), 2000)
    _add(migrated, robot, rows)
    every, cache = timedelta(hours=1), downsample.BucketCache()
    # A dashboard's view: from a since a few seconds later each time, to the open end.
    sinces = [T0 + timedelta(hours=5, minutes=20, seconds=s) for s in (0, 4, 9)]
    for since in sinces:
        for until in (None, T0 + timedelta(days=2, hours=3, minutes=7)):
            with Session(migrated) as session:
                got = downsampled(
                    session, robot, since=since, until=until, every=every, cache=cache
                )
                plain = downsampled(session, robot, since=since, until=until, every=every)
            assert got == plain
            _assert_buckets_equal(got, _expected(rows, every, since, until))
    assert (cache.misses, cache.hits) == (2, 4)  # one span per until, then reused
    # An estimate added now for an hour in the cached span (late, out of order):
    late = (T0 + timedelta(hours=30, minutes=1), 0.5, 1e-4, {})
    _add(migrated, robot, [late])
    with Session(migrated) as session:
        got = downsampled(session, robot, since=sinces[0], until=None, every=every, cache=cache)
    assert cache.misses == 3
    _assert_buckets_equal(got, _expected([*rows, late], every, sinces[0], None))
    assert max(b.tcp_error_max_m for b in got) == 0.5


def test_a_bucket_cache_keeps_its_most_recent_spans_only(migrated, robot):
    _add(migrated, robot, _minutes(600))
    cache = downsample.BucketCache(size=2)
    every = timedelta(hours=1)
    with Session(migrated) as session:
        for hours in (0, 1, 2, 0):  # the span from hour 0 was dropped for hour 2's
            since = T0 + timedelta(hours=hours, minutes=1)
            downsampled(session, robot, since=since, until=None, every=every, cache=cache)
    assert (cache.misses, cache.hits) == (4, 0)
    with pytest.raises(ValueError, match="size must be at least 1"):
        downsample.BucketCache(size=0)
