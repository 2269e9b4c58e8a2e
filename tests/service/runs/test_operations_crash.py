"""A calibration killed with SIGKILL at each of its steps, on SQLite and PostgreSQL.

The calibration runs in a real process (``operation_runner.py``) that stops
dead at a phase and is killed there: no ``finally``, no rollback, no lock
release runs. The test process then opens the store as the service does at
start (:func:`service.runs.context.open_store`, which recovers) and finds
the run ``aborted`` in the phase it died in, its committed contacts kept, no
trace of a version it did not commit, the active version unchanged, and the
robot free for the next calibration: on SQLite because the lock row's holder
is a pid of this host that is gone (its lease, an hour, has not passed), on
PostgreSQL because the advisory lock ended with the killed connection.

One test a backend walks the steps in turn on one robot (version 1 active
first): each killed run's recovery is checked before the next calibration
starts, and that one is the first one's successor.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import Session

from service.commands.robot import robot_add
from service.runs.context import open_store
from service.runs.journal import Request
from service.store import registry
from service.store.engine import SQLITE_BEGIN, make_engine
from service.store.locks import lock_status
from service.store.models import Contact, OffsetVersion, Requester, Run, RunState, VersionEvent
from tests.support.operation_runner import (
    RunnerProcess,
    running_run,
    start_runner,
    wait_until_unheld,
)
from tests.support.paths import ROOT

CELL = ROOT / "examples" / "cell.toml"
CONTACTS = 20  # enough for the example cell's six offsets and its held-out gate
REQUEST = Request(Requester.OPERATOR, "test", "crash test")


@dataclass(frozen=True)
class History:
    """The robot's versions and their events as committed: what a crash must not change."""

    versions: list[tuple[Any, ...]]  # (id, version, state, run id)
    events: list[tuple[Any, ...]]  # (id, version id, kind, who)

    @property
    def active(self) -> int:
        """Return the active version's number."""
        (number,) = [v for _, v, state, _ in self.versions if state == "active"]
        return number


def _history(engine: Engine) -> History:
    with Session(engine) as session:
        versions = session.execute(
            select(
                OffsetVersion.id, OffsetVersion.version, OffsetVersion.state, OffsetVersion.run_id
            ).order_by(OffsetVersion.id)
        ).all()
        events = session.execute(
            select(
                VersionEvent.id, VersionEvent.version_id, VersionEvent.kind, VersionEvent.who
            ).order_by(VersionEvent.id)
        ).all()
    return History([tuple(v) for v in versions], [tuple(e) for e in events])


def _contacts(engine: Engine, run_id: int) -> list[tuple[int, str]]:
    with Session(engine) as session:
        rows = session.execute(
            select(Contact.index_in_run, Contact.role)
            .where(Contact.run_id == run_id)
            .order_by(Contact.index_in_run)
        ).all()
    return [(r.index_in_run, r.role) for r in rows]


def _assert_version_write_pending(url: str, engine: Engine, committed: History) -> None:
    """Check the killed process is inside the version's transaction, its rows not committed.

    SQLite: its connection holds the write lock (another writer is refused at
    once). PostgreSQL: a backend that is not ours holds a row-write lock on
    ``offset_versions``. On both, what is committed is still the history before.
    """
    if engine.dialect.name == "sqlite":
        raw = sqlite3.connect(str(make_url(url).database), timeout=0, isolation_level=None)
        try:
            with pytest.raises(sqlite3.OperationalError, match="database is locked"):
                raw.execute("BEGIN IMMEDIATE")
        finally:
            raw.close()
    else:
        with engine.connect() as connection:
            writers = connection.execute(
                text(
                    "SELECT count(*) FROM pg_locks l JOIN pg_class c ON c.oid = l.relation "
                    "WHERE c.relname = 'offset_versions' AND l.mode = 'RowExclusiveLock' "
                    "AND l.granted AND l.pid <> pg_backend_pid() AND l.database = "
                    "(SELECT oid FROM pg_database WHERE datname = current_database())"
                )
            ).scalar_one()
        assert writers == 1
    assert _history(engine) == committed


@dataclass(frozen=True)
class Step:
    """Where a calibration is killed: the hook's name, the run's phase, contacts planned."""

    stop_at: str
    phase: str
    contacts: int
    committed: int  # contacts the run has committed when it is killed


STEPS = (
    Step("probing: contact 3", "probing", CONTACTS, 3),
    # It is killed before the solve: fewer contacts than a solve needs would do, 10 are quick.
    Step("solving", "solving", 10, 10),
    Step("writing version: in transaction", "writing version", CONTACTS, CONTACTS),
)


def test_a_calibration_killed_at_any_step_is_aborted_and_the_versions_stay_as_they_were(
    database_url: str, tmp_path: Path, runners: list[RunnerProcess]
):
    """Version 1 active; three calibrations killed one after the other; then one that ends.

    Each killed run's successor is the next one: it must take the robot over
    from the killed holder (whose lease has not passed) to get to its own
    step; the last calibration ends and writes version 2.
    """
    killed = [
        start_runner(runners, database_url, "arm", s.stop_at, tmp_path, contacts=s.contacts)
        for s in STEPS
    ]  # their imports run while this process calibrates
    with open_store(database_url, environ={}, config={}) as store:
        robot_add(store, "arm", setup=CELL, driver="sim", who="test")
        first = store.operations.run_calibration("arm", request=REQUEST, contacts=CONTACTS)
        assert first.activated and first.candidate.version == 1, first.reason
        before = _history(store.engine)
    assert before.active == 1
    for step, runner in zip(STEPS, killed, strict=True):
        runner.go()
        assert runner.reached() == step.committed, step
        run_id = _kill(database_url, runner, step, before)
        with open_store(database_url, environ={}, config={}) as store:
            _assert_recovered(store.engine, run_id, step, before)
    with open_store(database_url, environ={}, config={}) as store:
        last = store.operations.run_calibration("arm", request=REQUEST, contacts=CONTACTS)
        assert last.state in (RunState.SUCCEEDED, RunState.REJECTED), last.reason
        assert last.candidate.version == 2  # no number taken by a killed run
        assert lock_status(store.engine, _robot_id(store.engine)) is None  # released


def _kill(url: str, runner: RunnerProcess, step: Step, before: History) -> int:
    """Kill the runner at its step; check what it left; return its run's id."""
    base = make_engine(url)
    # The test reads while the runner may be paused inside its write
    # transaction: deferred transactions (SQLite), which do not wait for it.
    engine = base.execution_options(**{SQLITE_BEGIN: "BEGIN"})
    try:
        run_id = running_run(engine, "arm")
        if step.stop_at.endswith("in transaction"):
            _assert_version_write_pending(url, engine, before)
        runner.kill()
        _assert_left_as_the_crash_left_it(engine, run_id, step.phase, runner.pid)
    finally:
        base.dispose()
    return run_id


def _robot_id(engine: Engine) -> int:
    with Session(engine) as session:
        return registry.robot_row(session, "arm").id


def _assert_left_as_the_crash_left_it(engine: Engine, run_id: int, phase: str, pid: int) -> None:
    """Check the store as the kill left it: the run running in its phase, the lock row stale."""
    with Session(engine) as session:
        run = session.get_one(Run, run_id)
        assert (run.state, run.phase, run.ended_at) == ("running", phase, None)
    robot_id = _robot_id(engine)
    left = lock_status(engine, robot_id)
    assert left is not None and left.run_id == run_id
    assert left.shown_holder.startswith(f"pid {pid} on ")
    # An hour's lease, not passed: on SQLite only the dead pid lets a successor in.
    assert left.lease_until > datetime.now(UTC) + timedelta(minutes=30)
    wait_until_unheld(engine, robot_id)


def _assert_recovered(engine: Engine, run_id: int, step: Step, before: History) -> None:
    """Check the store after the recovery: run aborted, contacts kept, no version of the run."""
    with Session(engine) as session:
        run = session.get_one(Run, run_id)
        assert run.state == RunState.ABORTED.value
        assert run.state_reason == f"process ended during {step.phase}"
        assert run.ended_at is not None and run.phase == step.phase
        assert session.scalar(select(func.count()).where(OffsetVersion.run_id == run_id)) == 0
    contacts = _contacts(engine, run_id)
    assert [index for index, _ in contacts] == list(range(step.committed))
    if step.phase != "probing":
        assert {role for _, role in contacts} == {"fit", "held_out"}
    after = _history(engine)
    assert after == before  # no version, no event, no state moved
    assert not [e for e in after.events if e[3] == f"run {run_id}"]
    assert after.active == before.active
