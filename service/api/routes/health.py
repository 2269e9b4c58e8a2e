"""``GET /health``: the process answers and the database does; no token needed."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from service.api.deps import Context
from service.api.schemas import Health

router = APIRouter()


@router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "the database cannot be reached"}},
    summary="liveness and database reachability (no token)",
    tags=["health"],
)
def health(ctx: Context) -> Any:
    """Return ``ok`` when the process answers and the database does."""
    try:
        with ctx.reads.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except SQLAlchemyError as exc:
        first = str(getattr(exc, "orig", exc)).strip().splitlines()
        problem = first[0] if first else type(exc).__name__
        return JSONResponse({"status": "unavailable", "database": problem}, status_code=503)
    return {"status": "ok", "database": "ok"}
