"""One run per robot at a time, across processes: the robot's run lock, kept in the database.

A run holds its robot with :func:`hold_robot` while it moves the arm; a second
taker gets :class:`~service.store.errors.RobotBusy` naming the run. The
``robot_locks`` row names the holder (label, pid, host, a random token) and the run.

- PostgreSQL: the lock is a session advisory lock (key ``LOCK_NAMESPACE``,
  robot id) on a connection kept open for the whole hold, so a holder that
  dies frees it when the server sees its connection close. The row is only a
  label, written in single-statement (committed) transactions, so writing it
  never waits on another holder.
- SQLite: the row is the lock, taken in a ``BEGIN IMMEDIATE`` transaction (the
  writer lock at once, so two processes cannot both find it free). It is
  taken when absent, when its lease has passed, or when its holder is a
  process of this host that is gone; a holder on another host is only
  replaced after its lease.

On both, a daemon thread renews the lease every ``lease_s / 3`` and checks the
hold is still ours; :meth:`RobotHold.check` raises :class:`~service.store.errors.LockLost`
once it is not. A lease cannot stop a holder that stalled past it from moving
after a successor took over: holders call :meth:`RobotHold.check` before each
motion. Lease times come from the injected clock (aware UTC); the period is wall time.
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import Delete, Update, delete, insert, select, text, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from service.store.engine import SQLITE_BEGIN, unavailable_as_store_error
from service.store.errors import LockLost, RobotBusy
from service.store.models import RobotLock, RobotRow, Run
from service.store.processes import HOLDER, host_name, pid_gone
from service.store.registry import Clock, UnknownRobot

__all__ = ["LOCK_NAMESPACE", "LockInfo", "RobotHold", "hold_robot", "holder_alive", "lock_status"]

logger = logging.getLogger("zerocal.locks")  # the service's JSON log (service.core.logs)

# First key of zerocal's two-key advisory locks (ASCII "zero"); the second is the robot id.
# The migration lock's one-key form lives in another key space (pg_locks objsubid 1, not 2).
LOCK_NAMESPACE = 0x7A65726F
HOLDER_LENGTH = 255  # robot_locks.holder
_TOKEN = re.compile(r" \[[0-9a-f]+\]$")
# Tokens of the holds this process has now: a row with our pid but another
# token was left by an earlier process that had our pid (a restarted container).
_LIVE_TOKENS: set[str] = set()
_LIVE_GUARD = threading.Lock()


@dataclass(frozen=True, kw_only=True)
class LockInfo:
    """A robot's ``robot_locks`` row: who holds (or, after a crash, last held) it.

    ``holder`` is as stored ("pid 4242 on cell-pc [9f2c...]"), ``shown_holder``
    without its token; ``run_kind`` is the attached run's kind, if any.
    """

    robot_id: int
    run_id: int | None
    run_kind: str | None
    holder: str
    taken_at: datetime
    lease_until: datetime

    @property
    def shown_holder(self) -> str:
        """Return the holder as people read it: its label, pid and host."""
        return _TOKEN.sub("", self.holder)


def lock_status(source: Session | Connection | Engine, robot_id: int) -> LockInfo | None:
    """Return the robot's lock row, or None when no one holds it and no crash left one.

    The row says who holds or last held the robot; whether that holder still
    lives is :func:`holder_alive`'s answer (a crashed holder's row names the
    run it interrupted until a successor takes the robot).
    """
    if isinstance(source, Engine):
        with unavailable_as_store_error(source), source.connect() as connection:
            return _read(connection, robot_id)
    return _read(source, robot_id)


def holder_alive(engine: Engine, robot_id: int, *, clock: Clock) -> bool:
    """Return whether a live holder has the robot (for crash recovery at start).

    PostgreSQL: whether any session holds the advisory lock (``clock`` is not
    needed). SQLite: whether the row is there, its lease not passed at
    ``clock()``, and its holder not a process of this host that is gone.
    """
    with unavailable_as_store_error(engine), engine.connect() as connection:
        if engine.dialect.name == "postgresql":
            return bool(connection.execute(_PG_HELD, _pg_keys(robot_id)).scalar())
        info = _read(connection, robot_id)
        return info is not None and _takeover_reason(info, clock()) is None


@contextmanager
def hold_robot(
    engine: Engine,
    robot_id: int,
    *,
    robot: str,
    clock: Clock,
    lease_s: float = 30.0,
    holder: str | None = None,
) -> Iterator[RobotHold]:
    """Hold robot ``robot_id`` (named ``robot``) for the block; refuse if another run holds it.

    ``holder`` labels the holder before its pid and host ("zerocal serve: pid
    4242 on cell-pc"). ``lease_s`` [s] is how long the hold outlives a holder
    that stops renewing it (SQLite; on PostgreSQL the row's lease is only
    informative). On exit the hold is released (row deleted if still ours,
    advisory lock unlocked); a block that ends normally after a loss that
    :meth:`RobotHold.check` never raised gets :class:`~service.store.errors.LockLost`
    then, so that no loss goes unnoticed. Raises
    :class:`~service.store.errors.RobotBusy`, :class:`~service.store.registry.UnknownRobot`,
    or :class:`~service.store.errors.StoreError` when the database is unusable.
    """
    if not lease_s > 0:
        raise ValueError(f"lease_s must be positive, got {lease_s!r}")
    kind = _PostgresLock if engine.dialect.name == "postgresql" else _SqliteLock
    backend = kind(engine, robot_id, robot, _holder_text(holder))
    now = clock()
    with unavailable_as_store_error(engine):
        backend.take(now, now + timedelta(seconds=lease_s))
    hold = RobotHold(backend=backend, robot=robot, clock=clock, lease_s=lease_s)
    try:
        hold._start()
        yield hold
    except BaseException:
        hold._release(quiet=True)  # the body's error is the one to see
        raise
    hold._release(quiet=False)


class RobotHold:
    """What a holder of a robot has: the row it names itself in, and a lease kept renewed.

    Use it from the thread that took it; its renewal thread is its own.
    """

    def __init__(
        self, *, backend: _SqliteLock | _PostgresLock, robot: str, clock: Clock, lease_s: float
    ) -> None:
        self.robot_id = backend.robot_id
        self.robot = robot
        self.holder = backend.holder
        self.run_id: int | None = None
        self._backend = backend
        self._clock = clock
        self._lease = timedelta(seconds=lease_s)
        self._lost = threading.Event()
        self._lost_guard = threading.Lock()
        self._lost_detail = ""
        self._lost_seen = False  # whether check() or attach() has raised it to the holder
        self._stop = threading.Event()
        self._renewer = threading.Thread(
            target=self._renew_loop, args=(lease_s / 3,), name=f"zerocal-lock-{robot}", daemon=True
        )

    def attach(self, run_id: int) -> None:
        """Name ``run_id`` (committed, of this robot) as the run holding the robot.

        Raises :class:`~service.store.errors.LockLost` if the hold is gone.
        """
        self.check()
        with unavailable_as_store_error(self._backend.engine):
            ours = self._backend.attach(run_id)
        if not ours:
            self._mark_lost(self._backend.lost_detail())
            self.check()
        self.run_id = run_id

    def check(self) -> None:
        """Raise :class:`~service.store.errors.LockLost` unless the hold is still ours.

        Asks the database each time (the row's holder on SQLite, the advisory
        lock on this hold's connection on PostgreSQL, where any failure of that
        connection counts as lost). A SQLite database that cannot be read is a
        :class:`~service.store.errors.StoreError`.
        """
        if not self._lost.is_set():
            with unavailable_as_store_error(self._backend.engine):
                ours = self._backend.owned()
            if not ours:
                self._mark_lost(self._backend.lost_detail())
        if self._lost.is_set():
            self._lost_seen = True
            raise LockLost(self.robot, self._lost_detail)

    def wait_lost(self, timeout_s: float) -> bool:
        """Return whether the renewal thread found the hold lost, waiting up to ``timeout_s``."""
        return self._lost.wait(timeout_s)

    def _start(self) -> None:
        with _LIVE_GUARD:
            _LIVE_TOKENS.add(self.holder)
        self._renewer.start()

    def _mark_lost(self, detail: str) -> None:
        with self._lost_guard:  # the owner and the renewal thread may both find it
            if self._lost.is_set():
                return
            self._lost_detail = detail
            self._lost.set()
        logger.warning("robot %r: lock lost: %s", self.robot, detail)

    def _renew_loop(self, period_s: float) -> None:
        while not self._stop.wait(period_s):
            try:
                if not self._backend.renew(self._clock() + self._lease):
                    self._mark_lost(self._backend.lost_detail())
                    return
            except Exception:  # a busy or unreachable database: logged, tried again next period
                logger.exception("robot %r: renewing the lock lease failed", self.robot)

    def _release(self, *, quiet: bool) -> None:
        self._stop.set()
        if self._renewer.ident is not None:
            self._renewer.join()
        with _LIVE_GUARD:
            _LIVE_TOKENS.discard(self.holder)
        try:
            with unavailable_as_store_error(self._backend.engine):
                self._backend.release()
        except Exception:
            if not quiet and not self._lost.is_set():
                raise
            logger.exception("robot %r: releasing the lock failed", self.robot)
        if not quiet and self._lost.is_set() and not self._lost_seen:
            raise LockLost(self.robot, self._lost_detail)


class _Lock:
    """What both backends' locks know: the robot, the holder, and how to name their own row."""

    def __init__(self, engine: Engine, robot_id: int, robot: str, holder: str) -> None:
        self.engine = engine
        self.robot_id = robot_id
        self.robot = robot
        self.holder = holder

    def _ours(self) -> Update:
        return update(RobotLock).where(
            RobotLock.robot_id == self.robot_id, RobotLock.holder == self.holder
        )

    def _delete_ours(self) -> Delete:
        return delete(RobotLock).where(
            RobotLock.robot_id == self.robot_id, RobotLock.holder == self.holder
        )


class _SqliteLock(_Lock):
    """The row is the lock: taken under SQLite's writer lock, kept by renewing its lease."""

    def take(self, now: datetime, lease_until: datetime) -> None:
        with self.engine.connect() as connection:
            connection.execution_options(**{SQLITE_BEGIN: "BEGIN IMMEDIATE"})
            with connection.begin():
                _require_robot(connection, self.robot_id, self.robot)
                info = _read(connection, self.robot_id)
                row = {"holder": self.holder, "taken_at": now, "lease_until": lease_until}
                if info is None:
                    connection.execute(insert(RobotLock).values(robot_id=self.robot_id, **row))
                    return
                reason = _takeover_reason(info, now)
                if reason is None:
                    raise _busy(self.robot, info)
                logger.warning(
                    "robot %r: taking over from %s (run %s): %s",
                    *(self.robot, info.shown_holder, info.run_id, reason),
                )
                mine = update(RobotLock).where(RobotLock.robot_id == self.robot_id)
                connection.execute(mine.values(run_id=None, **row))

    def renew(self, lease_until: datetime) -> bool:
        with self.engine.begin() as connection:
            return connection.execute(self._ours().values(lease_until=lease_until)).rowcount == 1

    def owned(self) -> bool:
        with self.engine.connect() as connection:
            info = _read(connection, self.robot_id)
        return info is not None and info.holder == self.holder

    def attach(self, run_id: int) -> bool:
        with self.engine.begin() as connection:
            _require_run(connection, run_id, self.robot_id, self.robot)
            return connection.execute(self._ours().values(run_id=run_id)).rowcount == 1

    def lost_detail(self) -> str:
        return "another holder took the robot over (our lease had passed)"

    def release(self) -> None:
        with self.engine.begin() as connection:
            connection.execute(self._delete_ours())


# Whether a session of this database holds the robot's advisory lock (two-key form: objsubid 2).
_PG_HELD_WHERE = """
    locktype = 'advisory' AND granted AND objsubid = 2
    AND classid = CAST(:namespace AS oid) AND objid = CAST(:robot_id AS oid)
    AND database = (SELECT oid FROM pg_database WHERE datname = current_database())
"""
_PG_HELD = text(f"SELECT EXISTS (SELECT 1 FROM pg_locks WHERE {_PG_HELD_WHERE})")
_PG_MINE = text(
    f"SELECT EXISTS (SELECT 1 FROM pg_locks WHERE {_PG_HELD_WHERE} AND pid = pg_backend_pid())"
    " AND pg_backend_pid() = :backend_pid"
)
_PG_TRY = text("SELECT pg_try_advisory_lock(CAST(:namespace AS int), CAST(:robot_id AS int))")
_PG_UNLOCK = text("SELECT pg_advisory_unlock(CAST(:namespace AS int), CAST(:robot_id AS int))")


def _pg_keys(robot_id: int) -> dict[str, int]:
    return {"namespace": LOCK_NAMESPACE, "robot_id": robot_id}


class _PostgresLock(_Lock):
    """A session advisory lock on a connection of its own; the row only names the holder.

    That connection is in autocommit mode: each statement is its own short
    transaction, so no row lock is kept that another taker could wait on. The
    renewal thread and the owner share it under a mutex.
    """

    def __init__(self, engine: Engine, robot_id: int, robot: str, holder: str) -> None:
        super().__init__(engine, robot_id, robot, holder)
        self._connection: Connection | None = None
        self._backend_pid = 0
        self._mutex = threading.Lock()
        self._failure = ""

    def take(self, now: datetime, lease_until: datetime) -> None:
        connection = self.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        locked = False
        try:
            _require_robot(connection, self.robot_id, self.robot)
            locked = bool(connection.execute(_PG_TRY, _pg_keys(self.robot_id)).scalar())
            if not locked:
                # The row may lag the lock by the new holder's upsert: absent, it
                # says "not named yet"; a row left by a killed holder would name
                # that one for those few milliseconds.
                raise _busy(self.robot, _read(connection, self.robot_id))
            self._backend_pid = connection.execute(text("SELECT pg_backend_pid()")).scalar_one()
            row = dict(run_id=None, holder=self.holder, taken_at=now, lease_until=lease_until)
            upsert = pg_insert(RobotLock).values(robot_id=self.robot_id, **row)
            connection.execute(upsert.on_conflict_do_update(index_elements=["robot_id"], set_=row))
        except BaseException:
            if locked:  # closed, not pooled: the advisory lock must not stay behind
                connection.invalidate()
            connection.close()
            raise
        self._connection = connection

    def renew(self, lease_until: datetime) -> bool:
        with self._mutex:
            if not self._still_ours():
                return False
            self._live().execute(self._ours().values(lease_until=lease_until))
            return True

    def owned(self) -> bool:
        with self._mutex:
            return self._still_ours()

    def attach(self, run_id: int) -> bool:
        with self._mutex:
            if not self._still_ours():
                return False
            connection = self._live()
            _require_run(connection, run_id, self.robot_id, self.robot)
            return connection.execute(self._ours().values(run_id=run_id)).rowcount == 1

    def lost_detail(self) -> str:
        return f"the connection holding the advisory lock was lost ({self._failure})"

    def release(self) -> None:
        with self._mutex:
            connection, self._connection = self._live(), None
            pooled = False
            try:
                if self._still_ours(connection):
                    connection.execute(self._delete_ours())
                    pooled = bool(connection.execute(_PG_UNLOCK, _pg_keys(self.robot_id)).scalar())
            finally:
                if not pooled:  # closed, not pooled: whatever it still holds ends with it
                    connection.invalidate()
                connection.close()

    def _live(self) -> Connection:
        if self._connection is None:
            raise RuntimeError(f"robot {self.robot!r}: the hold was already released")
        return self._connection

    def _still_ours(self, connection: Connection | None = None) -> bool:
        """Return whether our session still holds the lock (the caller has the mutex)."""
        keys = {**_pg_keys(self.robot_id), "backend_pid": self._backend_pid}
        connection = connection or self._live()
        if connection.invalidated:  # a failure seen before, by us or by the renewal thread
            return False
        try:
            # A dropped connection could come back as a new session: the pid would tell.
            return bool(connection.execute(_PG_MINE, keys).scalar())
        except DBAPIError as exc:
            self._failure = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
            return False


def _read(connection: Session | Connection, robot_id: int) -> LockInfo | None:
    columns = RobotLock.run_id, RobotLock.holder, RobotLock.taken_at, RobotLock.lease_until
    row = connection.execute(
        select(*columns, Run.kind.label("run_kind"))
        .outerjoin(Run, Run.id == RobotLock.run_id)
        .where(RobotLock.robot_id == robot_id)
    ).first()
    return None if row is None else LockInfo(robot_id=robot_id, **row._asdict())


def _busy(robot: str, info: LockInfo | None) -> RobotBusy:
    if info is None:  # PostgreSQL: locked, its row not written yet
        return RobotBusy(robot, None, None, None)
    return RobotBusy(robot, info.run_id, info.shown_holder, info.taken_at, run_kind=info.run_kind)


def _require_robot(connection: Connection, robot_id: int, robot: str) -> None:
    name = connection.execute(select(RobotRow.name).where(RobotRow.id == robot_id)).scalar()
    if name is None:
        raise UnknownRobot(robot)
    if name != robot:
        raise ValueError(f"robot id {robot_id} is {name!r}, not {robot!r}")


def _require_run(connection: Connection, run_id: int, robot_id: int, robot: str) -> None:
    owner = connection.execute(select(Run.robot_id).where(Run.id == run_id)).scalar()
    if owner != robot_id:
        problem = "no such (committed) run" if owner is None else "a run of another robot"
        raise ValueError(f"run {run_id} cannot hold robot {robot!r}: {problem}")


def _takeover_reason(info: LockInfo, now: datetime) -> str | None:
    """Return why the row's holder may be replaced at ``now``, or None while it holds (SQLite)."""
    if info.lease_until <= now:
        return f"its lease ended at {info.lease_until.isoformat()}"
    match = HOLDER.search(info.holder)
    if match is None or match[2] != host_name():
        return None  # another host: only its lease can tell
    pid = int(match[1])
    if pid == os.getpid():
        with _LIVE_GUARD:
            return None if info.holder in _LIVE_TOKENS else "an earlier process with our pid"
    return f"its process {pid} is gone" if pid_gone(pid) else None


def _holder_text(label: str | None) -> str:
    """Return the holder to store: ``[label: ]pid N on HOST [token]``; refuse an overlong one."""
    me = f"pid {os.getpid()} on {host_name()} [{secrets.token_hex(8)}]"
    holder = me if label is None else f"{label}: {me}"
    if len(holder) > HOLDER_LENGTH:
        raise ValueError(f"holder label longer than {HOLDER_LENGTH - len(me) - 2} characters")
    return holder
