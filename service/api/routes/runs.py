"""A robot's runs: the newest, one with its contacts; a forced calibration (operator).

A forced calibration is a ``planned`` run that the daemon books at its next
tick; the 202 says where (:mod:`service.api.forced`). It is written by the
command the CLI calls, with the token's name as ``who`` and an audit entry in
the command's own transaction (so a refused request leaves neither).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status

from service.api import queries
from service.api.auth import audit
from service.api.deps import Context, Operator, Reader, RobotName, RunId, known_robot
from service.api.errors import READ_ERRORS, WRITE_ERRORS
from service.api.forced import expected_window
from service.api.schemas import CalibrationAccepted, ReasonRequest, RunDetail, RunList
from service.commands import robot as commands

router = APIRouter()


@router.get(
    "/robots/{name}/runs",
    response_model=RunList,
    summary="the robot's runs, newest first",
    responses=READ_ERRORS,
    tags=["read"],
)
def runs(
    ctx: Context,
    _caller: Reader,
    name: RobotName,
    limit: Annotated[int, Query(ge=1, le=1000, description="the newest this many")] = 100,
) -> Any:
    """Return the robot's newest runs."""
    found = commands.robot_runs(ctx.reads, name, limit=limit)
    return {"robot": name, "runs": [r.to_json() for r in found]}


@router.get(
    "/robots/{name}/runs/{run_id}",
    response_model=RunDetail,
    summary="a run with its contacts",
    responses=READ_ERRORS,
    tags=["read"],
)
def run(ctx: Context, _caller: Reader, name: RobotName, run_id: RunId) -> Any:
    """Return the run and every contact it stored."""
    with ctx.reads.sessions() as session:
        record = commands.robot_run(session, name, run_id)
        contacts = queries.run_contacts(session, run_id)
    return {"run": record.to_json(), "contacts": contacts}


@router.post(
    "/robots/{name}/calibrations",
    response_model=CalibrationAccepted,
    status_code=status.HTTP_202_ACCEPTED,
    summary="force a calibration (operator): booked in the next idle window that holds it",
    responses=WRITE_ERRORS,
    tags=["write"],
)
def post_calibration(ctx: Context, caller: Operator, name: RobotName, body: ReasonRequest) -> Any:
    """Request a calibration; 202 with the planned run and its window; 409 if one waits."""
    known_robot(ctx, name)
    run = commands.robot_force(
        ctx.store,
        name,
        reason=body.reason,
        who=caller.name,
        audit=audit(
            ctx.store,
            caller,
            "POST /robots/{name}/calibrations",
            name,
            lambda r: {"run": r.id, "reason": r.reason},
        ),
    )
    expected = expected_window(ctx.reads, name, run.id, ctx.config.policy(name))
    return {"run": run.to_json(), **expected.to_json()}
