"""The robot run lock on SQLite and PostgreSQL: one holder per robot, across processes.

Holders in other processes are ``lock_holder.py`` (real processes, killed with
SIGKILL where a crash is the point). Faults a real part cannot produce on
demand are injected and say so: a lock row written by hand to stand for a
holder on another host (or for an earlier process that had our pid), and one
renewal made to raise.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import insert, select, text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from service.store import registry
from service.store.errors import LockLost, RobotBusy, RobotLockError, StoreError
from service.store.locks import LOCK_NAMESPACE, hold_robot, holder_alive, lock_status
from service.store.models import RobotLock, RobotRow, Run
from service.store.registry import UnknownRobot
from tests.support.paths import ROOT

CELL = ROOT / "examples" / "cell.toml"
HELPER = ROOT / "tests" / "support" / "lock_holder.py"
GUARD_S = 30.0  # only so that a broken build cannot hang the suite; never a speed check
T0 = datetime(2026, 12, 15, 12, 0, tzinfo=UTC)
HOST = socket.gethostname()


class Clock:
    """A clock that stands still until the test moves it (aware UTC)."""

    def __init__(self, now: datetime = T0) -> None:
        self.now = now

    def __call__(self) -> datetime:
        return self.now


@pytest.fixture
def robot_id(migrated: Engine) -> int:
    with Session(migrated) as session:
        registry.add_robot(
            session, name="arm", setup_path_or_text=CELL, driver="sim", who="op", clock=Clock()
        )
        session.commit()
        return session.scalars(select(RobotRow.id).where(RobotRow.name == "arm")).one()


def _run(engine: Engine, robot_id: int, kind: str = "calibration") -> int:
    with Session(engine) as session, session.begin():
        run = Run(
            robot_id=robot_id,
            kind=kind,
            requested_by="operator",
            requester="op",
            reason="test",
            state="running",
            created_at=T0,
        )
        session.add(run)
        session.flush()
        return run.id


def _eventually(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + GUARD_S
    while not condition():
        assert time.monotonic() < deadline, f"not within {GUARD_S} s: {what}"
        time.sleep(0.02)


def _refusal(engine: Engine, robot_id: int, clock: Clock) -> RobotBusy:
    with (
        pytest.raises(RobotBusy) as refused,
        hold_robot(engine, robot_id, robot="arm", clock=clock),
    ):
        pytest.fail("a second hold was granted")
    return refused.value


@pytest.fixture
def spawn(migrated: Engine, robot_id: int) -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """Start ``lock_holder.py`` processes on the test database; end any still running."""
    started: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        url = migrated.url.render_as_string(hide_password=False)
        process = subprocess.Popen(
            [sys.executable, str(HELPER), url, str(robot_id), "arm", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        started.append(process)
        return process

    yield start
    for process in started:
        if process.poll() is None:
            process.kill()
        process.communicate(timeout=GUARD_S)


def _ready(process: subprocess.Popen[str]) -> None:
    assert process.stdout is not None
    line = process.stdout.readline()
    assert line == "READY\n", line + (process.stderr.read() if process.stderr else "")


def test_a_second_hold_is_refused_naming_the_run(migrated: Engine, robot_id: int):
    clock = Clock()
    run = _run(migrated, robot_id)
    assert lock_status(migrated, robot_id) is None
    assert not holder_alive(migrated, robot_id, clock=clock)
    with hold_robot(migrated, robot_id, robot="arm", clock=clock) as first:
        assert first.robot_id == robot_id and first.robot == "arm"
        assert first.holder.startswith(f"pid {os.getpid()} on {HOST} [")
        first.attach(run)
        busy = _refusal(migrated, robot_id, clock)
        assert str(busy) == (
            f"robot 'arm' is busy: run {run} (calibration) holds it "
            f"(pid {os.getpid()} on {HOST} since 2026-12-15T12:00:00Z)"
        )
        assert (busy.robot, busy.run_id, busy.run_kind, busy.taken_at) == (
            "arm",
            run,
            "calibration",
            T0,
        )
        assert isinstance(busy, RobotLockError) and not isinstance(busy, StoreError)
        info = lock_status(migrated, robot_id)
        assert info is not None
        assert (info.run_id, info.run_kind, info.holder) == (run, "calibration", first.holder)
        assert (info.taken_at, info.lease_until) == (T0, T0 + timedelta(seconds=30))
        assert holder_alive(migrated, robot_id, clock=clock)
        first.check()
    assert lock_status(migrated, robot_id) is None
    assert not holder_alive(migrated, robot_id, clock=clock)
    with hold_robot(migrated, robot_id, robot="arm", clock=clock, holder="zerocal serve") as again:
        assert again.holder.startswith(f"zerocal serve: pid {os.getpid()} on {HOST} [")
        with Session(migrated) as session:
            info = lock_status(session, robot_id)
        assert info is not None and info.run_id is None and info.holder == again.holder


def test_a_hold_without_its_run_yet_is_a_run_being_started(migrated: Engine, robot_id: int):
    clock = Clock()
    with hold_robot(migrated, robot_id, robot="arm", clock=clock, holder="zerocal serve"):
        busy = _refusal(migrated, robot_id, clock)
    assert busy.run_id is None
    assert str(busy) == (
        "robot 'arm' is busy: a run being started by "
        f"zerocal serve: pid {os.getpid()} on {HOST} holds it (since 2026-12-15T12:00:00Z)"
    )


def test_a_second_process_is_refused_naming_the_run(migrated: Engine, robot_id: int, spawn):
    run = _run(migrated, robot_id, kind="check")
    first = spawn("--run", str(run))
    _ready(first)
    second = spawn()
    out, err = second.communicate(timeout=GUARD_S)
    assert second.returncode == 3, err
    assert out.startswith(f"BUSY robot 'arm' is busy: run {run} (check) holds it (pid {first.pid} ")
    assert holder_alive(migrated, robot_id, clock=lambda: datetime.now(UTC))
    out, err = first.communicate("\n", timeout=GUARD_S)
    assert (first.returncode, out) == (0, "RELEASED\n"), err
    assert lock_status(migrated, robot_id) is None
    with hold_robot(migrated, robot_id, robot="arm", clock=Clock()):
        pass


N_AT_ONCE = 4


def test_processes_trying_at_once_get_one_hold(migrated: Engine, robot_id: int, spawn):
    # On SQLite a deferred BEGIN lets two takers read the row free, and the
    # second's write then fails "database is locked": BEGIN IMMEDIATE makes
    # them queue, so each gets the hold or a refusal, never a store error.
    takers = [spawn("--go") for _ in range(N_AT_ONCE)]
    for taker in takers:
        assert taker.stdout is not None and taker.stdout.readline() == "WAITING\n"
    for taker in takers:
        assert taker.stdin is not None
        taker.stdin.write("\n")
        taker.stdin.flush()
    firsts = [taker.stdout.readline() if taker.stdout else "" for taker in takers]
    assert sorted(line.split(" ")[0] for line in firsts) == ["BUSY"] * (N_AT_ONCE - 1) + [
        "READY\n"
    ], [taker.stderr.read() if taker.stderr else "" for taker in takers if taker.poll()]
    for taker in takers:
        _out, err = taker.communicate("\n", timeout=GUARD_S)
        assert taker.returncode in (0, 3), err
    assert lock_status(migrated, robot_id) is None


def test_a_holder_killed_with_sigkill_frees_the_robot(migrated: Engine, robot_id: int, spawn):
    now = Clock(datetime.now(UTC))  # the helper's lease (30 s) runs on the wall clock
    run = _run(migrated, robot_id)
    holder = spawn("--run", str(run))
    _ready(holder)
    assert holder_alive(migrated, robot_id, clock=now)
    holder.send_signal(signal.SIGKILL)
    if migrated.dialect.name == "sqlite":
        # Dead but not reaped (a zombie): already gone for the lock.
        os.waitid(os.P_PID, holder.pid, os.WEXITED | os.WNOWAIT)
        assert not holder_alive(migrated, robot_id, clock=now)
    else:
        holder.wait(timeout=GUARD_S)
        # The server frees the lock when it reads the closed socket, a moment after the kill.
        _eventually(lambda: not holder_alive(migrated, robot_id, clock=now), "lock freed")
    left = lock_status(migrated, robot_id)
    assert left is not None and left.run_id == run  # the interrupted run, for crash recovery
    with hold_robot(migrated, robot_id, robot="arm", clock=now) as successor:
        info = lock_status(migrated, robot_id)
        assert info is not None and info.holder == successor.holder and info.run_id is None
    holder.wait(timeout=GUARD_S)
    assert holder.returncode == -signal.SIGKILL


def _write_row(engine: Engine, robot_id: int, holder: str, run_id: int | None) -> None:
    """Fault injection: a lock row put there by hand, standing for a holder we cannot start."""
    with engine.begin() as connection:
        connection.execute(
            insert(RobotLock).values(
                robot_id=robot_id,
                run_id=run_id,
                holder=holder,
                taken_at=T0,
                lease_until=T0 + timedelta(seconds=30),
            )
        )


def test_a_holder_on_another_host_is_replaced_only_after_its_lease(migrated: Engine, robot_id: int):
    run = _run(migrated, robot_id)
    _write_row(migrated, robot_id, "pid 1 on cell-pc-2.elsewhere [00c0ffee]", run)
    during, after = Clock(T0 + timedelta(seconds=29)), Clock(T0 + timedelta(seconds=30))
    if migrated.dialect.name == "postgresql":
        # The row only names a holder; no session holds the advisory lock.
        assert not holder_alive(migrated, robot_id, clock=during)
        with hold_robot(migrated, robot_id, robot="arm", clock=during):
            pass
        return
    assert holder_alive(migrated, robot_id, clock=during)
    busy = _refusal(migrated, robot_id, during)
    assert str(busy).endswith(
        f"run {run} (calibration) holds it"
        " (pid 1 on cell-pc-2.elsewhere since 2026-12-15T12:00:00Z)"
    )
    assert not holder_alive(migrated, robot_id, clock=after)
    with hold_robot(migrated, robot_id, robot="arm", clock=after) as successor:
        info = lock_status(migrated, robot_id)
        assert info is not None and info.holder == successor.holder and info.taken_at == after.now


def test_a_row_left_by_an_earlier_process_with_our_pid_is_taken_at_once(
    migrated: Engine, robot_id: int
):
    # Fault injection: a restarted container's service often gets the pid its predecessor had.
    _write_row(migrated, robot_id, f"pid {os.getpid()} on {HOST} [0123abcd]", None)
    clock = Clock(T0 + timedelta(seconds=1))
    assert not holder_alive(migrated, robot_id, clock=clock)
    with hold_robot(migrated, robot_id, robot="arm", clock=clock):
        assert holder_alive(migrated, robot_id, clock=clock)


def _rows_lease(engine: Engine, robot_id: int) -> datetime | None:
    info = lock_status(engine, robot_id)
    return None if info is None else info.lease_until


def test_renewal_keeps_a_live_holder(migrated: Engine, robot_id: int):
    clock = Clock()
    with hold_robot(migrated, robot_id, robot="arm", clock=clock, lease_s=0.3) as hold:
        clock.now = T0 + timedelta(minutes=10)  # far past the first lease
        renewed = clock.now + timedelta(seconds=0.3)
        _eventually(lambda: _rows_lease(migrated, robot_id) == renewed, "the lease renewed")
        assert holder_alive(migrated, robot_id, clock=clock)
        _refusal(migrated, robot_id, clock)
        hold.check()
        assert not hold.wait_lost(0)


def _terminate_holders_session(engine: Engine, robot_id: int) -> None:
    """Drop the holder's PostgreSQL connection from the server side (a real fault, on demand)."""
    with engine.connect() as connection:
        ended = (
            connection.execute(
                text(
                    "SELECT pg_terminate_backend(pid) FROM pg_locks WHERE locktype = 'advisory'"
                    " AND classid = CAST(:namespace AS oid) AND objid = CAST(:robot_id AS oid)"
                    " AND objsubid = 2"
                    # advisory locks are per database: only this test's
                    " AND database = (SELECT oid FROM pg_database"
                    " WHERE datname = current_database())"
                ),
                {"namespace": LOCK_NAMESPACE, "robot_id": robot_id},
            )
            .scalars()
            .all()
        )
    assert ended == [True]


def _lose(engine: Engine, robot_id: int) -> Clock:
    """Take the robot from under its holder: its lease passed (SQLite), its connection cut (PG)."""
    later = Clock(T0 + timedelta(seconds=31))
    if engine.dialect.name == "postgresql":
        _terminate_holders_session(engine, robot_id)
        _eventually(lambda: not holder_alive(engine, robot_id, clock=later), "lock freed")
    return later


def test_a_lost_hold_is_reported_by_check(migrated: Engine, robot_id: int):
    run = _run(migrated, robot_id)
    with hold_robot(migrated, robot_id, robot="arm", clock=Clock()) as first:
        later = _lose(migrated, robot_id)
        with hold_robot(migrated, robot_id, robot="arm", clock=later) as successor:
            with pytest.raises(LockLost, match="lock on robot 'arm' lost: "):
                first.check()
            with pytest.raises(LockLost):
                first.attach(run)
            successor.attach(run)
        info = lock_status(migrated, robot_id)
        assert info is None
    assert lock_status(migrated, robot_id) is None


def test_the_renewal_thread_finds_a_lost_hold(migrated: Engine, robot_id: int):
    with hold_robot(migrated, robot_id, robot="arm", clock=Clock(), lease_s=0.3) as first:
        later = _lose(migrated, robot_id)
        with hold_robot(migrated, robot_id, robot="arm", clock=later) as successor:
            assert first.wait_lost(GUARD_S)
            with pytest.raises(LockLost):
                first.check()
            successor.check()
        # Leaving the lost hold must not delete a successor's row: take it again, then leave.
        with hold_robot(migrated, robot_id, robot="arm", clock=later) as third:
            pass
    assert lock_status(migrated, robot_id) is None
    assert third.holder != first.holder


def test_a_loss_the_holder_never_checked_is_raised_when_its_block_ends(
    migrated: Engine, robot_id: int
):
    with pytest.raises(LockLost, match="lock on robot 'arm' lost"):
        with hold_robot(migrated, robot_id, robot="arm", clock=Clock(), lease_s=0.3) as first:
            later = _lose(migrated, robot_id)
            with hold_robot(migrated, robot_id, robot="arm", clock=later):
                assert first.wait_lost(GUARD_S)
    assert lock_status(migrated, robot_id) is None


def test_a_failed_renewal_is_logged_and_retried(
    migrated: Engine, robot_id: int, caplog: pytest.LogCaptureFixture
):
    clock = Clock()
    with hold_robot(migrated, robot_id, robot="arm", clock=clock, lease_s=0.3) as hold:
        backend = hold._backend
        real_renew = backend.renew
        failures: list[datetime] = []

        def renew_failing_once(lease_until: datetime) -> bool:
            # Fault injection: the database refusing one renewal (busy, unreachable).
            if not failures:
                failures.append(lease_until)
                raise StoreError("test", "injected renewal failure")
            return real_renew(lease_until)

        backend.renew = renew_failing_once  # type: ignore[method-assign]
        clock.now = T0 + timedelta(minutes=1)
        renewed = clock.now + timedelta(seconds=0.3)
        _eventually(lambda: _rows_lease(migrated, robot_id) == renewed, "renewed after a failure")
        hold.check()
    assert failures
    logged = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert [r.getMessage() for r in logged] == ["robot 'arm': renewing the lock lease failed"]
    assert logged[0].exc_info is not None and "injected renewal failure" in str(
        logged[0].exc_info[1]
    )


def test_bad_requests_are_refused_with_what_was_wrong(migrated: Engine, robot_id: int):
    clock = Clock()
    with (
        pytest.raises(UnknownRobot, match="robot 'ghost'"),
        hold_robot(migrated, robot_id + 1, robot="ghost", clock=clock),
    ):
        pytest.fail("held a robot that is not in the store")
    with (
        pytest.raises(ValueError, match=f"robot id {robot_id} is 'arm', not 'other'"),
        hold_robot(migrated, robot_id, robot="other", clock=clock),
    ):
        pytest.fail("held a robot by the wrong name")
    with (
        pytest.raises(ValueError, match="lease_s must be positive"),
        hold_robot(migrated, robot_id, robot="arm", clock=clock, lease_s=0),
    ):
        pytest.fail("held with no lease")
    with (
        pytest.raises(ValueError, match="holder label longer than"),
        hold_robot(migrated, robot_id, robot="arm", clock=clock, holder="x" * 300),
    ):
        pytest.fail("held with an overlong label")
    with hold_robot(migrated, robot_id, robot="arm", clock=clock) as hold:
        with pytest.raises(ValueError, match="run 999 cannot hold robot 'arm': no such"):
            hold.attach(999)
        hold.check()
    assert lock_status(migrated, robot_id) is None
