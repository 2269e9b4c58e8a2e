"""A robot's audit log: the writes made through the interfaces, who made them and when."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from service.api.deps import Context, Reader, RobotName
from service.api.errors import READ_ERRORS
from service.api.schemas import AuditList
from service.store import registry, tokens

router = APIRouter()


@router.get(
    "/robots/{name}/audit",
    response_model=AuditList,
    summary="the writes made through the interfaces, newest first",
    responses=READ_ERRORS,
    tags=["read"],
)
def audit_log(
    ctx: Context,
    _caller: Reader,
    name: RobotName,
    limit: Annotated[int, Query(ge=1, le=1000, description="the newest this many")] = 100,
) -> Any:
    """Return the robot's audit entries: who (the token's name), role, action, when."""
    with ctx.reads.sessions() as session:
        registry.robot_row(session, name)  # an unknown robot is a 404, not an empty log
        entries = tokens.audit(session, robot=name, limit=limit)
    return {"robot": name, "entries": [e.to_json() for e in entries]}
