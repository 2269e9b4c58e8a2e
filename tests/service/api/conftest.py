"""The API's fixtures: a real uvicorn on loopback over a real store, one per backend and test file.

``live`` (module scope, parametrised sqlite/postgresql) copies the session's
migrated database (as the store's ``migrated`` fixture does), opens the
store on a clock the test moves, adds tokens of every role (and a revoked
one), and serves :func:`service.api.app.create_app` with ``uvicorn.Server``
in a thread on a free port of 127.0.0.1. Tests of one file share it: each
adds its own robot (:meth:`Live.add_robot`) so that they do not see each
other's writes.
"""

from __future__ import annotations

import socket
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi import FastAPI

from service.api.app import create_app
from service.commands.robot import robot_add
from service.config.settings import ServiceConfig
from service.runs.context import Store, open_store
from service.runs.monitor import Monitor
from service.store import tokens
from service.store.models import TokenRole
from tests.service.store.conftest import (  # noqa: F401 (the templates: fixtures migrated_copy asks for)
    migrated_copy,
    postgres_template,
    sqlite_template,
)
from tests.support.cells import EXAMPLE
from tests.support.clocks import FrozenClock

T0 = datetime(2026, 12, 15, 6, 0, tzinfo=UTC)
ROLES = ("read", "controller", "operator")
MAX_BODY = 100_000  # the served API's body limit [bytes]


class Clock(FrozenClock):
    """The store's clock in a test, from :data:`T0`: moves only when told."""

    def __init__(self) -> None:
        super().__init__(T0)


@dataclass
class Live:
    """A served API: its base URL, the store under it, its clock, a token of each role."""

    base: str
    store: Store
    clock: Clock
    config: ServiceConfig
    monitor: Monitor
    secrets: dict[str, str]  # role (or "revoked") -> token
    tmp: Path
    app: FastAPI
    robots: list[str] = field(default_factory=list)
    clients: list[httpx.Client] = field(default_factory=list)
    woken: list[str] = field(default_factory=list)  # one entry a write that called on_write

    def client(self, role: str | None = None) -> httpx.Client:
        """Return an HTTP client on the API, with the token of ``role`` (None: no token).

        Closed with the server.
        """
        headers = {} if role is None else {"Authorization": f"Bearer {self.secrets[role]}"}
        client = httpx.Client(base_url=self.base, headers=headers, timeout=30.0)
        self.clients.append(client)
        return client

    def add_robot(self, prefix: str, *, contacts: int = 24) -> str:
        """Add a sim robot of the example cell; return its (unique) name."""
        name = f"{prefix}-{uuid.uuid4().hex[:8]}"
        config = self.tmp / f"{name}.toml"
        config.write_text(f"[calibration]\ncontacts = {contacts}\n", encoding="utf-8")
        robot_add(self.store, name, setup=EXAMPLE, driver="sim", who="test", config_path=config)
        self.robots.append(name)
        return name


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def database(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """Yield the URL of a copy of the session's migrated database (SQLite file or PostgreSQL)."""
    with migrated_copy(request, request.param, tmp_path_factory.mktemp("api")) as url:
        yield url


@contextmanager
def serving(app: FastAPI) -> Iterator[str]:
    """Serve ``app`` with uvicorn in a thread on a free loopback port; yield its /api/v1 URL."""
    port = _free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start on loopback")
        time.sleep(0.01)
    try:
        yield f"http://127.0.0.1:{port}/api/v1"
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)


def add_tokens(store: Store, clock: Clock) -> dict[str, str]:
    """Add a token of each role and a revoked one; return their secrets by role."""
    secrets = {}
    with store.sessions.begin() as session:
        for role in ROLES:
            _, secrets[role] = tokens.add_token(
                session, f"{role}-token", TokenRole(role), clock=clock
            )
        _, secrets["revoked"] = tokens.add_token(
            session, "revoked-token", TokenRole.OPERATOR, clock=clock
        )
        tokens.revoke(session, "revoked-token", clock=clock)
    return secrets


@pytest.fixture(scope="module")
def live(database: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """Yield the API served by uvicorn on loopback over the store at ``database``."""
    clock = Clock()
    config = ServiceConfig()
    with open_store(database, environ={}, config={}, clock=clock) as store:
        secrets = add_tokens(store, clock)
        monitor = Monitor(store.sessions)
        woken: list[str] = []
        app = create_app(
            store,
            config,
            monitor=monitor,
            max_body_bytes=MAX_BODY,
            on_write=lambda: woken.append("write"),
        )
        with serving(app) as base:
            served = Live(
                base=base,
                store=store,
                clock=clock,
                config=config,
                monitor=monitor,
                secrets=secrets,
                tmp=tmp_path_factory.mktemp("robots"),
                app=app,
                woken=woken,
            )
            try:
                yield served
            finally:
                for client in served.clients:
                    client.close()
