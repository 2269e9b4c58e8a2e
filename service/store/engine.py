"""Where the store lives and how to connect to it: the database URL and the engine.

The URL comes from, in order: the ``--database-url`` option, the environment
variable ``ZEROCAL_DATABASE_URL``, the ``url`` of the ``[store]`` table of the
service config, else a SQLite file ``zerocal.db`` in the working folder.
SQLite suits one cell; PostgreSQL (``postgresql+psycopg://``) a fleet of cells
sharing one database.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, event
from sqlalchemy.engine import URL, Connection, Engine, make_url
from sqlalchemy.exc import (
    ArgumentError,
    DatabaseError,
    InterfaceError,
    NoSuchModuleError,
    OperationalError,
)

from calibration.errors import InputError
from service.store.errors import StoreError

ENV_VAR = "ZEROCAL_DATABASE_URL"
DEFAULT_FILE = "zerocal.db"
# The backends and the one driver of each that zerocal installs (postgresql:// means psycopg 3).
DRIVERS = {"sqlite": "pysqlite", "postgresql": "psycopg"}
# The execution option that picks the statement opening a SQLite transaction:
# every transaction takes the write lock at once ("BEGIN IMMEDIATE", the default).
SQLITE_BEGIN = "zerocal_sqlite_begin"


def resolve_database_url(
    cli_url: str | None,
    environ: Mapping[str, str],
    config: Mapping[str, Any],
    *,
    cwd: Path | None = None,
) -> str:
    """Return the database URL to use: option, else environment, else config, else the file.

    ``config`` is the parsed service config (its ``[store]`` table, if any,
    may give ``url``); ``cwd`` is the working folder for the default file.
    """
    if cli_url:
        return cli_url
    if environ.get(ENV_VAR):
        return environ[ENV_VAR]
    store = config.get("store", {})
    if not isinstance(store, Mapping):
        raise InputError("service config", "[store] must be a table")
    url = store.get("url")
    if url is not None:
        if not isinstance(url, str) or not url:
            raise InputError("service config", "[store] url must be a non-empty string")
        return url
    return f"sqlite:///{(cwd or Path.cwd()) / DEFAULT_FILE}"


def shown(url: str | URL) -> str:
    """Return ``url`` as it may be shown: its password hidden."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return str(url)


def _parse(url: str) -> URL:
    try:
        parsed = make_url(url)
    except ArgumentError as exc:
        raise StoreError(url, f"not a database URL ({exc})") from exc
    # Read from the name, not from the dialect: loading an unknown one fails.
    backend, _, driver = parsed.drivername.partition("+")
    driver = driver or DRIVERS.get(backend, "")
    if DRIVERS.get(backend) != driver:
        raise StoreError(
            shown(parsed),
            f"unsupported database or driver ({parsed.drivername}); "
            "use sqlite:///FILE or postgresql+psycopg://USER@HOST/DATABASE",
        )
    return parsed


def make_engine(url: str) -> Engine:
    """Return an engine for ``url`` (no connection made yet); refuse a URL we cannot serve.

    On SQLite every connection enforces foreign keys, and transactions are the
    database's own (DDL included), which the ``sqlite3`` module's default does not give.
    """
    parsed = _parse(url)
    try:
        engine = create_engine(parsed)
    except (ArgumentError, NoSuchModuleError) as exc:
        raise StoreError(shown(parsed), f"cannot use this URL ({exc})") from exc
    if parsed.get_backend_name() == "sqlite":
        _sqlite_setup(engine)
    return engine


SQLITE_BUSY_TIMEOUT_MS = 30_000  # a writer waits this long for another's transaction


def _sqlite_setup(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def connect(dbapi_connection: Any, _record: Any) -> None:
        # The driver stays out of transactions; SQLAlchemy's begin below opens them.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        finally:
            cursor.close()

    # Every transaction takes the write lock at its start (BEGIN IMMEDIATE,
    # waiting up to the busy timeout for it). A deferred one that read first
    # and then writes while another connection (a lock's renewal thread) holds
    # the write lock would fail at once with "database is locked": SQLite does
    # not wait where waiting could deadlock. SQLite has one writer anyway. A
    # reader that must not wait for a writer (one paused inside its
    # transaction) asks for a deferred "BEGIN" by the SQLITE_BEGIN option.
    @event.listens_for(engine, "begin")
    def begin(connection: Connection) -> None:
        connection.exec_driver_sql(
            connection.get_execution_options().get(SQLITE_BEGIN, "BEGIN IMMEDIATE")
        )


@contextmanager
def unavailable_as_store_error(engine: Engine) -> Iterator[None]:
    """Turn a database that cannot be reached or opened into a :class:`StoreError`.

    Only the connection-level failures: an integrity or programming error is
    ours to see as it is.
    """
    try:
        yield
    except (OperationalError, InterfaceError) as exc:
        raise StoreError(shown(engine.url), f"unavailable: {_first_line(exc.orig)}") from exc
    except DatabaseError as exc:
        if type(exc) is not DatabaseError:  # IntegrityError, ProgrammingError...: not this
            raise
        raise StoreError(shown(engine.url), f"not usable: {_first_line(exc.orig)}") from exc


def _first_line(error: BaseException | None) -> str:
    text = str(error).strip() if error is not None else "unknown error"
    return text.splitlines()[0] if text else type(error).__name__
