"""The store's fixtures: one suite run against a SQLite file and the real PostgreSQL server.

Every PostgreSQL test gets a freshly created database, dropped afterwards, so
tests neither see each other's rows nor each other's schema revision. With
``CI=true`` a PostgreSQL that cannot be reached fails the test; elsewhere it
is skipped with the reason.

A test that asks for ``migrated`` gets its own copy of a database migrated
once per session (``CREATE DATABASE ... TEMPLATE`` on PostgreSQL, the SQLite
backup API for a file), not a migration of its own: the upgrade itself is
tested from an empty ``engine`` (test_store_schema.py, test_store_upgrades.py,
the ``db upgrade`` command).
"""

from __future__ import annotations

import os
import sqlite3
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path

import pytest
from sqlalchemy import create_engine
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import OperationalError

from service.store import migrate
from service.store.engine import make_engine

POSTGRES_ADMIN_URL = os.environ.get(
    "ZEROCAL_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


@cache
def _postgres_problem() -> str | None:
    """Return why the test PostgreSQL cannot be used, or None when it can (asked once)."""
    admin = create_engine(POSTGRES_ADMIN_URL, connect_args={"connect_timeout": 3})
    try:
        with admin.connect() as connection:
            connection.exec_driver_sql("SELECT 1")
    except OperationalError as exc:
        return f"PostgreSQL at {POSTGRES_ADMIN_URL} unavailable: {str(exc.orig).strip()}"
    finally:
        admin.dispose()
    return None


def require_postgres() -> None:
    """Skip (or with CI=true fail) the calling test when PostgreSQL is not there."""
    problem = _postgres_problem()
    if problem is None:
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{problem} (CI=true: PostgreSQL is required)")
    pytest.skip(problem)


def _admin() -> Engine:
    return create_engine(POSTGRES_ADMIN_URL, isolation_level="AUTOCOMMIT")


def _url_of(name: str) -> str:
    return make_url(POSTGRES_ADMIN_URL).set(database=name).render_as_string(hide_password=False)


def _new_database(admin: Engine, name: str, template: str | None = None) -> None:
    """Create database ``name``, empty or as a copy of ``template`` (no one may be on it)."""
    with admin.connect() as connection:
        like = f' TEMPLATE "{template}"' if template else ""
        connection.exec_driver_sql(f'CREATE DATABASE "{name}"{like}')


def _drop_database(admin: Engine, name: str) -> None:
    with admin.connect() as connection:
        connection.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def fresh_postgres_url() -> Iterator[str]:
    """Yield the URL of a new, empty PostgreSQL database; drop it afterwards."""
    require_postgres()
    name = f"zerocal_test_{uuid.uuid4().hex[:16]}"
    admin = _admin()
    try:
        _new_database(admin, name)
        yield _url_of(name)
    finally:
        _drop_database(admin, name)
        admin.dispose()


@pytest.fixture(scope="session")
def postgres_template() -> Iterator[str]:
    """Yield the name of a PostgreSQL database migrated to head, made once per session."""
    require_postgres()
    name = f"zerocal_template_{uuid.uuid4().hex[:16]}"
    admin = _admin()
    try:
        _new_database(admin, name)
        template = make_engine(_url_of(name))
        try:
            migrate.upgrade(template)
        finally:
            template.dispose()  # CREATE DATABASE ... TEMPLATE wants no one connected
        yield name
    finally:
        _drop_database(admin, name)
        admin.dispose()


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return a SQLite file migrated to head, made once per session (copy it, never open it)."""
    path = tmp_path_factory.mktemp("migrated") / "template.db"
    template = make_engine(f"sqlite:///{path}")
    try:
        migrate.upgrade(template)
    finally:
        template.dispose()
    return path


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path) -> str:
    """Return the URL of an empty database: a SQLite file in tmp_path, or a fresh PostgreSQL one."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'store.db'}"
    return str(request.getfixturevalue("fresh_postgres_url"))


@pytest.fixture
def engine(database_url: str) -> Iterator[Engine]:
    """Yield an engine on the empty database (disposed afterwards)."""
    store = make_engine(database_url)
    try:
        yield store
    finally:
        store.dispose()


@contextmanager
def migrated_copy(request: pytest.FixtureRequest, kind: str, folder: Path) -> Iterator[str]:
    """Yield the URL of a copy of the session's migrated database, dropped after (PostgreSQL).

    ``kind``: ``"sqlite"`` (a file in ``folder``) or ``"postgresql"`` (a new
    database; skipped, or failed under CI=true, without the server). For
    fixtures that serve one store to a whole module (the API, OPC UA).
    """
    if kind == "sqlite":
        path = folder / "store.db"
        template = request.getfixturevalue("sqlite_template")
        with sqlite3.connect(template) as source, sqlite3.connect(path) as target:
            source.backup(target)
        source.close()
        target.close()
        yield f"sqlite:///{path}"
        return
    require_postgres()
    template = request.getfixturevalue("postgres_template")
    name = f"zerocal_test_{uuid.uuid4().hex[:16]}"
    admin = _admin()
    try:
        _new_database(admin, name, template)
        yield _url_of(name)
    finally:
        _drop_database(admin, name)
        admin.dispose()


@pytest.fixture
def migrated(request: pytest.FixtureRequest, engine: Engine) -> Engine:
    """Return the engine after putting a copy of the session's migrated database in its place.

    The same database (name or file) as ``database_url``, now at head, as if
    ``migrate.upgrade(engine)`` had run on it.
    """
    engine.dispose()
    database = engine.url.database
    assert database, engine.url
    if engine.url.get_backend_name() == "sqlite":
        template = request.getfixturevalue("sqlite_template")
        with sqlite3.connect(template) as source, sqlite3.connect(database) as target:
            source.backup(target)
        source.close()
        target.close()
    else:
        template = request.getfixturevalue("postgres_template")
        admin = _admin()
        try:
            _drop_database(admin, database)  # the empty one fresh_postgres_url made
            _new_database(admin, database, template)
        finally:
            admin.dispose()
    return engine
