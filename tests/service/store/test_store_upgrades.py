"""Upgrades with data, on SQLite and PostgreSQL: from every revision to head, every row kept.

For each revision of migrations/versions, an empty database is migrated to
it, filled with raw SQL valid at that revision (a robot, runs, contacts,
version 0 and a calibrated version 1 with their events, an accuracy
estimate; from 0003 on also check contacts, a lock row and an emulated arm),
then upgraded to head. Every row must be there with the values it had (read
back raw, as the database holds them, and through the models), every column
added since must be NULL (or its server default) in the old rows, and the
history guards of 0002 must still refuse an edit.

A revision added later is tested with the rows of the last one described
here; if its new columns need values of their own, add them to
:func:`_rows`.
"""

from __future__ import annotations

import hashlib
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from alembic.script import ScriptDirectory
from sqlalchemy import JSON, bindparam, inspect, text
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.store import migrate
from service.store.models import (
    AccuracyEstimate,
    Contact,
    EmulatedArm,
    OffsetVersion,
    RobotLock,
    RobotRow,
    Run,
    VersionEvent,
)
from service.store.types import UTCDateTime
from tests.service.store.test_store_schema import GUARDS, _triggers

REVISIONS = [
    s.revision
    for s in reversed(list(ScriptDirectory.from_config(migrate.alembic_config()).walk_revisions()))
]
T0 = datetime(2026, 12, 14, 6, 0, 0, 250000, tzinfo=UTC)
SETUP = '[robot]\nmodel = "ur5"\n'
SHA = hashlib.sha256(SETUP.encode()).hexdigest()
OFFSETS_1 = [1.5e-3, -2.25e-3, 0.0, 7.5e-4, -1e-4, 3.125e-4]
# Tables and the column that orders their rows.
ORDER = {
    "robots": "id",
    "runs": "id",
    "contacts": "id",
    "accuracy_estimates": "id",
    "offset_versions": "id",
    "version_events": "id",
    "robot_locks": "robot_id",
    "emulated_arms": "robot_id",
    "production_plans": "id",
    "planned_jobs": "id",
    "bookings": "id",
    "schedule_alerts": "id",
    "robot_owners": "robot_id",
    "api_tokens": "id",
    "controller_events": "id",
    "audit_log": "id",
    "store_wake": "id",
}


def _since(revision: str, introduced: str) -> bool:
    """Return whether the schema at ``revision`` has what ``introduced`` added."""
    return REVISIONS.index(revision) >= REVISIONS.index(introduced)


def _contact(id_: int, run_id: int, index: int, role: str, revision: str) -> dict[str, Any]:
    row: dict[str, Any] = {
        "id": id_,
        "run_id": run_id,
        "index_in_run": index,
        "plate": "plate_x",
        **{f"q{j}": 0.1 * j + 0.01 * index for j in range(1, 7)},
        **{name: -0.5 * k for k, name in enumerate(("fx", "fy", "fz", "tx", "ty", "tz"))},
        "robot_time": T0 + timedelta(seconds=10 + index),
        "role": role,
    }
    if _since(revision, "0003"):
        row["residual_m"] = 2.5e-6 * (index + 1)
    return row


def _rows(revision: str) -> list[tuple[str, dict[str, Any]]]:
    """Return the rows to insert at ``revision``, parents first: (table, column values)."""
    robot: dict[str, Any] = {
        "id": 1,
        "name": "arm",
        "setup_toml": SETUP,
        "setup_sha256": SHA,
        "driver": "sim",
        "address": None,
        "thresholds": {"check": {"contacts": 5}},
        "created_at": T0,
    }
    run: dict[str, Any] = {
        "id": 1,
        "robot_id": 1,
        "kind": "calibration",
        "requested_by": "operator",
        "requester": "op",
        "reason": "monthly",
        "state": "succeeded",
        "state_reason": "version 1 activated",
        "created_at": T0,
        "started_at": T0 + timedelta(seconds=1),
        "ended_at": T0 + timedelta(seconds=90),
        "cell_time_s": 84.5,
        "phase": "writing version",
    }
    versions = [
        _version(1, 0, "superseded", None, [0.0] * 6),
        _version(2, 1, "active", 1, OFFSETS_1),
    ]
    events = [
        _event(1, 1, "create", "nominal model (offsets zero)", 0),
        _event(2, 1, "activate", "version 0 of a new robot", 0),
        _event(3, 2, "create", "candidate from a solve", 90),
        _event(4, 2, "activate", "all 4 gates passed", 90),
    ]
    estimate = {
        "id": 1,
        "robot_id": 1,
        "t": T0 + timedelta(minutes=5),
        "tcp_error_m": 1.25e-4,
        "tcp_error_std_m": 2e-5,
        "filter_state": {"mean": [0.0, 1.0], "cov": [[1.0, 0.0], [0.0, 1.0]]},
        "state_version": 1,
    }
    contacts = [_contact(1, 1, 0, "fit", revision), _contact(2, 1, 1, "held_out", revision)]
    rows = [("robots", robot), ("runs", run), *(("contacts", c) for c in contacts)]
    if _since(revision, "0003"):
        robot["check_poses"] = {"plate": [0], "q": [[0.0, -1.5, 1.5, -1.5, -1.5, 0.0]]}
        run["solve_config"] = {"noise": {"q_std": 1.2e-5, "p_std": 5e-6}}
        check_run = {**run, "id": 2, "kind": "check", "state": "running", "phase": "probing"}
        check_run.update(state_reason=None, ended_at=None, cell_time_s=None, solve_config=None)
        rows += [("runs", check_run), ("contacts", _contact(3, 2, 0, "check", revision))]
    rows += [("offset_versions", v) for v in versions]
    rows += [("version_events", e) for e in events]
    rows.append(("accuracy_estimates", estimate))
    if _since(revision, "0003"):
        lock = {
            "robot_id": 1,
            "run_id": 2,
            "holder": "pid 4242 on cell-pc [00c0ffee]",
            "taken_at": T0 + timedelta(seconds=100),
            "lease_until": T0 + timedelta(seconds=130),
        }
        arm = {
            "robot_id": 1,
            "drift": {"offsets": OFFSETS_1, "seed": 7},
            "emulated_time_s": 3600.5,
            "saved_at": T0 + timedelta(seconds=95),
            "sessions": 3,
        }
        rows += [("robot_locks", lock), ("emulated_arms", arm)]
    return rows


def _version(id_: int, number: int, state: str, run_id: int | None, offsets: list[float]):
    return {
        "id": id_,
        "robot_id": 1,
        "version": number,
        "state": state,
        "offsets": offsets,
        "covariance": None
        if run_id is None
        else [[1e-8 if i == j else None for j in range(6)] for i in range(6)],
        "observability": None if run_id is None else {"sigma_min": 0.02},
        "verdict": None if run_id is None else {"ok": True, "reasons": []},
        "residuals": None if run_id is None else {"rms_m": 4.5e-6},
        "run_id": run_id,
        "software_version": "0.1.0",
        "setup_sha256": SHA,
        "identity_sha256": f"{id_:064x}",
        "created_at": T0 + timedelta(seconds=90 * number),
    }


def _event(id_: int, version_id: int, kind: str, reason: str, at_s: int) -> dict[str, Any]:
    return {
        "id": id_,
        "version_id": version_id,
        "kind": kind,
        "who": "op" if version_id == 1 else "run 1",
        "reason": reason,
        "at": T0 + timedelta(seconds=at_s),
    }


def _insert(connection: Connection, table: str, row: dict[str, Any]) -> None:
    """Insert ``row`` with a plain INSERT; times and JSON bound as the store's types write them."""
    names = ", ".join(row)
    values = ", ".join(f":{name}" for name in row)
    statement = text(f"INSERT INTO {table} ({names}) VALUES ({values})")
    for name, value in row.items():
        if isinstance(value, datetime):
            statement = statement.bindparams(bindparam(name, type_=UTCDateTime()))
        elif isinstance(value, dict | list):
            statement = statement.bindparams(bindparam(name, type_=JSON()))
    connection.execute(statement, row)


def _raw(engine: Engine, columns: dict[str, list[str]]) -> dict[str, list[tuple[Any, ...]]]:
    """Return each table's rows as the driver reads them (no type of ours applied)."""
    with engine.connect() as connection:
        return {
            table: [
                tuple(r)
                for r in connection.execute(
                    text(f"SELECT {', '.join(names)} FROM {table} ORDER BY {ORDER[table]}")
                )
            ]
            for table, names in columns.items()
        }


def _columns(engine: Engine) -> dict[str, list[str]]:
    inspector = inspect(engine)
    return {
        table: [c["name"] for c in inspector.get_columns(table)]
        for table in inspector.get_table_names()
        if table != "alembic_version"
    }


@pytest.mark.parametrize("revision", REVISIONS)
def test_an_upgrade_from_a_revision_keeps_every_row_and_its_values(engine: Engine, revision: str):
    assert migrate.upgrade(engine, to=revision).after == revision
    rows = _rows(revision)
    with engine.begin() as connection:
        for table, row in rows:
            _insert(connection, table, row)
    columns_then = _columns(engine)
    assert set(columns_then) >= {table for table, _ in rows}
    raw_then = _raw(engine, columns_then)
    made = {"store_wake": 1} if _since(revision, "0011") else {}  # its migration's one row
    assert {t: len(r) for t, r in raw_then.items() if r} == _counts(rows) | made

    assert migrate.upgrade(engine) == migrate.Upgrade(before=revision, after=migrate.head())
    assert (
        _raw(engine, columns_then) == raw_then
    )  # every row, every value, as the database holds it
    _assert_new_columns_are_empty(engine, columns_then)
    _assert_models_read_the_values(engine, rows)
    assert _triggers(engine) == GUARDS
    _assert_history_still_append_only(engine, rows)


def _counts(rows: list[tuple[str, dict[str, Any]]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for table, _row in rows:
        counts[table] = counts.get(table, 0) + 1
    return counts


def _assert_new_columns_are_empty(engine: Engine, columns_then: dict[str, list[str]]) -> None:
    """Check every column added since holds NULL in the old rows (its default, if it has one)."""
    inspector = inspect(engine)
    for table, names in columns_then.items():
        for column in inspector.get_columns(table):
            if column["name"] in names:
                continue
            with engine.connect() as connection:
                values = (
                    connection.execute(text(f"SELECT {column['name']} FROM {table}"))
                    .scalars()
                    .all()
                )
            if column.get("default") is None:
                assert values == [None] * len(values), (table, column["name"])
            else:
                assert None not in values, (table, column["name"], column["default"])


MODELS = {
    "robots": RobotRow,
    "runs": Run,
    "contacts": Contact,
    "accuracy_estimates": AccuracyEstimate,
    "offset_versions": OffsetVersion,
    "version_events": VersionEvent,
    "robot_locks": RobotLock,
    "emulated_arms": EmulatedArm,
}


def _assert_models_read_the_values(engine: Engine, rows: list[tuple[str, dict[str, Any]]]) -> None:
    """Check the models at head read back each inserted value (times aware UTC, JSON parsed)."""
    with Session(engine) as session:
        for table, row in rows:
            model = MODELS[table]
            key = row["robot_id"] if ORDER[table] == "robot_id" else row["id"]
            stored = session.get_one(model, key)
            read = {name: getattr(stored, name) for name in row}
            assert read == row, table
            assert all(v.tzinfo is UTC for v in read.values() if isinstance(v, datetime))


def _assert_history_still_append_only(engine: Engine, rows: list[tuple[str, dict]]) -> None:
    """Check the guards of 0002 at head: no event edited or deleted, no offset edited."""
    for statement in (
        "UPDATE version_events SET reason = 'rewritten' WHERE id = 1",
        "DELETE FROM version_events WHERE id = 4",
        "UPDATE offset_versions SET offsets = '[0, 0, 0, 0, 0, 0]' WHERE id = 2",
    ):
        with pytest.raises(IntegrityError, match=r"append-only|immutable"), engine.begin() as c:
            c.execute(text(statement))
    with engine.begin() as connection:  # a version's state is what may change
        connection.execute(text("UPDATE offset_versions SET state = 'superseded' WHERE id = 2"))
        connection.execute(text("UPDATE offset_versions SET state = 'active' WHERE id = 1"))
    with engine.connect() as connection:
        reasons = connection.execute(text("SELECT reason FROM version_events ORDER BY id"))
        assert list(reasons.scalars()) == [r["reason"] for t, r in rows if t == "version_events"]
