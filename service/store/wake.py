"""Wake every ``zerocal serve`` on a PostgreSQL store when a robot's inputs change.

A write that changes what the scheduler decides (a plan, a forced request,
an event, an observation, an activation or rollback) calls :func:`announce`
in its own transaction; PostgreSQL delivers the ``NOTIFY`` on commit, to
every process listening (none for a write rolled back). :class:`Listener`
is the daemon's side: a thread on a connection of its own that calls
``on_notice(robot)`` for each. So a plan stored by the CLI, or by the API of
another process of the fleet, is decided at once by the process that
serves the robot, not at its next interval tick. SQLite has no such thing:
there the interval tick sees other processes' writes.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import psycopg
from sqlalchemy import text
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

__all__ = ["CHANNEL", "Listener", "announce"]

CHANNEL = "zerocal_wake"
POLL_S = 1.0  # how often the listener looks at its stop flag [s]
RETRY_S = 5.0  # after a lost connection, the wait before the next try [s]
log = logging.getLogger("zerocal.wake")


def announce(session: Session, robot: str) -> None:
    """Notify the listeners, when ``session``'s transaction commits, that ``robot`` changed.

    Nothing on SQLite.
    """
    if session.get_bind().dialect.name == "postgresql":
        session.execute(
            text("SELECT pg_notify(:channel, :robot)"), {"channel": CHANNEL, "robot": robot}
        )


class Listener:
    """A thread listening on :data:`CHANNEL` of a PostgreSQL store; ``on_notice(robot)`` each.

    It reconnects after a lost connection (every :data:`RETRY_S`, logged);
    :meth:`stop` ends it within :data:`POLL_S`.
    """

    def __init__(self, engine: Engine, on_notice: Callable[[str], None]) -> None:
        url = engine.url.set(drivername="postgresql")
        self._conninfo = url.render_as_string(hide_password=False)
        self._shown = url.render_as_string(hide_password=True)
        self.on_notice = on_notice
        self.listening = threading.Event()  # set while a LISTEN is in place
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="zerocal-wake", daemon=True)

    def start(self) -> Listener:
        """Start listening (in the background); return self."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop listening; join the thread."""
        self._stop.set()
        self._thread.join(POLL_S + RETRY_S + 5.0)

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
