"""A robot's offset versions: all with their events, the active one, a URDF; activate, roll back.

Any token reads them; an operator moves the active pointer, through the
commands the CLI calls (:mod:`service.commands.robot_versions`), with the
token's name as ``who`` and an audit entry in the command's own transaction.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from service.api.auth import audit
from service.api.deps import Context, Operator, Reader, RobotName, VersionNumber, known_robot
from service.api.errors import READ_ERRORS, WRITE_ERRORS
from service.api.schemas import ReasonRequest, Version, VersionWithEvents
from service.commands import robot_versions as versions
from service.store import registry

router = APIRouter()


@router.get(
    "/robots/{name}/versions",
    response_model=list[VersionWithEvents],
    summary="every offset version, with its events",
    responses=READ_ERRORS,
    tags=["read"],
)
def version_list(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the robot's versions, oldest first, each with its events."""
    return versions.versions_json(versions.robot_versions(ctx.reads, name))


@router.get(
    "/robots/{name}/versions/active",
    response_model=Version,
    summary="the active offsets [rad] and their identity hash, as a controller applies them",
    responses=READ_ERRORS,
    tags=["read"],
)
def active_version(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the active version: offsets [rad] (q_model = q_read + offsets) and hash."""
    with ctx.reads.sessions() as session:
        return versions.version_json(registry.active_version(session, name))


@router.get(
    "/robots/{name}/versions/{version}/urdf",
    response_class=Response,
    responses={
        **READ_ERRORS,
        200: {
            "content": {"application/xml": {"schema": {"type": "string"}}},
            "description": "the robot's URDF with the version's offsets applied",
        },
    },
    summary="the calibrated URDF of a version",
    tags=["read"],
)
def version_urdf(
    ctx: Context, _caller: Reader, name: RobotName, version: VersionNumber
) -> Response:
    """Return the calibrated URDF of the version (application/xml)."""
    chosen, urdf = versions.robot_urdf(ctx.reads, name, version)
    disposition = f'inline; filename="{name}-v{chosen.version}.urdf"'
    return Response(
        urdf,
        media_type="application/xml",
        headers={"Content-Disposition": disposition, "X-Zerocal-Version-Hash": chosen.hash},
    )


@router.post(
    "/robots/{name}/versions/{version}/activate",
    response_model=Version,
    summary="make a version the active one (operator)",
    responses=WRITE_ERRORS,
    tags=["write"],
)
def activate(
    ctx: Context, caller: Operator, name: RobotName, version: VersionNumber, body: ReasonRequest
) -> Any:
    """Move the active pointer to ``version``; 409 when its state forbids it."""
    known_robot(ctx, name)
    record = versions.robot_activate(
        ctx.store,
        name,
        version,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx.store,
            caller,
            "POST /robots/{name}/versions/{version}/activate",
            name,
            lambda v: {"version": v.version, "hash": v.hash, "reason": body.reason},
        ),
    )
    return versions.version_json(record)


@router.post(
    "/robots/{name}/rollback",
    response_model=Version,
    summary="make the previously active version active again (operator)",
    responses=WRITE_ERRORS,
    tags=["write"],
)
def rollback(ctx: Context, caller: Operator, name: RobotName, body: ReasonRequest) -> Any:
    """Move the active pointer back; 409 when no earlier version was active."""
    known_robot(ctx, name)
    record = versions.robot_rollback(
        ctx.store,
        name,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx.store,
            caller,
            "POST /robots/{name}/rollback",
            name,
            lambda v: {"version": v.version, "hash": v.hash, "reason": body.reason},
        ),
    )
    return versions.version_json(record)
