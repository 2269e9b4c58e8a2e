"""The application context: an open store with its clock and its operations.

:func:`open_store` is how every entry point (the commands, the daemon, the API,
the OPC UA server, the demo) opens the store: the database resolved from the
argument, the environment or the config, upgraded to head, interrupted runs
marked aborted, disposed after.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.core.clock import Clock, utc_now
from service.runs.monitor import Monitor
from service.runs.operations import Operations
from service.store import migrate
from service.store.engine import make_engine, resolve_database_url, unavailable_as_store_error


@dataclass(frozen=True)
class Store:
    """An open store: its engine, clock and operations."""

    engine: Engine
    clock: Clock
    operations: Operations

    @property
    def sessions(self) -> sessionmaker[Session]:
        """Sessions on the store (expire_on_commit off: records outlive them)."""
        return self.operations.sessions


@contextmanager
def open_store(
    database_url: str | None,
    *,
    environ: Mapping[str, str],
    config: Mapping[str, Any],
    cwd: Path | None = None,
    clock: Clock = utc_now,
    lease_s: float = 30.0,
) -> Iterator[Store]:
    """Yield the store, upgraded to head, with interrupted runs marked aborted; dispose after."""
    engine = make_engine(resolve_database_url(database_url, environ, config, cwd=cwd))
    try:
        migrate.upgrade(engine)
        operations = Operations(engine, clock=clock, lease_s=lease_s)
        operations.monitor = Monitor(operations.sessions)
        with unavailable_as_store_error(engine):
            operations.recover()
            yield Store(engine, clock, operations)
    finally:
        engine.dispose()
