"""The store's tables as typed SQLAlchemy models: robots, runs, contacts, estimates, versions.

One row type per idea (see the README's data model). Enumerated columns are
strings checked by the database (CHECK constraints), so a value written by
hand or by an older build cannot slip in. Times are :class:`UTCDateTime`.
Constraint names come from :data:`NAMING_CONVENTION`, so that Alembic's batch
mode on SQLite (which rebuilds tables) and PostgreSQL agree on them.

The database itself keeps the invariants that code alone could break under
concurrency: one robot per name, one version number per robot, and exactly one
``active`` offset version per robot (a partial unique index on both backends).
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column

from calibration.models.kinematic_model import LEVELS
from service.scheduling.plan import JOB_ID_LENGTH
from service.store.interface_models import (  # noqa: F401 (the store's models are found here)
    ApiToken,
    AuditEntry,
    ControllerEvent,
    ControllerEventKind,
    StoreWake,
    TokenRole,
)
from service.store.model_base import HASH_LENGTH, NAME_LENGTH, Base, _one_of


class Driver(StrEnum):
    """How a robot is reached: the MuJoCo emulator or a real UR controller."""

    SIM = "sim"
    UR = "ur"


class RunKind(StrEnum):
    """What a run does: a few check contacts, or a full calibration."""

    CHECK = "check"
    CALIBRATION = "calibration"


class Requester(StrEnum):
    """Who asked for a run."""

    SCHEDULER = "scheduler"
    OPERATOR = "operator"
    API = "api"


class RunState(StrEnum):
    """Where a run is: planned, running, or one of its ends."""

    PLANNED = "planned"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    REJECTED = "rejected"
    ABORTED = "aborted"
    FAILED = "failed"


class ContactRole(StrEnum):
    """What a contact was for: the fit, held out to validate it, or an accuracy check."""

    FIT = "fit"
    HELD_OUT = "held_out"
    CHECK = "check"


class VersionState(StrEnum):
    """The state of an offset version; exactly one per robot is ``active``."""

    CANDIDATE = "candidate"
    ACTIVE = "active"
    SUPERSEDED = "superseded"
    REJECTED = "rejected"
    PARKED = "parked"


class EventKind(StrEnum):
    """What happened to an offset version."""

    CREATE = "create"
    ACTIVATE = "activate"
    ROLLBACK = "rollback"
    PARK = "park"
    REJECT = "reject"


# SQLite makes a row id only of an INTEGER PRIMARY KEY; PostgreSQL needs 64 bits
# for the estimates (a year of one-minute rows for a fleet is millions).
_BIG_ID = BigInteger().with_variant(Integer(), "sqlite")


class RobotRow(Base):
    """A robot arm the service keeps calibrated: its setup as given, how to reach it."""

    __tablename__ = "robots"
    __table_args__ = (_one_of("driver", Driver),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    setup_toml: Mapped[str] = mapped_column(Text)  # the cell setup file's text, as given
    setup_sha256: Mapped[str] = mapped_column(String(HASH_LENGTH))
    driver: Mapped[str] = mapped_column(String(8))
    address: Mapped[str | None] = mapped_column(String(255))  # host of a real controller
    thresholds: Mapped[dict[str, Any]]  # gates and bounds; documented defaults when absent
    created_at: Mapped[datetime]
    # The fixed check poses, chosen once by design: {"plate": [...], "q": [[6 floats] ...]}.
    check_poses: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class Run(Base):
    """One check or calibration of a robot: who asked, why, how it went, where it stopped."""

    __tablename__ = "runs"
    __table_args__ = (
        _one_of("kind", RunKind),
        _one_of("requested_by", Requester),
        _one_of("state", RunState),
        CheckConstraint("cell_time_s IS NULL OR cell_time_s >= 0", name="cell_time_s"),
        Index("ix_runs_robot_id_created_at", "robot_id", "created_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    kind: Mapped[str] = mapped_column(String(16))
    requested_by: Mapped[str] = mapped_column(String(16))
    requester: Mapped[str] = mapped_column(String(NAME_LENGTH))
    reason: Mapped[str] = mapped_column(Text)
    state: Mapped[str] = mapped_column(String(16))
    state_reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime]  # when it was requested
    started_at: Mapped[datetime | None]
    ended_at: Mapped[datetime | None]
    cell_time_s: Mapped[float | None] = mapped_column(Float)  # robot time used [s]
    # the planned run (a request) this run served, if any (revision 0009)
    serves_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    phase: Mapped[str | None] = mapped_column(String(64))  # e.g. "probing": where a crash hit
    # What a re-solve needs beside the contacts: noise model, prior, options.
    solve_config: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class Contact(Base):
    """One touch of a plate in a run: joint readings [rad], wrench [N, N m], robot time."""

    __tablename__ = "contacts"
    __table_args__ = (
        _one_of("role", ContactRole),
        UniqueConstraint("run_id", "index_in_run"),
    )

    id: Mapped[int] = mapped_column(_BIG_ID, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    index_in_run: Mapped[int]
    plate: Mapped[str] = mapped_column(String(NAME_LENGTH))
    q1: Mapped[float] = mapped_column(Float)
    q2: Mapped[float] = mapped_column(Float)
    q3: Mapped[float] = mapped_column(Float)
    q4: Mapped[float] = mapped_column(Float)
    q5: Mapped[float] = mapped_column(Float)
    q6: Mapped[float] = mapped_column(Float)
    fx: Mapped[float | None] = mapped_column(Float)
    fy: Mapped[float | None] = mapped_column(Float)
    fz: Mapped[float | None] = mapped_column(Float)
    tx: Mapped[float | None] = mapped_column(Float)
    ty: Mapped[float | None] = mapped_column(Float)
    tz: Mapped[float | None] = mapped_column(Float)
    robot_time: Mapped[datetime | None]
    role: Mapped[str] = mapped_column(String(16))
    # Signed distance from the plate [m] with the version active when it was measured.
    residual_m: Mapped[float | None] = mapped_column(Float)


class AccuracyEstimate(Base):
    """The predicted TCP error of a robot at time ``t`` [m], and the filter state behind it."""

    __tablename__ = "accuracy_estimates"
    # Covering: the history's reads (a range, a downsampled year) come from the
    # index alone, without visiting the rows and their filter states (0004).
    __table_args__ = (
        Index(
            "ix_accuracy_estimates_robot_id_t_errors",
            "robot_id",
            "t",
            "tcp_error_m",
            "tcp_error_std_m",
        ),
        # The few rows that added checks to the learning window, newest first (0010).
        Index(
            "ix_accuracy_estimates_walk_terms",
            "robot_id",
            "t",
            sqlite_where=text("walk_terms IS NOT NULL"),
            postgresql_where=text("walk_terms IS NOT NULL"),
        ),
    )

    id: Mapped[int] = mapped_column(_BIG_ID, primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    t: Mapped[datetime]
    tcp_error_m: Mapped[float] = mapped_column(Float)
    tcp_error_std_m: Mapped[float] = mapped_column(Float)
    filter_state: Mapped[dict[str, Any]]
    state_version: Mapped[int]  # format of filter_state, checked on load
    # The checks this update added to the filter's learning window (format 2
    # states leave the window out: each check is kept once, here); NULL: none.
    walk_terms: Mapped[list[Any] | None] = mapped_column(JSON(none_as_null=True))


class OffsetVersion(Base):
    """An immutable calibrated kinematic model of a robot, numbered per robot from 0.

    Version 0 is the nominal model (no run). ``state`` is the only column that
    changes after the row is written; exactly one version per robot is active.
    The name is the table's since revision 0001, when a version held offsets only.

    At ``level`` ``offsets`` (every version written before revision 0012) the
    model is ``offsets`` with their 6x6 ``covariance``, and the four columns of
    0012 are NULL. At any other level they hold the rest of
    :class:`calibration.models.kinematic_model.KinematicModel`: ``frame_errors``
    (7x6, m and rad), ``compliance`` (6, rad/(N m)), ``model_covariance`` over
    its 54 parameters (null where unknown) and ``prior_std`` (54); ``covariance``
    is then the offsets' block of ``model_covariance``, so that every reader of
    the offsets' uncertainty reads one column at every level.
    """

    __tablename__ = "offset_versions"
    __table_args__ = (
        _one_of("state", VersionState),
        CheckConstraint(f"level IN ({', '.join(repr(v) for v in LEVELS)})", name="level"),
        CheckConstraint("version >= 0", name="version"),
        UniqueConstraint("robot_id", "version"),
        Index(
            "uq_offset_versions_one_active",
            "robot_id",
            unique=True,
            postgresql_where=text("state = 'active'"),
            sqlite_where=text("state = 'active'"),
        ),
    )
    # The registry always writes ``level``; its server default is for the rows of
    # before 0012. Fetching it back (RETURNING) would be a wasted column, and
    # would break writing through this model to a store not yet at 0012.
    __mapper_args__ = {"eager_defaults": False}  # noqa: RUF012 (SQLAlchemy reads it once)

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    version: Mapped[int]
    state: Mapped[str] = mapped_column(String(16))
    offsets: Mapped[list[float]] = mapped_column(JSON)  # 6 floats [rad]
    covariance: Mapped[list[list[float | None]] | None] = mapped_column(JSON)  # 6x6 [rad^2]
    observability: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    verdict: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # {"ok": bool, "reasons": []}
    residuals: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    software_version: Mapped[str] = mapped_column(String(64))
    setup_sha256: Mapped[str] = mapped_column(String(HASH_LENGTH))
    identity_sha256: Mapped[str] = mapped_column(String(HASH_LENGTH))  # (model, setup, kinematics)
    created_at: Mapped[datetime]
    # The kinematic model beyond the offsets (revision 0012); NULL at level offsets
    # (the registry leaves them unset there: a JSON column set to None holds JSON null).
    level: Mapped[str] = mapped_column(String(16), server_default=text("'offsets'"))
    frame_errors: Mapped[list[list[float]] | None] = mapped_column(JSON)
    compliance: Mapped[list[float] | None] = mapped_column(JSON)
    model_covariance: Mapped[list[list[float | None]] | None] = mapped_column(JSON)
    prior_std: Mapped[list[float] | None] = mapped_column(JSON)


class VersionEvent(Base):
    """Something that happened to an offset version: who, when, why. Only ever appended."""

    __tablename__ = "version_events"
    __table_args__ = (_one_of("kind", EventKind),)

    id: Mapped[int] = mapped_column(primary_key=True)
    version_id: Mapped[int] = mapped_column(
        ForeignKey("offset_versions.id", ondelete="RESTRICT"), index=True
    )
    kind: Mapped[str] = mapped_column(String(16))
    who: Mapped[str] = mapped_column(String(NAME_LENGTH))
    reason: Mapped[str] = mapped_column(Text)
    at: Mapped[datetime]


class RobotLock(Base):
    """Who holds a robot for a run: one row per robot, the run and its lease.

    On PostgreSQL the lock itself is a session advisory lock (it ends with the
    holder's connection) and this row only names the holder; on SQLite the row
    is the lock, and a holder whose ``lease_until`` has passed may be replaced.
    """

    __tablename__ = "robot_locks"

    robot_id: Mapped[int] = mapped_column(
        ForeignKey("robots.id", ondelete="RESTRICT"), primary_key=True
    )
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    holder: Mapped[str] = mapped_column(String(255))  # "pid 123 on host"
    taken_at: Mapped[datetime]
    lease_until: Mapped[datetime]


class EmulatedArm(Base):
    """The hidden state of a robot's emulated arm, kept between commands and processes.

    ``drift`` holds the :class:`sim.drift.DriftConfig` (true offsets at time 0,
    thermal terms, walk seed, knocks); ``emulated_time_s`` is the arm's clock
    when it was last saved, at ``saved_at`` (UTC); the clock runs on with the
    wall clock between commands. ``runs`` counts the sessions, to seed each
    one's sensor noise differently.
    """

    __tablename__ = "emulated_arms"

    robot_id: Mapped[int] = mapped_column(
        ForeignKey("robots.id", ondelete="RESTRICT"), primary_key=True
    )
    drift: Mapped[dict[str, Any]]
    emulated_time_s: Mapped[float] = mapped_column(Float)
    saved_at: Mapped[datetime]
    sessions: Mapped[int]


class BookingState(StrEnum):
    """Where a booked operation is: waiting for its window, started, or set aside."""

    BOOKED = "booked"
    STARTED = "started"
    DONE = "done"
    MOVED = "moved"  # the plan changed; a newer booking replaces it
    CANCELLED = "cancelled"


class AlertKind(StrEnum):
    """Why the scheduler raised an alert."""

    NO_WINDOW = "no_window"  # no idle window holds the operation before it is due
    KNOCK = "knock"  # the filter detected a knock (the parts since the last check are suspect)
    OVERRUN = "overrun"  # a run was stopped before the next job
    # a calibration's candidate was not activated: no automatic calibration
    # until an operator acts (a version activated clears it)
    CALIBRATION_REJECTED = "calibration_rejected"


class ProductionPlan(Base):
    """A production plan as the cell controller sent it; newer plans replace it from their start."""

    __tablename__ = "production_plans"

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"), index=True)
    horizon_start: Mapped[datetime]
    horizon_end: Mapped[datetime]
    document: Mapped[dict[str, Any]]  # the plan as given (normalised to UTC)
    received_at: Mapped[datetime]


class PlannedJob(Base):
    """A production job of a robot, with what traceability needs once it has run.

    ``version_id`` is the offset version active when the job started and
    ``error_bound_m`` the estimated TCP error's upper bound (mean + 2 std) then;
    both are None until the job's start is recorded.
    """

    __tablename__ = "planned_jobs"
    __table_args__ = (
        CheckConstraint("end_at > start_at", name="interval"),
        Index("ix_planned_jobs_robot_id_start_at", "robot_id", "start_at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    plan_id: Mapped[int] = mapped_column(ForeignKey("production_plans.id", ondelete="RESTRICT"))
    job: Mapped[str] = mapped_column(String(JOB_ID_LENGTH))  # the cell controller's job id
    start_at: Mapped[datetime]
    end_at: Mapped[datetime]
    version_id: Mapped[int | None] = mapped_column(
        ForeignKey("offset_versions.id", ondelete="RESTRICT")
    )
    error_bound_m: Mapped[float | None] = mapped_column(Float)
    recorded_at: Mapped[datetime | None]


class Booking(Base):
    """An operation the scheduler booked in an idle window: its estimate and its deadline."""

    __tablename__ = "bookings"
    __table_args__ = (
        _one_of("kind", RunKind),
        _one_of("state", BookingState),
        Index("ix_bookings_robot_id_state", "robot_id", "state"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    kind: Mapped[str] = mapped_column(String(16))
    state: Mapped[str] = mapped_column(String(16))
    window_start: Mapped[datetime]
    window_end: Mapped[datetime]
    start_at: Mapped[datetime]
    deadline: Mapped[datetime]
    duration_s: Mapped[float] = mapped_column(Float)
    before_job: Mapped[str | None] = mapped_column(String(NAME_LENGTH))
    reason: Mapped[str] = mapped_column(Text)
    request_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    created_at: Mapped[datetime]


class ScheduleAlert(Base):
    """An alert of the scheduler: when, which robot, why; ``cleared_at`` once resolved."""

    __tablename__ = "schedule_alerts"
    __table_args__ = (_one_of("kind", AlertKind),)

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"), index=True)
    kind: Mapped[str] = mapped_column(String(16))
    at: Mapped[datetime]
    reason: Mapped[str] = mapped_column(Text)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))
    cleared_at: Mapped[datetime | None]


class RobotOwner(Base):
    """Which ``zerocal serve`` process serves a robot, until when (a fleet on one database).

    The owner renews ``lease_until`` while it lives; another process takes the
    robot over once the lease has passed (:mod:`service.store.ownership`).
    """

    __tablename__ = "robot_owners"

    robot_id: Mapped[int] = mapped_column(
        ForeignKey("robots.id", ondelete="RESTRICT"), primary_key=True
    )
    owner: Mapped[str] = mapped_column(String(255))  # "serve pid 4242 on cell-pc [token]"
    taken_at: Mapped[datetime]
    lease_until: Mapped[datetime]
