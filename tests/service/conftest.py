"""Fixtures of tests/service: the store's databases (from tests/service/store) and runners.

Re-exported here so that the operation tests in this folder run on both
backends with the store's own fixtures (``database_url`` over SQLite and the
real PostgreSQL), and end the ``operation_runner.py`` processes they start.
"""

from tests.service.store.conftest import database_url, fresh_postgres_url  # noqa: F401
from tests.support.operation_runner import runners  # noqa: F401
