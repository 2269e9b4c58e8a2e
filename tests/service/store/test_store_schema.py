"""The store's schema on SQLite and PostgreSQL: migrations, invariants the database keeps, times."""

from __future__ import annotations

import hashlib
import sqlite3
from datetime import UTC, datetime, timedelta, timezone

import pytest
from sqlalchemy import inspect, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError, StatementError
from sqlalchemy.orm import Session

from service.store import migrate
from service.store.engine import make_engine
from service.store.errors import StoreError
from service.store.models import Base, OffsetVersion, RobotRow, Run, VersionEvent

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
TABLES = {
    "robots",
    "runs",
    "contacts",
    "accuracy_estimates",
    "offset_versions",
    "version_events",
    "robot_locks",
    "emulated_arms",
    "production_plans",
    "planned_jobs",
    "bookings",
    "schedule_alerts",
    "robot_owners",
    "api_tokens",
    "controller_events",
    "audit_log",
    "store_wake",
}


def _robot(name: str, created_at: datetime = T0) -> RobotRow:
    setup = f'[robot]\nmodel = "ur5"  # {name}\n'
    return RobotRow(
        name=name,
        setup_toml=setup,
        setup_sha256=hashlib.sha256(setup.encode()).hexdigest(),
        driver="sim",
        address=None,
        thresholds={},
        created_at=created_at,
    )


def _version(robot: RobotRow, number: int, state: str) -> OffsetVersion:
    return OffsetVersion(
        robot_id=robot.id,
        version=number,
        state=state,
        offsets=[0.0] * 6,
        covariance=None,
        observability=None,
        verdict=None,
        residuals=None,
        run_id=None,
        software_version="0.1.0",
        setup_sha256=robot.setup_sha256,
        identity_sha256="0" * 64,
        created_at=T0 + timedelta(minutes=number),
    )


def _run(robot_id: int, state: str = "planned") -> Run:
    return Run(
        robot_id=robot_id,
        kind="check",
        requested_by="operator",
        requester="tester",
        reason="test",
        state=state,
        created_at=T0,
    )


def test_upgrade_from_empty_creates_the_tables_and_current_is_head(engine: Engine):
    assert migrate.current(engine) is None
    outcome = migrate.upgrade(engine)
    assert outcome == migrate.Upgrade(before=None, after=migrate.head())
    assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
    assert set(Base.metadata.tables) == TABLES
    assert migrate.current(engine) == migrate.head()


def test_a_second_upgrade_is_a_no_op_and_keeps_the_rows(migrated: Engine):
    with Session(migrated) as session, session.begin():
        session.add(_robot("cell7-ur5"))
    again = migrate.upgrade(migrated)
    assert again == migrate.Upgrade(before=migrate.head(), after=migrate.head())
    with Session(migrated) as session:
        assert session.scalars(select(RobotRow.name)).all() == ["cell7-ur5"]


def test_alembic_check_finds_the_models_and_migrations_equal(migrated: Engine):
    migrate.check(migrated)  # raises on any difference


def test_alembic_check_sees_a_schema_that_differs(migrated: Engine):
    # The control for the test above: the comparison does look at the indexes.
    with migrated.begin() as connection:
        connection.execute(text("DROP INDEX uq_offset_versions_one_active"))
    with pytest.raises(StoreError, match="models and migrations differ"):
        migrate.check(migrated)


def test_the_database_refuses_a_second_active_version_of_a_robot(migrated: Engine):
    with Session(migrated) as session:
        arm, other = _robot("arm"), _robot("other")
        session.add_all([arm, other])
        session.flush()
        session.add_all([_version(arm, 0, "active"), _version(other, 0, "active")])
        session.add_all([_version(arm, n, "superseded") for n in (1, 2, 3)])
        session.commit()
        session.add(_version(arm, 4, "active"))
        with pytest.raises(IntegrityError, match=r"uq_offset_versions_one_active|UNIQUE"):
            session.commit()
        session.rollback()
        states = session.execute(
            select(OffsetVersion.version, OffsetVersion.state)
            .where(OffsetVersion.robot_id == arm.id)
            .order_by(OffsetVersion.version)
        ).all()
        assert [tuple(row) for row in states] == [
            (0, "active"),
            (1, "superseded"),
            (2, "superseded"),
            (3, "superseded"),
        ]


def test_the_database_refuses_a_version_number_twice_for_one_robot(migrated: Engine):
    with Session(migrated) as session:
        arm = _robot("arm")
        session.add(arm)
        session.flush()
        session.add_all([_version(arm, 1, "candidate"), _version(arm, 1, "rejected")])
        with pytest.raises(IntegrityError):
            session.commit()


def test_the_database_refuses_a_state_outside_the_enumeration(migrated: Engine):
    with Session(migrated) as session:
        arm = _robot("arm")
        session.add(arm)
        session.flush()
        session.add(_run(arm.id, state="done"))
        with pytest.raises(IntegrityError, match="ck_runs_state"):
            session.commit()


def test_foreign_keys_are_enforced(migrated: Engine):
    # On SQLite this holds only because every connection switches them on (and
    # the migration, which switched them off on its connection, back on).
    with Session(migrated) as session:
        session.add(_run(robot_id=999))
        with pytest.raises(IntegrityError, match=r"FOREIGN KEY|foreign key"):
            session.commit()


def test_a_naive_datetime_is_refused(migrated: Engine):
    with Session(migrated) as session:
        session.add(_robot("arm", created_at=datetime(2026, 12, 14, 6, 0)))
        with pytest.raises(StatementError, match="naive datetime") as info:
            session.commit()
        assert isinstance(info.value.orig, ValueError)


def test_a_time_round_trips_as_the_same_instant_in_aware_utc(migrated: Engine):
    written = datetime(2026, 12, 14, 8, 30, 15, 123456, tzinfo=timezone(timedelta(hours=2)))
    with Session(migrated) as session, session.begin():
        session.add(_robot("arm", created_at=written))
    with Session(migrated) as session:
        read = session.scalars(select(RobotRow.created_at)).one()
    assert read == written
    assert read.tzinfo is UTC
    assert (read.hour, read.microsecond) == (6, 123456)
    with migrated.connect() as connection:
        # What is stored is the UTC wall time, not the +02:00 one with its offset dropped.
        stored = connection.execute(text("SELECT created_at FROM robots")).scalar_one()
    if migrated.dialect.name == "sqlite":
        assert str(stored).startswith("2026-12-14 06:30:15.123456")
    else:
        assert stored == written


def test_a_schema_from_an_unknown_revision_is_refused_and_left_alone(migrated: Engine):
    with migrated.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = 'f00dfeed'"))
    with pytest.raises(StoreError, match="revision f00dfeed is unknown to this zerocal"):
        migrate.upgrade(migrated)
    assert migrate.current(migrated) == "f00dfeed"


def test_on_sqlite_the_upgrade_refuses_to_commit_rows_without_their_parent(tmp_path):
    # The migration runs with foreign keys off (ECOSYSTEM.md's cascade trap), so
    # PRAGMA foreign_key_check is what stands between it and orphaned rows.
    path = tmp_path / "store.db"
    store = make_engine(f"sqlite:///{path}")
    try:
        migrate.upgrade(store)
        with sqlite3.connect(path) as raw:  # foreign keys off: the default of a raw connection
            raw.execute(
                "INSERT INTO runs (robot_id, kind, requested_by, requester, reason, state, "
                "created_at) VALUES (42, 'check', 'operator', 'x', 'y', 'planned', "
                "'2026-12-14 06:00:00.000000')"
            )
        raw.close()
        with pytest.raises(StoreError, match="1 rows with a missing parent in runs"):
            migrate.upgrade(store)
    finally:
        store.dispose()


GUARDS = {
    "version_events_no_update",
    "version_events_no_delete",
    "offset_versions_no_delete",
    "offset_versions_immutable",
    "audit_log_no_update",
    "audit_log_no_delete",
    "controller_events_no_update",
    "controller_events_no_delete",
}


def _triggers(engine: Engine) -> set[str]:
    if engine.dialect.name == "sqlite":
        query = "SELECT name FROM sqlite_master WHERE type = 'trigger'"
    else:
        query = "SELECT tgname FROM pg_trigger WHERE NOT tgisinternal"
    with engine.connect() as connection:
        return {row[0] for row in connection.execute(text(query))}


def _history(session: Session) -> tuple[OffsetVersion, VersionEvent]:
    arm = _robot("arm")
    session.add(arm)
    session.flush()
    version = _version(arm, 0, "active")
    session.add(version)
    session.flush()
    event = VersionEvent(version_id=version.id, kind="create", who="test", reason="nominal", at=T0)
    session.add(event)
    session.commit()
    return version, event


def test_the_history_guards_exist_at_head(migrated: Engine):
    # Autogenerate does not see triggers, and a batch rebuild on SQLite drops them.
    assert _triggers(migrated) == GUARDS


@pytest.mark.parametrize("change", ["edit event", "delete event", "edit offsets", "delete version"])
def test_the_history_is_append_only(migrated: Engine, change: str):
    with Session(migrated) as session:
        version, event = _history(session)
        if change == "edit event":
            event.reason = "rewritten"
        elif change == "delete event":
            session.delete(event)
        elif change == "edit offsets":
            version.offsets = [0.1] * 6
        else:  # one with no event pointing at it: the trigger, not the foreign key, refuses
            lone = _version(session.get_one(RobotRow, version.robot_id), 1, "superseded")
            session.add(lone)
            session.commit()
            session.delete(lone)
        with pytest.raises(IntegrityError, match=r"append-only|immutable|are kept"):
            session.commit()


def test_a_version_may_change_its_state(migrated: Engine):
    with Session(migrated) as session:
        version, _event = _history(session)
        version.state = "superseded"
        session.commit()
    with Session(migrated) as session:
        assert session.scalars(select(OffsetVersion.state)).one() == "superseded"


def test_an_upgrade_from_the_first_revision_keeps_the_rows(engine: Engine):
    assert migrate.upgrade(engine, to="0001") == migrate.Upgrade(before=None, after="0001")
    with Session(engine) as session:
        version, event = _history(session)
        # From the identity map: loading the rows would ask for columns of later revisions.
        ids = (inspect(version).identity[0], inspect(event).identity[0])
    assert migrate.upgrade(engine).after == migrate.head()
    with Session(engine) as session:
        assert session.scalars(select(OffsetVersion.id)).all() == [ids[0]]
        assert session.scalars(select(VersionEvent.id)).all() == [ids[1]]
        assert session.scalars(select(RobotRow.name)).all() == ["arm"]
    assert _triggers(engine) == GUARDS
