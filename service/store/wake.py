"""Wake every ``zerocal serve`` on a PostgreSQL store when a robot's inputs change.

A write that changes what the scheduler decides (a plan, a forced request,
an event, an observation, an activation or rollback) calls :func:`announce`
in its own transaction; PostgreSQL delivers the ``NOTIFY`` on commit, to
every process listening (none for a write rolled back). :class:`Listener`
is the daemon's side: a thread on a connection of its own that calls
``on_notice(robot)`` for each. So a plan stored by the CLI, or by the API of
another process of the fleet, is decided at once by the process that
serves the robot, not at its next interval tick. SQLite has no such thing:
there :func:`announce` bumps the one row of ``store_wake`` (revision 0011)
in the write's transaction, and :class:`Poller`, the daemon's side, reads it
every :data:`POLL_S`: another process's write is decided within a second
or so, not at the interval tick.
"""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Self

import psycopg
from sqlalchemy import text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

__all__ = ["CHANNEL", "Listener", "Poller", "announce"]

CHANNEL = "zerocal_wake"
POLL_S = 1.0  # how often the listener looks at its stop flag [s]
RETRY_S = 5.0  # after a lost connection, the wait before the next try [s]
log = logging.getLogger("zerocal.wake")


def announce(session: Session, robot: str) -> None:
    """Notify the listeners, when ``session``'s transaction commits, that ``robot`` changed.

    On SQLite, the wake-up counter is bumped in the transaction instead (the
    pollers see it once it commits; a rolled-back write bumps nothing).
    """
    if session.get_bind().dialect.name == "postgresql":
        session.execute(
            text("SELECT pg_notify(:channel, :robot)"), {"channel": CHANNEL, "robot": robot}
        )
        return
    bumped = session.execute(_BUMP)
    if getattr(bumped, "rowcount", 1) == 0:  # a store made without its migrations' row
        session.execute(text("INSERT INTO store_wake (id, counter) VALUES (1, 1)"))


_BUMP = text("UPDATE store_wake SET counter = counter + 1 WHERE id = 1")
_COUNTER = text("SELECT counter FROM store_wake WHERE id = 1")


class _Watch(ABC):
    """A background thread that calls ``on_notice(robot)`` for the store's writes; start, stop."""

    def __init__(self, on_notice: Callable[[str], None]) -> None:
        self.on_notice = on_notice
        self.listening = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="zerocal-wake", daemon=True)

    def start(self) -> Self:
        """Start watching (in the background); return self."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop watching; join the thread."""
        self._stop.set()
        self._thread.join(POLL_S + RETRY_S + 5.0)

    @abstractmethod
    def _run(self) -> None:
        """Watch until :meth:`stop`, calling ``on_notice`` for each write seen."""


class Poller(_Watch):
    """A thread reading a SQLite store's wake-up counter every :data:`POLL_S`.

    ``on_notice("")`` when it has changed (the robot is not known: the daemon
    decides them all). The same interface as :class:`Listener`; a failed read
    is logged and tried again after :data:`RETRY_S`.
    """

    def __init__(self, engine: Engine, on_notice: Callable[[str], None]) -> None:
        super().__init__(on_notice)  # listening: set once the counter has been read
        self.engine = engine

    def _read(self) -> int | None:
        with self.engine.connect() as connection:
            value = connection.execute(_COUNTER).scalar()
        return None if value is None else int(value)

    def _run(self) -> None:
        seen: int | None = None
        while not self._stop.is_set():
            try:
                value = self._read()
            except SQLAlchemyError as exc:  # a locked or lost store: logged, tried again
                self.listening.clear()
                log.warning(
                    "write counter unreadable; retrying",
                    extra={
                        "event": "wake_lost",
                        "database": str(self.engine.url),
                        "error": str(exc),
                    },
                )
                self._stop.wait(RETRY_S)
                continue
            if not self.listening.is_set():
                self.listening.set()
                log.info("polling for writes", extra={"event": "listening_writes"})
            elif value != seen:
                self.on_notice("")
            seen = value
            self._stop.wait(POLL_S)


class Listener(_Watch):
    """A thread listening on :data:`CHANNEL` of a PostgreSQL store; ``on_notice(robot)`` each.

    It reconnects after a lost connection (every :data:`RETRY_S`, logged);
    :meth:`stop` ends it within :data:`POLL_S`.
    """

    def __init__(self, engine: Engine, on_notice: Callable[[str], None]) -> None:
        super().__init__(on_notice)  # listening: set while a LISTEN is in place
        url = engine.url.set(drivername="postgresql")
        self._conninfo = url.render_as_string(hide_password=False)
        self._shown = url.render_as_string(hide_password=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with psycopg.connect(self._conninfo, autocommit=True) as connection:
                    connection.execute(f"LISTEN {CHANNEL}")
                    self.listening.set()
                    log.info("listening for writes", extra={"event": "listening_writes"})
                    while not self._stop.is_set():
                        for notice in connection.notifies(timeout=POLL_S):
                            self.on_notice(notice.payload)
            except psycopg.Error as exc:
                log.warning(
                    "write notices lost; retrying",
                    extra={"event": "wake_lost", "database": self._shown, "error": str(exc)},
                )
                self._stop.wait(RETRY_S)
            finally:
                self.listening.clear()
