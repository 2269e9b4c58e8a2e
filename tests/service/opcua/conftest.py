"""Fixtures of the OPC UA tests: a real store, a real server on loopback, real clients.

An asyncua server takes 2-3 s to start here (its standard address space), so
each test module shares one server (module scope) over one store, and each
test works on robots of its own. The store is a SQLite file or a fresh
PostgreSQL database made for the module (the store's conftest's helpers); the
clock is frozen, so what the server shows can be compared with
:func:`service.runs.status.robot_status` at the same instant.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import pytest
from asyncua import Client, Node, ua

from service.config.settings import ServiceConfig
from service.opcua.server import OpcuaServer, OpcuaThread
from service.runs.context import Store, open_store
from service.runs.monitor import Monitor
from service.store.models import TokenRole
from service.store.tokens import add_token
from tests.service.store.conftest import (  # noqa: F401 (the templates: fixtures migrated_copy asks for)
    migrated_copy,
    postgres_template,
    sqlite_template,
)
from tests.support.clocks import FrozenClock

T0 = datetime(2026, 12, 15, 6, 0, tzinfo=UTC)
NAMESPACE = "urn:zerocal"
USERS = {"ana": TokenRole.OPERATOR, "carl": TokenRole.CONTROLLER, "rita": TokenRole.READ}


class Clock(FrozenClock):
    """The tests' clock, from :data:`T0`: moves only when told."""

    def __init__(self) -> None:
        super().__init__(T0)


@dataclass
class Cell:
    """A running server over a store, the users' secrets, the clock."""

    store: Store
    monitor: Monitor
    config: ServiceConfig
    thread: OpcuaThread
    clock: Clock
    secrets: dict[str, str] = field(default_factory=dict)

    @property
    def endpoint(self) -> str:
        return self.thread.server.endpoint

    def client(self, user: str | None = None) -> Any:
        """Return a connected client's context: ``user`` with its token, or anonymous."""
        return connected(self.endpoint, user, self.secrets.get(user or ""))


@asynccontextmanager
async def connected(
    endpoint: str, user: str | None = None, password: str | None = None
) -> AsyncIterator[Client]:
    client = Client(endpoint, timeout=10)
    if user is not None:
        client.set_user(user)
        client.set_password(password or "")
    async with client:
        yield client


async def robot_node(client: Client, name: str) -> tuple[int, Node]:
    """Return the namespace index of urn:zerocal and robot ``name``'s object."""
    idx = await client.get_namespace_index(NAMESPACE)
    return idx, await client.nodes.objects.get_child([f"{idx}:Machines", f"{idx}:{name}"])


async def call(client: Client, robot: str, method: str, *args: str) -> ua.CallMethodResult:
    """Call ``method`` of ``robot`` with String ``args``; return the raw result (Bad included)."""
    idx, node = await robot_node(client, robot)
    method_node = await node.get_child(f"{idx}:{method}")
    request = ua.CallMethodRequest(
        ObjectId=node.nodeid,
        MethodId=method_node.nodeid,
        InputArguments=[ua.Variant(a, ua.VariantType.String) for a in args],
    )
    (result,) = await client.uaclient.call([request])
    return result


def run(coroutine: Any) -> Any:
    """Run a client coroutine to its end (each test has its own loop; the server has its own)."""
    return asyncio.run(coroutine)


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def module_database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """Yield a database for the module: a SQLite file, or a fresh PostgreSQL database."""
    with migrated_copy(request, request.param, tmp_path_factory.mktemp("opcua")) as url:
        yield url


@contextmanager
def serving(url: str, *, refresh_s: float = 0.2, **options: Any) -> Iterator[Cell]:
    """Yield a server on a free loopback port over the store at ``url``, with the three users.

    ``options``: more of :class:`OpcuaServer`'s (anonymous, certificate, private_key,
    trusted_certificates, certificate_users).
    """
    clock = Clock()
    with open_store(url, environ={}, config={}, clock=clock) as store:
        secrets = {}
        with store.sessions.begin() as session:
            for name, role in USERS.items():
                secrets[name] = add_token(session, name, role, clock=clock)[1]
        config = ServiceConfig()
        monitor = Monitor(store.sessions)
        server = OpcuaServer(store, config, monitor=monitor, port=0, refresh_s=refresh_s, **options)
        thread = OpcuaThread(server).start()
        try:
            yield Cell(store, monitor, config, thread, clock, secrets)
        finally:
            thread.stop()
