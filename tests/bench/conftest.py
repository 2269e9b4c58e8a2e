"""Fixtures of the bench tests: the store's databases (from tests/service/store).

Re-exported so that the API bench's seeding runs on both backends with the
store's own fixtures (``database_url`` over SQLite and the real PostgreSQL).
"""

from tests.service.store.conftest import database_url, fresh_postgres_url  # noqa: F401
