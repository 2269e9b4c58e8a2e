"""The writes: a controller's plan, events, observations; an operator's force, activate, rollback.

Each calls the command the CLI calls, with the token's name as ``who`` and
an audit entry written in the command's own transaction (so a refused write
leaves neither the write nor its entry). The robot is looked up first, so an
unknown robot is a 404 whatever the body says.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, status

from service.api.auth import Context, Controller, Operator, audit
from service.api.forced import expected_window
from service.api.routes_read import READ_ERRORS, RobotName, VersionNumber
from service.api.schemas import (
    CalibrationAccepted,
    EventRequest,
    ObservationRequest,
    PlanStoredOut,
    Problem,
    ReasonRequest,
    ReportOut,
    ValidationProblem,
    Version,
)
from service.commands import robot as commands
from service.commands import robot_versions as versions
from service.commands.schedule import robot_plan_document
from service.runs.controller_inputs import report_event, report_observation
from service.store import registry

WRITE_ERRORS: dict[int | str, dict[str, Any]] = {
    **READ_ERRORS,
    400: {"model": ValidationProblem, "description": "the body is not JSON"},
    403: {"model": Problem, "description": "the token's role may not do this"},
    409: {"model": Problem, "description": "the store's state refuses it (named)"},
    413: {"model": Problem, "description": "the body is over the size limit"},
}
PLAN_BODY = {
    "required": True,
    "content": {"application/json": {"schema": {"$ref": "#/components/schemas/PlanDocument"}}},
}

router = APIRouter(responses=WRITE_ERRORS)


def _known(ctx: Context, name: str) -> None:
    with ctx.reads.sessions() as session:
        registry.robot_row(session, name)


@router.put(
    "/robots/{name}/plan",
    response_model=PlanStoredOut,
    summary="store the production plan (controller); newer plans replace older from their start",
    openapi_extra={"requestBody": PLAN_BODY},
)
def put_plan(
    ctx: Context,
    caller: Controller,
    name: RobotName,
    document: Annotated[dict[str, Any], Body(description="the plan of ARCHITECTURE.md")],
) -> Any:
    """Store the plan; 422 naming the job for overlapping, out-of-horizon or naive-time jobs."""
    _known(ctx, name)
    stored = robot_plan_document(
        ctx.store,
        name,
        document,
        source="plan",
        audit=audit(
            ctx,
            caller,
            "PUT /robots/{name}/plan",
            name,
            lambda s: {
                "plan_id": s.plan_id,
                "jobs": len(s.plan.jobs),
                "horizon": s.plan.to_json()["horizon"],
            },
        ),
    )
    return stored.to_json()


@router.post(
    "/robots/{name}/events",
    response_model=ReportOut,
    status_code=status.HTTP_201_CREATED,
    summary="report an event (controller): collision, protective stop, power cycle, joint replaced",
)
def post_event(ctx: Context, caller: Controller, name: RobotName, body: EventRequest) -> Any:
    """Apply the event to the robot's drift filter; a check or calibration is requested."""
    _known(ctx, name)
    outcome = report_event(
        ctx.store,
        ctx.monitor,
        name,
        body.kind,
        at=body.at,
        who=caller.name,
        audit=audit(
            ctx,
            caller,
            "POST /robots/{name}/events",
            name,
            lambda o: {"event_id": o.event_id, "kind": o.kind, "at": o.at.isoformat()},
        ),
    )
    return outcome.to_json()


@router.post(
    "/robots/{name}/observations",
    response_model=ReportOut,
    status_code=status.HTTP_201_CREATED,
    summary="report a TCP error the controller measured, with its std (controller)",
)
def post_observation(
    ctx: Context, caller: Controller, name: RobotName, body: ObservationRequest
) -> Any:
    """Apply the observed TCP error [m] to the robot's drift filter."""
    _known(ctx, name)
    outcome = report_observation(
        ctx.store,
        ctx.monitor,
        name,
        error_m=body.error_m,
        std_m=body.std_m,
        at=body.at,
        who=caller.name,
        audit=audit(
            ctx,
            caller,
            "POST /robots/{name}/observations",
            name,
            lambda o: {
                "event_id": o.event_id,
                "error_m": body.error_m,
                "std_m": body.std_m,
                "at": o.at.isoformat(),
            },
        ),
    )
    return outcome.to_json()


@router.post(
    "/robots/{name}/calibrations",
    response_model=CalibrationAccepted,
    status_code=status.HTTP_202_ACCEPTED,
    summary="force a calibration (operator): booked in the next idle window that holds it",
)
def post_calibration(ctx: Context, caller: Operator, name: RobotName, body: ReasonRequest) -> Any:
    """Request a calibration; 202 with the planned run and its window; 409 if one waits."""
    _known(ctx, name)
    run = commands.robot_force(
        ctx.store,
        name,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx,
            caller,
            "POST /robots/{name}/calibrations",
            name,
            lambda r: {"run": r.id, "reason": r.reason},
        ),
    )
    expected = expected_window(ctx.reads, name, run.id, ctx.config.policy(name))
    return {"run": run.to_json(), **expected.to_json()}


@router.post(
    "/robots/{name}/versions/{version}/activate",
    response_model=Version,
    summary="make a version the active one (operator)",
)
def activate(
    ctx: Context, caller: Operator, name: RobotName, version: VersionNumber, body: ReasonRequest
) -> Any:
    """Move the active pointer to ``version``; 409 when its state forbids it."""
    _known(ctx, name)
    record = versions.robot_activate(
        ctx.store,
        name,
        version,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx,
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
)
def rollback(ctx: Context, caller: Operator, name: RobotName, body: ReasonRequest) -> Any:
    """Move the active pointer back; 409 when no earlier version was active."""
    _known(ctx, name)
    record = versions.robot_rollback(
        ctx.store,
        name,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx,
            caller,
            "POST /robots/{name}/rollback",
            name,
            lambda v: {"version": v.version, "hash": v.hash, "reason": body.reason},
        ),
    )
    return versions.version_json(record)
