"""Two calibrations of one robot asked for at once, on SQLite and PostgreSQL: one runs.

Process A is a real calibration (``operation_runner.py``) paused while it
probes; process B is the installed ``zerocal robot calibrate``, refused with
exit 11 naming A's run. A killed with SIGKILL, a third calibrate takes the
robot over at once (the dead holder's lease, an hour, has not passed: on
SQLite its pid being gone is what lets it in, on PostgreSQL the advisory lock
ended with A's connection).

A holder on another host cannot be started from a test: it is a fault
injected by hand, a ``robot_locks`` row naming a pid on another host (and, on
PostgreSQL, a session of the test holding the advisory lock, as that host's
process would).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import func, insert, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from service.commands.robot import robot_add
from service.runs.context import open_store
from service.runs.journal import Request
from service.runs.operations import Operations
from service.store import registry
from service.store.engine import make_engine
from service.store.errors import RobotBusy
from service.store.locks import LOCK_NAMESPACE, lock_status
from service.store.models import Requester, RobotLock, Run, RunState
from tests.support.operation_runner import (
    GUARD_S,
    RunnerProcess,
    running_run,
    start_runner,
    wait_until_unheld,
)
from tests.support.paths import ROOT

CELL = ROOT / "examples" / "cell.toml"
EXE = Path(sys.executable).parent / "zerocal"
BUSY_EXIT = 11
T0 = datetime(2026, 12, 15, 12, 0, tzinfo=UTC)
OTHER_HOST = "cell-pc-2.elsewhere"
REQUEST = Request(Requester.OPERATOR, "test", "lock test")
TAKE_ADVISORY_LOCK = text(
    "SELECT pg_try_advisory_lock(CAST(:namespace AS int), CAST(:robot_id AS int))"
)


class Clock:
    """A clock that stands still until the test moves it (aware UTC)."""

    def __init__(self, now: datetime) -> None:
        self.now = now

    def __call__(self) -> datetime:
        return self.now


def _calibrate(url: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(EXE), "robot", "calibrate", "arm", "--database-url", url, "--json"],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
    )


def _run(engine: Engine, run_id: int) -> Run:
    with Session(engine) as session:
        return session.get_one(Run, run_id)


def _robot_id(engine: Engine) -> int:
    with Session(engine) as session:
        return registry.robot_row(session, "arm").id


def test_a_second_calibration_is_refused_naming_the_run_until_its_holder_dies(
    database_url: str, tmp_path: Path, runners: list[RunnerProcess]
):
    assert EXE.is_file()
    holder = start_runner(runners, database_url, "arm", "probing: contact 1", tmp_path)
    settings = tmp_path / "arm.toml"
    settings.write_text("[calibration]\ncontacts = 20\n")  # what the runner plans too
    with open_store(database_url, environ={}, config={}) as store:
        robot_add(store, "arm", setup=CELL, driver="sim", who="test", config_path=settings)
    holder.go()
    holder.reached()
    engine = make_engine(database_url)
    try:
        run_a = running_run(engine, "arm")
        refused = _calibrate(database_url)
        assert refused.returncode == BUSY_EXIT, refused.stderr
        assert refused.stdout == ""
        assert f"robot 'arm' is busy: run {run_a} (calibration) holds it" in refused.stderr
        assert f"(pid {holder.pid} on {socket.gethostname()}" in refused.stderr
        # B's start-up recovery left the run of a live holder alone, and B made no run.
        assert _run(engine, run_a).state == RunState.RUNNING.value
        with Session(engine) as session:
            assert session.scalar(select(func.count()).select_from(Run)) == 1

        holder.kill()
        wait_until_unheld(engine, _robot_id(engine))
        third = _calibrate(database_url)
        assert third.returncode == 0, third.stderr
        outcome = json.loads(third.stdout)
        assert (outcome["run"], outcome["version"], outcome["activated"]) == (run_a + 1, 1, True)
        aborted = _run(engine, run_a)
        assert (aborted.state, aborted.state_reason) == ("aborted", "process ended during probing")
        assert lock_status(engine, _robot_id(engine)) is None
    finally:
        engine.dispose()


def _other_hosts_run(engine: Engine, robot_id: int) -> int:
    """Fault injection: the running run and lock row of a holder on another host, by hand."""
    with Session(engine) as session, session.begin():
        run = Run(
            robot_id=robot_id,
            kind="calibration",
            requested_by="scheduler",
            requester="zerocal serve",
            reason="planned window",
            state="running",
            created_at=T0,
            started_at=T0,
            phase="probing",
        )
        session.add(run)
        session.flush()
        run_id = run.id
    with engine.begin() as connection:
        connection.execute(
            insert(RobotLock).values(
                robot_id=robot_id,
                run_id=run_id,
                holder=f"zerocal serve: pid 4242 on {OTHER_HOST} [00c0ffee00c0ffee]",
                taken_at=T0,
                lease_until=T0 + timedelta(seconds=30),
            )
        )
    return run_id


def _refused(operations: Operations, run_id: int) -> None:
    with pytest.raises(RobotBusy) as busy:
        operations.run_calibration("arm", request=REQUEST, contacts=20)
    assert busy.value.run_id == run_id
    assert str(busy.value) == (
        f"robot 'arm' is busy: run {run_id} (calibration) holds it"
        f" (zerocal serve: pid 4242 on {OTHER_HOST} since 2026-12-15T12:00:00Z)"
    )


def test_a_holder_on_another_host_keeps_the_robot_while_it_holds(database_url: str):
    """SQLite: until its lease ends. PostgreSQL: while its session holds the advisory lock.

    On PostgreSQL the row's lease does not count either way: refused past it
    while the session lives, let in within it once the session has ended.

    Fault injection (see the module docstring): the other host is a row written
    by hand, and on PostgreSQL a connection of this test holding the lock.
    """
    with open_store(database_url, environ={}, config={}, clock=Clock(T0)) as store:
        robot_add(store, "arm", setup=CELL, driver="sim", who="test")
        engine = store.engine
        robot_id = _robot_id(engine)
        run_id = _other_hosts_run(engine, robot_id)
        during = Operations(engine, clock=Clock(T0 + timedelta(seconds=10)))
        after = Operations(engine, clock=Clock(T0 + timedelta(seconds=31)))
        if engine.dialect.name == "postgresql":
            with engine.connect() as other_host:
                keys = {"namespace": LOCK_NAMESPACE, "robot_id": robot_id}
                taken = other_host.execute(TAKE_ADVISORY_LOCK, keys)
                assert taken.scalar() is True
                for operations in (during, after):  # the lease is only a label here
                    assert operations.recover() == []
                    _refused(operations, run_id)
                other_host.invalidate()  # the other host's process dies: its session ends
        else:
            assert during.recover() == []  # alive within its lease: its run is left running
            _refused(during, run_id)
        assert _run(engine, run_id).state == RunState.RUNNING.value
        with Session(engine) as session:
            assert session.scalar(select(func.count()).select_from(Run)) == 1  # none added
        wait_until_unheld(engine, robot_id)
        # On PostgreSQL the lease is a label: its holder gone, a successor need not wait for it.
        successor = during if engine.dialect.name == "postgresql" else after
        assert successor.recover() == [run_id]
        outcome = successor.run_calibration("arm", request=REQUEST, contacts=20)
        assert outcome.state == RunState.SUCCEEDED and outcome.activated, outcome.reason
        ended = _run(engine, run_id)
        assert (ended.state, ended.state_reason) == ("aborted", "process ended during probing")
