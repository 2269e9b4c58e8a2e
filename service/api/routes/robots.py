"""A robot: the fleet's list, its status, its accuracy now and its estimate history; reports.

The GETs answer any token (role ``read`` and up) with the JSON forms of the
commands and the status read model (:mod:`service.runs.status`), validated on
the way out by :mod:`service.api.schemas` (the history pages are encoded
directly, :mod:`service.api.json_bytes`); "now" is the store's clock. A
controller reports an event (a collision, a protective stop...) or an
observed TCP error, applied to the robot's drift filter
(:mod:`service.runs.controller_inputs`) with the token's name as ``who`` and
an audit entry in the same transaction.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status

from service.api import history as pages
from service.api.auth import audit
from service.api.deps import Context, Controller, Reader, RobotName, known_robot
from service.api.errors import READ_ERRORS, WRITE_ERRORS
from service.api.json_bytes import json_reply
from service.api.schemas import (
    AccuracyReply,
    EventRequest,
    HistoryPage,
    ObservationRequest,
    ReportOut,
    RobotDetail,
    RobotList,
    UtcTime,
)
from service.commands import robot as commands
from service.commands import robot_versions as versions
from service.config.robot import RobotConfig
from service.runs.controller_inputs import report_event, report_observation
from service.runs.status import accuracy_now, robot_status
from service.store import registry

router = APIRouter()


@router.get(
    "/robots",
    response_model=RobotList,
    summary="every robot and its active version",
    responses=READ_ERRORS,
    tags=["read"],
)
def robots(ctx: Context, _caller: Reader) -> Any:
    """Return every robot in the store with its active version."""
    return {"robots": [versions.robot_json(r) for r in commands.robot_list(ctx.reads)]}


@router.get(
    "/robots/{name}",
    response_model=RobotDetail,
    summary="a robot: settings, active version, current estimate, state",
    responses=READ_ERRORS,
    tags=["read"],
)
def robot(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the robot's settings, active version, estimate now, state, alerts and booking."""
    policy = ctx.config.policy(name)
    with ctx.reads.sessions() as session:
        status = robot_status(
            session, ctx.monitor, name, policy, ctx.reads.clock(), cache=ctx.accuracy
        )
        record = registry.robot(session, name)
    config = RobotConfig.from_thresholds(record.thresholds, f"robot {name!r} config")
    return {
        **status.to_json(),
        "address": record.address,
        "setup_sha256": record.setup_sha256,
        "created_at": record.created_at,
        "policy": {
            "threshold_m": policy.threshold_m,
            "risk": policy.risk,
            "horizon_s": policy.horizon_s,
            "budget_share": policy.budget_share,
            "budget_cap_s": policy.budget_cap_s,
            "budget_risk": policy.budget_risk if policy.budget_share is not None else None,
        },
        "config": config.to_json(),
    }


@router.get(
    "/robots/{name}/accuracy",
    response_model=AccuracyReply,
    summary="the current estimate: TCP error with its std, probability over threshold, crossing",
    responses=READ_ERRORS,
    tags=["read"],
)
def accuracy(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the estimated TCP error now ([m] and [mm]); null before the first run."""
    with ctx.reads.sessions() as session:
        found = accuracy_now(
            session,
            ctx.monitor,
            name,
            ctx.config.policy(name),
            ctx.reads.clock(),
            cache=ctx.accuracy,
        )
    if found is None:
        return {"robot": name, "estimate": None}
    doc = found.to_json()
    for key in ("tcp_error", "tcp_error_std", "upper_bound", "threshold"):
        doc[f"{key}_mm"] = float(doc[f"{key}_m"]) * 1e3  # type: ignore[arg-type]
    return {"robot": name, "estimate": doc}


@router.get(
    "/robots/{name}/history",
    response_model=HistoryPage,
    summary="the estimates in [since, until), paginated; every= downsamples",
    responses=READ_ERRORS,
    tags=["read"],
)
def estimate_history(
    ctx: Context,
    _caller: Reader,
    name: RobotName,
    since: Annotated[UtcTime | None, Query(description="from (inclusive), with a zone")] = None,
    until: Annotated[UtcTime | None, Query(description="to (exclusive), with a zone")] = None,
    every: Annotated[
        str | None,
        Query(max_length=32, description="one bucket per interval: 30s, 15min, 1h, 1d"),
    ] = None,
    limit: Annotated[
        int, Query(ge=1, le=pages.MAX_LIMIT, description="rows (or buckets) per page")
    ] = pages.DEFAULT_LIMIT,
    cursor: Annotated[
        str | None, Query(max_length=512, description="next_cursor of the page before")
    ] = None,
) -> Any:
    """Return one page of the robot's estimates (or buckets) and the cursor to the next.

    Encoded here (:mod:`service.api.json_bytes`): a page is up to 10,000 rows,
    and FastAPI's validation of them against ``HistoryPage`` would cost more
    than reading them.
    """
    query = pages.query_of(since, until, every, limit)
    with ctx.reads.sessions() as session:
        robot_id = registry.robot_row(session, name).id
        found = pages.page(session, robot_id, query, cursor, ctx.buckets)
    return json_reply(
        {
            "robot": name,
            "since": since,
            "until": until,
            "every_s": None if query.every is None else query.every.total_seconds(),
            "estimates": [
                {"t": t, "tcp_error_m": error, "tcp_error_std_m": std}
                for t, error, std in found.estimates
            ],
            "buckets": [
                {
                    "start": b.start,
                    "end": b.end,
                    "n": b.n,
                    "tcp_error_mean_m": b.tcp_error_mean_m,
                    "tcp_error_max_m": b.tcp_error_max_m,
                    "tcp_error_std_m": b.tcp_error_std_m,
                    "last_t": b.last_t,
                }
                for b in found.buckets
            ],
            "next_cursor": found.next_cursor,
        }
    )


@router.post(
    "/robots/{name}/events",
    response_model=ReportOut,
    status_code=status.HTTP_201_CREATED,
    summary="report an event (controller): collision, protective stop, power cycle, joint replaced",
    responses=WRITE_ERRORS,
    tags=["write"],
)
def post_event(ctx: Context, caller: Controller, name: RobotName, body: EventRequest) -> Any:
    """Apply the event to the robot's drift filter; a check or calibration is requested."""
    known_robot(ctx, name)
    outcome = report_event(
        ctx.store,
        ctx.monitor,
        name,
        body.kind,
        at=body.at,
        who=caller.name,
        audit=audit(
            ctx.store,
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
    responses=WRITE_ERRORS,
    tags=["write"],
)
def post_observation(
    ctx: Context, caller: Controller, name: RobotName, body: ObservationRequest
) -> Any:
    """Apply the observed TCP error [m] to the robot's drift filter."""
    known_robot(ctx, name)
    outcome = report_observation(
        ctx.store,
        ctx.monitor,
        name,
        error_m=body.error_m,
        std_m=body.std_m,
        at=body.at,
        who=caller.name,
        audit=audit(
            ctx.store,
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
