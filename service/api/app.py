"""The FastAPI application of ``zerocal serve``: :func:`create_app` over an open store.

Built by a factory, never at import time: the store, the service config and
the monitor are given (``zerocal serve`` passes the daemon's, so the API and
the scheduler share one cache of working-volume metrics) and nothing global
is touched. The routes are sync functions, run by FastAPI in its thread
pool, each in its own short session; "now" is the store's clock.

Served by uvicorn with one worker (several would each start a scheduler),
bound to 127.0.0.1 unless configured otherwise.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, FastAPI, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.api import routes_read, routes_write
from service.api.auth import ApiContext, Context, Reader
from service.api.errors import BodyLimit, install_handlers
from service.api.metrics import metrics_registry
from service.commands.robot import Store
from service.config import ServiceConfig
from service.monitoring import Monitor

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
) -> FastAPI:
    """Return the HTTP API over ``store`` (its clock is "now"), ``config`` and ``monitor``.

    ``max_body_bytes``: the largest request body accepted (413 above it).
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
    app.include_router(routes_read.health_router, prefix=PREFIX, tags=["health"])
    app.include_router(routes_read.router, prefix=PREFIX, tags=["read"])
    app.include_router(routes_write.router, prefix=PREFIX, tags=["write"])
    app.include_router(_metrics_router(ctx), prefix=PREFIX, tags=["metrics"])
    return app


def _metrics_router(ctx: ApiContext) -> APIRouter:
    registry = metrics_registry(ctx)
    router = APIRouter(responses=routes_read.READ_ERRORS)

    @router.get(
        "/metrics",
        response_class=Response,
        responses={
            200: {
                "content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}},
                "description": "the Prometheus text format",
            }
        },
        summary="accuracy, runs and alerts of every robot (Prometheus text format)",
    )
    def metrics(_ctx: Context, _caller: Reader) -> Any:
        """Return the store's metrics in the Prometheus text exposition format."""
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    return router
