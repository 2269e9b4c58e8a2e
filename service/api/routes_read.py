"""The GETs: health, robots and their status, accuracy, history, runs, versions, jobs, audit.

Each reads the store in one session and answers with the JSON forms the
commands give (validated on the way out by :mod:`service.api.schemas`;
the history pages are encoded directly, :mod:`service.api.json_bytes`).
"Now" is the store's clock. Any token may read (role ``read`` and up); only
``/health`` needs none.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Response
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from service.api import history as pages
from service.api import queries
from service.api.auth import Context, Reader
from service.api.json_bytes import json_reply
from service.api.schemas import (
    AccuracyReply,
    AuditList,
    Health,
    HistoryPage,
    JobList,
    Problem,
    RobotDetail,
    RobotList,
    RunDetail,
    RunList,
    UtcTime,
    ValidationProblem,
    Version,
    VersionWithEvents,
)
from service.commands import robot as commands
from service.commands import robot_versions as versions
from service.commands.schedule import robot_jobs
from service.config.robot import RobotConfig
from service.runs.status import accuracy_now, robot_status
from service.store import registry, tokens
from service.store.models import NAME_LENGTH
from service.store.registry import ROBOT_NAME

MAX_ID = 2**31 - 1  # the store's integer keys: a larger one names nothing
READ_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": Problem, "description": "no token, or an unknown or revoked one"},
    403: {"model": Problem, "description": "the token's role may not read"},
    404: {"model": Problem, "description": "no such robot, version or run"},
    422: {"model": ValidationProblem, "description": "a parameter is wrong (named)"},
    503: {"model": Problem, "description": "the database cannot be reached"},
}

RobotName = Annotated[
    str,
    Path(
        pattern=f"^{ROBOT_NAME.pattern}$",
        max_length=NAME_LENGTH,
        description="the robot's name in the store",
    ),
]
VersionNumber = Annotated[int, Path(ge=0, le=MAX_ID, description="the version number")]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="the run's id")]

health_router = APIRouter()
router = APIRouter(responses=READ_ERRORS)


@health_router.get(
    "/health",
    response_model=Health,
    responses={503: {"model": Health, "description": "the database cannot be reached"}},
    summary="liveness and database reachability (no token)",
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


@router.get("/robots", response_model=RobotList, summary="every robot and its active version")
def robots(ctx: Context, _caller: Reader) -> Any:
    """Return every robot in the store with its active version."""
    return {"robots": [versions.robot_json(r) for r in commands.robot_list(ctx.reads)]}


@router.get(
    "/robots/{name}",
    response_model=RobotDetail,
    summary="a robot: settings, active version, current estimate, state",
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


@router.get("/robots/{name}/runs", response_model=RunList, summary="the robot's runs, newest first")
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
    "/robots/{name}/runs/{run_id}", response_model=RunDetail, summary="a run with its contacts"
)
def run(ctx: Context, _caller: Reader, name: RobotName, run_id: RunId) -> Any:
    """Return the run and every contact it stored."""
    with ctx.reads.sessions() as session:
        record = commands.robot_run(session, name, run_id)
        contacts = queries.run_contacts(session, run_id)
    return {"run": record.to_json(), "contacts": contacts}


@router.get(
    "/robots/{name}/versions",
    response_model=list[VersionWithEvents],
    summary="every offset version, with its events",
)
def version_list(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the robot's versions, oldest first, each with its events."""
    return versions.versions_json(versions.robot_versions(ctx.reads, name))


@router.get(
    "/robots/{name}/versions/active",
    response_model=Version,
    summary="the active offsets [rad] and their identity hash, as a controller applies them",
)
def active_version(ctx: Context, _caller: Reader, name: RobotName) -> Any:
    """Return the active version: offsets [rad] (q_model = q_read + offsets) and hash."""
    with ctx.reads.sessions() as session:
        return versions.version_json(registry.active_version(session, name))


@router.get(
    "/robots/{name}/versions/{version}/urdf",
    response_class=Response,
    responses={
        200: {
            "content": {"application/xml": {"schema": {"type": "string"}}},
            "description": "the robot's URDF with the version's offsets applied",
        }
    },
    summary="the calibrated URDF of a version",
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


@router.get(
    "/robots/{name}/jobs",
    response_model=JobList,
    summary="the robot's production jobs and their traceability; suspect=true: those to inspect",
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


@router.get(
    "/robots/{name}/audit",
    response_model=AuditList,
    summary="the writes made through the interfaces, newest first",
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
