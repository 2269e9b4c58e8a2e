"""The FastAPI application of ``zerocal serve``: :func:`create_app` over an open store.

Built by a factory, never at import time: the store, the service config and
the monitor are given (``zerocal serve`` passes the daemon's, so the API and
the scheduler share one cache of working-volume metrics) and nothing global
is touched. The routes are sync functions, run by FastAPI in its thread
pool, each in its own short session; "now" is the store's clock. The routes
are one module per resource (:mod:`service.api.routes`), each router included
under ``/api/v1``.

Served by uvicorn with one worker (several would each start a scheduler),
bound to 127.0.0.1 unless configured otherwise. For every write it
answers with a 2xx, ``on_write`` is called (``zerocal serve``: the daemon's
:meth:`~service.daemon.loop.Daemon.wake`, so a new plan or a forced calibration is
decided at once, not at the next interval tick).
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.context import ApiContext
from service.api.errors import BodyLimit, install_handlers
from service.api.routes import audit, health, robots, runs, schedule, versions
from service.api.routes.metrics import metrics_router
from service.config.settings import ServiceConfig
from service.runs.context import Store
from service.runs.monitor import Monitor

PREFIX = "/api/v1"
DESCRIPTION = """\
zerocal keeps robot arms accurate: a drift monitor per robot, calibrations
booked into the idle windows of the production plan, offset versions that
can be activated and rolled back.

Every endpoint but `/health` needs `Authorization: Bearer <token>` (a token
of `zerocal token add NAME --role ROLE`): role `read` for the GETs,
`controller` also for the plan, events and observations, `operator` also
for forced calibrations, activations and rollbacks. Every write is recorded
in the audit log with the token's name.

Units are SI (m, rad, s) unless a field's name says `_mm`; times are ISO
8601 with a zone (a naive time is refused).
"""


def create_app(
    store: Store,
    config: ServiceConfig,
    *,
    monitor: Monitor,
    max_body_bytes: int = 1_000_000,
    on_write: Callable[[], None] | None = None,
) -> FastAPI:
    """Return the HTTP API over ``store`` (its clock is "now"), ``config`` and ``monitor``.

    ``max_body_bytes``: the largest request body accepted (413 above it).
    ``on_write``: called for every write answered with a 2xx (in the event loop's thread).
    """
    if isinstance(max_body_bytes, bool) or not isinstance(max_body_bytes, int):
        raise TypeError(f"max_body_bytes must be an int, got {max_body_bytes!r}")
    if max_body_bytes < 1:
        raise ValueError(f"max_body_bytes must be at least 1, got {max_body_bytes}")
    app = FastAPI(
        title="zerocal",
        version="1",
        description=DESCRIPTION,
        openapi_url=f"{PREFIX}/openapi.json",
        docs_url=f"{PREFIX}/docs",
        redoc_url=None,
        swagger_ui_oauth2_redirect_url=None,
    )
    ctx = ApiContext.over(store, config, monitor)
    app.state.zerocal = ctx
    install_handlers(app)
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    if on_write is not None:
        app.add_middleware(AfterWrite, on_write=on_write)
    for resource in (health, robots, runs, versions, schedule, audit):
        app.include_router(resource.router, prefix=PREFIX)
    app.include_router(metrics_router(ctx), prefix=PREFIX)
    return app


READS = frozenset({"GET", "HEAD", "OPTIONS"})


class AfterWrite:
    """ASGI middleware: call ``on_write`` as a write's 2xx answer starts.

    The route has returned by then, its transaction committed; the caller
    gets its answer after the call (a wake-up is quick: it only asks).
    """

    def __init__(self, app: ASGIApp, on_write: Callable[[], None]) -> None:
        self.app, self.on_write = app, on_write

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Pass the request on; when a write's answer is a 2xx, call ``on_write`` first."""
        if scope["type"] != "http" or scope["method"] in READS:
            await self.app(scope, receive, send)
            return

        async def watched(message: Message) -> None:
            if message["type"] == "http.response.start" and 200 <= message["status"] < 300:
                self.on_write()
            await send(message)

        await self.app(scope, receive, watched)
