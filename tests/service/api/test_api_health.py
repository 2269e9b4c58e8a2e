"""``/health`` and a database that goes away: 503 naming the problem, never a 500.

The real PostgreSQL: the served store's database is dropped under the
running server (``DROP DATABASE ... WITH (FORCE)`` ends its connections), as
a database server that is restarted or lost would do.
"""

from __future__ import annotations

import uuid

import httpx

from service.api.app import create_app
from service.config.settings import ServiceConfig
from service.runs.context import open_store
from service.runs.monitor import Monitor
from tests.service.api.conftest import Clock, add_tokens, serving
from tests.service.store.conftest import (
    _admin,
    _drop_database,
    _new_database,
    _url_of,
    require_postgres,
)


def test_a_lost_database_is_a_503_naming_it(postgres_template: str):
    require_postgres()
    name = f"zerocal_api_lost_{uuid.uuid4().hex[:12]}"
    admin = _admin()
    try:
        _new_database(admin, name, postgres_template)
        clock = Clock()
        with open_store(_url_of(name), environ={}, config={}, clock=clock) as store:
            secret = add_tokens(store, clock)["read"]
            app = create_app(store, ServiceConfig(), monitor=Monitor(store.sessions))
            with serving(app) as base, httpx.Client(base_url=base) as client:
                assert client.get("/health").json() == {"status": "ok", "database": "ok"}
                _drop_database(admin, name)
                for _ in range(2):  # the pool's dead connection, then a new one refused
                    health = client.get("/health")
                    assert health.status_code == 503
                    assert health.json()["status"] == "unavailable"
                    assert health.json()["database"]
                reply = client.get("/robots", headers={"Authorization": f"Bearer {secret}"})
                assert reply.status_code == 503, reply.text
                assert "database is unavailable" in reply.json()["detail"]
                assert name in reply.json()["detail"]  # "database ... does not exist"
    finally:
        _drop_database(admin, name)
        admin.dispose()
