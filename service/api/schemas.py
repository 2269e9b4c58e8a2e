"""The API's request and response bodies as pydantic models: the OpenAPI document's schemas.

One model per use (``...Request`` in, the rest out), after the full-stack FastAPI
template. The replies are the JSON forms the commands already give (``to_json`` of
the records, ``version_json`` and ``robot_json`` of
:mod:`service.commands.robot_versions`), validated against these models on the way
out, so the document and the bytes cannot drift apart; the history pages, too large
to validate on every read, are encoded directly (:mod:`service.api.json_bytes`) and
checked against :class:`HistoryPage` by the tests. Units are SI (m, rad, s) unless a
field's name says ``_mm``; times are ISO 8601 with their zone (UTC out; in, any
zone, a naive time refused).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from pydantic import AfterValidator, AwareDatetime, BaseModel, ConfigDict, Field

from service.runs.status import RobotActivity
from service.store.models import NAME_LENGTH, RunKind, RunState, TokenRole, VersionState


def _utc(moment: datetime) -> datetime:
    """Return an aware time in UTC; refuse one that UTC cannot hold (year 1 at +01:00)."""
    try:
        return moment.astimezone(UTC)
    except OverflowError:
        raise ValueError(f"{moment.isoformat()} is outside the years UTC can hold") from None


def _storable(text: str) -> str:
    """Refuse NUL, which PostgreSQL's text cannot hold (pydantic refuses lone surrogates)."""
    if "\x00" in text:
        raise ValueError("text must not contain NUL (U+0000)")
    return text


UtcTime = Annotated[AwareDatetime, AfterValidator(_utc)]
Reason = Annotated[
    str,
    Field(min_length=1, max_length=2000, description="why, in words (kept in the audit)"),
    AfterValidator(_storable),
]
Metres = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    """A request body: unknown fields are refused, not silently dropped."""

    model_config = ConfigDict(extra="forbid")


# -- requests -----------------------------------------------------------------
class EventRequest(Strict):
    """An event of the robot the cell controller saw."""

    kind: str = Field(
        description="collision, joint_replaced (the offsets may have moved: a calibration is "
        "requested), protective_stop, power_cycle (a check is requested)",
        max_length=64,
    )
    at: UtcTime | None = Field(default=None, description="when it happened (default: now)")


class ObservationRequest(Strict):
    """A TCP error the cell controller measured itself (vision, a fixture), with its std."""

    error_m: Metres = Field(ge=0, le=1.0, description="observed TCP error [m]")
    std_m: Metres = Field(gt=0, le=0.1, description="its standard deviation [m]")
    at: UtcTime | None = Field(default=None, description="when it was measured (default: now)")


class ReasonRequest(Strict):
    """An operator's request: why (required)."""

    reason: Reason


# -- errors -------------------------------------------------------------------
class Problem(BaseModel):
    """A refused request: what was wrong, in words."""

    detail: str


class Issue(BaseModel):
    """One field that failed validation."""

    loc: list[str | int]
    msg: str
    type: str


class ValidationProblem(Problem):
    """A request that failed validation: the summary and each field's problem."""

    errors: list[Issue] = Field(default_factory=list)


class Health(BaseModel):
    """Liveness and the database's reachability."""

    status: str
    database: str


# -- versions -----------------------------------------------------------------
class VersionEvent(BaseModel):
    """What happened to a version: activated, rolled back, parked, rejected; who and why."""

    robot: str
    version: int
    kind: str
    who: str
    reason: str
    at: datetime


class Version(BaseModel):
    """A version, a calibrated kinematic model; offsets [rad] apply as q_model = q_read + offsets.

    The placement errors apply as ``T = T_nominal exp(row)`` (the robot's URDF
    of the version has them in its joint origins).
    """

    robot: str
    version: int
    state: VersionState
    active: bool
    level: str = Field(description="the model level: offsets, lengths, geometric or elastic")
    offsets: list[float] = Field(description="joint offsets [rad], joints 1..6")
    std: list[float | None] | None = Field(description="their std [rad]; null: not identified")
    frame_errors: list[list[float]] = Field(
        description="7 rows [dx, dy, dz, rx, ry, rz] (m, rad): the base to joint 1, joint i to "
        "joint i+1, joint 6 to the flange; zero at level offsets"
    )
    compliance: list[float] = Field(
        description="joint compliance [rad/(N m)], joints 1..6; zero unless level elastic"
    )
    hash: str = Field(description="identity hash of (model, setup, kinematics), sha256 hex")
    created_at: datetime
    run: int | None
    software_version: str
    setup_sha256: str
    verdict: dict[str, Any] | None


class VersionWithEvents(Version):
    """A version and its events, oldest first."""

    events: list[VersionEvent]


# -- robots -------------------------------------------------------------------
class RobotSummary(BaseModel):
    """A robot in the store and its active version."""

    name: str
    driver: str
    address: str | None
    setup_sha256: str
    created_at: datetime
    active: Version


class RobotList(BaseModel):
    """Every robot in the store."""

    robots: list[RobotSummary]


class Accuracy(BaseModel):
    """The estimated TCP error now (SI): the filter's state propagated to now."""

    t: datetime
    estimated_at: datetime = Field(description="time of the last stored update")
    tcp_error_m: float
    tcp_error_std_m: float
    upper_bound_m: float = Field(description="mean + 2 std [m]")
    threshold_m: float
    risk: float
    probability_over_threshold: float
    predicted_crossing: datetime | None = Field(description="null: not within the horizon")
    seconds_to_crossing: float | None
    horizon_s: float
    version: int | None = Field(description="the version the error is relative to")
    monitored: list[bool] = Field(description="which offsets the filter tracks")
    offset_error_rad: list[float | None] = Field(
        description="each joint's estimated offset error now, true minus active [rad] "
        "(the correction the next calibration would make); null: not monitored"
    )
    offset_error_std_rad: list[float | None] = Field(
        description="its standard deviation [rad]; null: not monitored"
    )


class AccuracyMm(Accuracy):
    """The estimate with the lengths also in millimetres, as a controller's display shows them."""

    tcp_error_mm: float
    tcp_error_std_mm: float
    upper_bound_mm: float
    threshold_mm: float


class AccuracyReply(BaseModel):
    """A robot's current estimate; null before its first check or calibration."""

    robot: str
    estimate: AccuracyMm | None


class ActiveVersionBrief(BaseModel):
    """The active version as the status shows it."""

    version: int
    hash: str
    offsets_rad: list[float]


class Alert(BaseModel):
    """A standing alert of the scheduler."""

    kind: str
    at: datetime
    reason: str


class StatusBooking(BaseModel):
    """The operation the scheduler booked and waits to run."""

    kind: str
    start: datetime
    deadline: datetime
    reason: str


class Policy(BaseModel):
    """What the service holds the robot to (the service config)."""

    threshold_m: float
    risk: float
    horizon_s: float
    budget_share: float | None = Field(
        default=None, description="share of job time its own runs may take; null: no budget"
    )
    budget_cap_s: float | None = Field(
        default=None, description="the most budget saved [s]; null with a budget: 8 h's worth"
    )
    budget_risk: float | None = Field(
        default=None,
        description="with a budget: the risk a calibration is due at with an empty bucket "
        "(the risk with a full one); null: no budget",
    )


class RobotDetail(BaseModel):
    """A robot now: settings, active version, estimate, state, alerts, booking."""

    name: str
    driver: str
    address: str | None
    setup_sha256: str
    created_at: datetime
    state: RobotActivity
    active_version: ActiveVersionBrief
    accuracy: Accuracy | None
    alerts: list[Alert]
    booking: StatusBooking | None
    running_run: int | None
    policy: Policy
    config: dict[str, Any] = Field(description="the robot's stored settings, defaults filled in")


# -- runs ---------------------------------------------------------------------
class Run(BaseModel):
    """A check or calibration run (``contacts``: how many it stored)."""

    run: int
    robot: str
    kind: RunKind
    requested_by: str
    requester: str
    reason: str
    state: RunState
    state_reason: str | None
    phase: str | None
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    cell_time_s: float | None
    contacts: int


class RunList(BaseModel):
    """A robot's runs, newest first."""

    robot: str
    runs: list[Run]


class ContactOut(BaseModel):
    """One touch of a plate: joint readings [rad] as reported, wrench [N, N m]."""

    index: int
    plate: str
    role: str
    q_rad: list[float]
    wrench: list[float | None] | None = Field(description="fx fy fz [N] tx ty tz [N m]")
    robot_time: datetime | None
    residual_m: float | None = Field(description="signed distance from the plate [m]")


class RunDetail(BaseModel):
    """A run and its contacts in the order they were made."""

    run: Run
    contacts: list[ContactOut]


# -- history ------------------------------------------------------------------
class EstimateRow(BaseModel):
    """One stored estimate."""

    t: datetime
    tcp_error_m: float
    tcp_error_std_m: float


class BucketRow(BaseModel):
    """The estimates of one interval ``[start, end)`` (``every`` long, aligned to the epoch)."""

    start: datetime
    end: datetime
    n: int
    tcp_error_mean_m: float
    tcp_error_max_m: float
    tcp_error_std_m: float = Field(description="the std of the interval's last estimate [m]")
    last_t: datetime


class HistoryPage(BaseModel):
    """One page of a robot's estimates: every one, or one bucket per interval with ``every``."""

    robot: str
    since: datetime | None
    until: datetime | None
    every_s: float | None
    estimates: list[EstimateRow]
    buckets: list[BucketRow]
    next_cursor: str | None = Field(description="pass as ?cursor= for the next page; null: done")


# -- plans, jobs, bookings ----------------------------------------------------
class PlanHorizon(BaseModel):
    """The span the plan speaks for."""

    start: datetime
    end: datetime


class PlanJob(BaseModel):
    """A production job."""

    id: str
    start: datetime
    end: datetime


class PlanDocument(BaseModel):
    """The production plan of ARCHITECTURE.md (times ISO 8601 with a zone)."""

    model_config = ConfigDict(extra="forbid")

    robot: str = Field(max_length=NAME_LENGTH)
    horizon: PlanHorizon
    jobs: list[PlanJob]


class WindowOut(BaseModel):
    """An idle window between jobs (``after_job`` set: the arm warm from production)."""

    start: datetime
    end: datetime
    after_job: str | None = None
    before_job: str | None = None


class PlanBooking(BaseModel):
    """The live booking after the plan was stored."""

    kind: str
    start: datetime
    deadline: datetime
    duration_s: float


class PlanStoredOut(BaseModel):
    """What storing the plan did: its id, the plan (UTC), the idle windows it leaves."""

    plan_id: int
    plan: PlanDocument
    windows: list[WindowOut]
    booking: PlanBooking | None


class Job(BaseModel):
    """A stored job and its traceability (version and error bound once it started)."""

    robot: str
    job: str
    start: datetime
    end: datetime
    version: int | None
    error_bound_m: float | None
    suspect: str | None


class JobList(BaseModel):
    """A robot's jobs (or only the suspect ones), in time order."""

    robot: str
    suspect: bool
    threshold_m: float | None
    jobs: list[Job]


# -- controller reports, forced calibrations ----------------------------------
class EstimateAfter(BaseModel):
    """The estimate the report led to, and the filter's verdict."""

    robot: str
    t: datetime
    tcp_error_m: float
    tcp_error_std_m: float
    restarted: bool
    nis: float | None
    dof: int
    knock_suspected: bool
    request: str | None


class ReportOut(BaseModel):
    """What an event or an observation did: its id, the new estimate, the run it asked for."""

    event_id: int
    kind: str
    at: datetime
    estimate: EstimateAfter
    request: str | None
    request_run_id: int | None


class CalibrationAccepted(BaseModel):
    """A forced calibration: the planned run, and the window it is (or would be) booked in.

    ``booked`` says whether the scheduler has booked it already; otherwise the
    window is the one the scheduler's rule gives it now from the stored plan
    and the robot's measured durations (it books it at its next tick).
    """

    run: Run
    booked: bool
    window: WindowOut | None
    start: datetime | None
    deadline: datetime | None
    duration_s: float | None
    note: str


# -- audit --------------------------------------------------------------------
class AuditEntry(BaseModel):
    """One write through an interface: the token's name and role, what, when."""

    at: datetime
    who: str
    role: TokenRole
    action: str
    robot: str | None
    detail: dict[str, Any]


class AuditList(BaseModel):
    """The robot's audit entries, newest first."""

    robot: str
    entries: list[AuditEntry]
