"""``GET /metrics``: the fleet's accuracy, runs and alerts in the Prometheus text format (read).

The route is built over the application's context, as the collector it
serves is (:func:`service.api.metrics.metrics_registry`: the store read at
each scrape).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.api.context import ApiContext
from service.api.deps import Context, Reader
from service.api.errors import READ_ERRORS
from service.api.metrics import metrics_registry


def metrics_router(ctx: ApiContext) -> APIRouter:
    """Return the router of ``/metrics`` over the registry of ``ctx``'s store."""
    registry = metrics_registry(ctx)
    router = APIRouter()

    @router.get(
        "/metrics",
        response_class=Response,
        responses={
            **READ_ERRORS,
            200: {
                "content": {CONTENT_TYPE_LATEST.split(";")[0]: {"schema": {"type": "string"}}},
                "description": "the Prometheus text format",
            },
        },
        summary="accuracy, runs and alerts of every robot (Prometheus text format)",
        tags=["metrics"],
    )
    def metrics(_ctx: Context, _caller: Reader) -> Any:
        """Return the store's metrics in the Prometheus text exposition format."""
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    return router
