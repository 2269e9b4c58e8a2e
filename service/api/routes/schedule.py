"""A robot's production: the plan a controller stores, the jobs run under it and their traceability.

The plan is stored by the command the CLI calls
(:func:`service.commands.schedule.robot_plan_document`), with an audit entry
in its own transaction; newer plans replace older ones from their start. Any
token reads the jobs; ``suspect=true`` gives those to inspect.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query

from service.api.auth import audit
from service.api.deps import Context, Controller, Reader, RobotName, known_robot
from service.api.errors import READ_ERRORS, WRITE_ERRORS
from service.api.schemas import JobList, PlanStoredOut
from service.commands.schedule import robot_jobs, robot_plan_document

PLAN_BODY = {
    "required": True,
    "content": {"application/json": {"schema": {"$ref": "#/components/schemas/PlanDocument"}}},
}
router = APIRouter()


@router.put(
    "/robots/{name}/plan",
    response_model=PlanStoredOut,
    summary="store the production plan (controller); newer plans replace older from their start",
    openapi_extra={"requestBody": PLAN_BODY},
    responses=WRITE_ERRORS,
    tags=["write"],
)
def put_plan(
    ctx: Context,
    caller: Controller,
    name: RobotName,
    document: Annotated[dict[str, Any], Body(description="the plan of ARCHITECTURE.md")],
) -> Any:
    """Store the plan; 422 naming the job for overlapping, out-of-horizon or naive-time jobs."""
    known_robot(ctx, name)
    stored = robot_plan_document(
        ctx.store,
        name,
        document,
        source="plan",
        audit=audit(
            ctx.store,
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


@router.get(
    "/robots/{name}/jobs",
    response_model=JobList,
    summary="the robot's production jobs and their traceability; suspect=true: those to inspect",
    responses=READ_ERRORS,
    tags=["read"],
)
def jobs(
    ctx: Context,
    _caller: Reader,
    name: RobotName,
    suspect: Annotated[bool, Query(description="only the jobs to inspect")] = False,
    threshold_mm: Annotated[
        float | None,
        Query(gt=0, le=100, description="suspect above this bound [mm] (default: the robot's)"),
    ] = None,
) -> Any:
    """Return the robot's jobs; with ``suspect`` those run over the threshold or after a knock."""
    threshold_m = None
    if suspect:
        threshold_m = (
            ctx.config.policy(name).threshold_m if threshold_mm is None else threshold_mm * 1e-3
        )
    found = robot_jobs(ctx.reads, name, suspect=suspect, threshold_m=threshold_m)
    return {
        "robot": name,
        "suspect": suspect,
        "threshold_m": threshold_m,
        "jobs": [j.to_json() for j in found],
    }
