"""The version registry: robots, their numbered immutable kinematic models, and the pointer.

After the model-registry pattern: each robot's versions are numbered from 0
(the nominal model) and never change but for their state; "active" is a
pointer that moves (activate, rollback), and every move is an appended event
with who, when and why. The database keeps exactly one active version per
robot (a partial unique index), so a move first supersedes the old active
version and flushes, then activates the new one.

The caller owns the transaction: these functions flush but never commit, so
that a run, its contacts and its candidate can be written in one transaction
(``with Session(engine) as session, session.begin(): ...``). Every check that
can refuse a request runs before the first write.

States and moves (anything else is a :class:`RegistryError` naming the version):

- ``candidate`` -> ``active`` (activate), ``parked`` (park), ``rejected`` (reject);
- ``parked`` -> ``active`` (an operator's activate), ``rejected``;
- ``superseded`` -> ``active`` (activate an older version, or rollback);
- ``active`` -> ``superseded`` only by activating another version;
- ``rejected`` is final: it failed a gate or an operator refused it; to use
  its offsets, store them again as a new candidate, so the audit shows that.

Every function that takes ``robot`` takes its name, or the :class:`StoredRobot`
that the caller resolved once: a run resolves its robot at its start and hands
the record down, so that no step looks the robot up again.

What it hands out are plain frozen records and its errors, never ORM objects:
a record is a snapshot that outlives its session and cannot write back to the
database by accident. Offsets are in rad, covariances in rad^2, times aware UTC,
from the injected ``clock``, never from the wall clock here.

A version is a :class:`~calibration.models.kinematic_model.KinematicModel`
(``VersionRecord.model``): at level ``offsets`` the joint offsets and their
covariance, as every version was before revision 0012; at the larger levels
also the placement errors, the joint compliance, the covariance over all 54
parameters and the prior that held what the contacts could not see.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from calibration.errors import InputError
from calibration.models.kinematic_model import KinematicModel
from service.core.clock import Clock
from service.store.identity import (
    N_JOINTS,
    checked_setup_text,
    identity_hash,
    model_identity,
    setup_sha256,
    software_version,
)
from service.store.models import (
    NAME_LENGTH,
    Driver,
    EventKind,
    OffsetVersion,
    RobotRow,
    VersionEvent,
    VersionState,
)

__all__ = [
    "Clock",
    "DuplicateRobot",
    "EventRecord",
    "RegistryError",
    "RobotRecord",
    "StoredRobot",
    "UnknownRobot",
    "UnknownRun",
    "UnknownVersion",
    "VersionMoveRefused",
    "VersionRecord",
    "activate",
    "active_version",
    "add_candidate",
    "add_robot",
    "events",
    "identity_hash",
    "park",
    "reject",
    "robot",
    "robot_row",
    "robots",
    "rollback",
    "stored_robot",
    "versions",
]

ROBOT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")

# (from state, event kind) -> new state.
_MOVES: dict[tuple[VersionState, EventKind], VersionState] = {
    (VersionState.CANDIDATE, EventKind.ACTIVATE): VersionState.ACTIVE,
    (VersionState.PARKED, EventKind.ACTIVATE): VersionState.ACTIVE,
    (VersionState.SUPERSEDED, EventKind.ACTIVATE): VersionState.ACTIVE,
    (VersionState.SUPERSEDED, EventKind.ROLLBACK): VersionState.ACTIVE,
    (VersionState.CANDIDATE, EventKind.PARK): VersionState.PARKED,
    (VersionState.CANDIDATE, EventKind.REJECT): VersionState.REJECTED,
    (VersionState.PARKED, EventKind.REJECT): VersionState.REJECTED,
}


# -- its errors ------------------------------------------------------------------
class RegistryError(InputError):
    """A registry request that cannot be served as asked: names the robot and the problem.

    Bad input in the CLI's sense (exit 2): a duplicate name, an unknown robot or
    version, an empty reason, a state change that is not allowed.
    """


class UnknownRobot(RegistryError):
    """No robot of that name is in the store."""

    def __init__(self, name: str) -> None:
        self.name = name
        super().__init__(f"robot {name!r}", "no robot of this name in the store")


class DuplicateRobot(RegistryError):
    """A robot of that name is already in the store."""

    def __init__(self, name: str) -> None:
        self.name = name
        super().__init__(f"robot {name!r}", "a robot of this name is already in the store")


class UnknownVersion(RegistryError):
    """The robot has no version of that number."""

    def __init__(self, robot: str, version: int | None) -> None:
        self.robot, self.version = robot, version
        super().__init__(f"robot {robot!r}", f"no version {version}")


class UnknownRun(RegistryError):
    """The robot has no run of that id."""

    def __init__(self, robot: str, run_id: int) -> None:
        self.robot, self.run_id = robot, run_id
        super().__init__(f"robot {robot!r}", f"no run {run_id}")


class VersionMoveRefused(RegistryError):
    """The active pointer cannot move as asked: the version's state forbids it, or no earlier one.

    A conflict with the registry's state, not a malformed request (the HTTP
    API answers 409); the CLI's bad input like every RegistryError.
    """


# -- what the registry hands out ---------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class VersionRecord:
    """One version of a robot, as stored.

    Attributes
    ----------
    model : KinematicModel
        The calibrated kinematic model: its level, offsets, frame errors,
        compliance, covariance and prior.
    offsets : ndarray, shape (6,)
        Joint offsets [rad] (q_model = q_read + offsets); read-only; ``model.offsets``.
    covariance : ndarray, shape (6, 6), or None
        Their covariance [rad^2] (NaN where unknown), at every level (the
        offsets' block of the model's); None for version 0.
    std : ndarray, shape (6,), or None
        Square roots of the covariance diagonal [rad].
    hash : str
        :func:`service.store.registry.identity_hash` of (model, setup, kinematics).
    """

    robot: str
    version: int
    state: VersionState
    active: bool
    model: KinematicModel
    offsets: np.ndarray
    covariance: np.ndarray | None
    std: np.ndarray | None
    observability: dict[str, Any] | None
    verdict: dict[str, Any] | None
    residuals: dict[str, Any] | None
    run: int | None
    software_version: str
    setup_sha256: str
    hash: str
    created_at: datetime


@dataclass(frozen=True, kw_only=True, eq=False)
class RobotRecord:
    """A robot as stored, with its active version."""

    name: str
    driver: str
    address: str | None
    setup_toml: str
    setup_sha256: str
    thresholds: dict[str, Any]
    created_at: datetime
    active: VersionRecord


@dataclass(frozen=True, kw_only=True, eq=False)
class StoredRobot:
    """A robot's own row as stored, without its versions: resolved once, then handed down.

    A robot is never changed once added, so the record does not go stale while
    a run holds it.
    """

    id: int
    name: str
    driver: str
    address: str | None
    setup_toml: str
    setup_sha256: str
    thresholds: dict[str, Any]


@dataclass(frozen=True, kw_only=True)
class EventRecord:
    """Something that happened to a version of a robot: what, to which, who, why, when."""

    robot: str
    version: int
    kind: EventKind
    who: str
    reason: str
    at: datetime


# -- robots and their versions ---------------------------------------------------


def add_robot(
    session: Session,
    *,
    name: str,
    setup_path_or_text: Path | str,
    driver: str,
    address: str | None = None,
    thresholds: Mapping[str, Any] | None = None,
    prior_offsets: Sequence[float] | np.ndarray | None = None,
    who: str,
    clock: Clock,
) -> RobotRecord:
    """Store a robot and its version 0 (the nominal model, or ``prior_offsets``), active.

    ``setup_path_or_text``: a :class:`~pathlib.Path` to the setup TOML, or its
    text (a ``str``); it is checked like ``zerocal solve`` checks it and kept
    as given with its sha256. Version 0 gets a ``create`` and an ``activate``
    event. Raises :class:`DuplicateRobot`, :class:`RegistryError` (bad driver,
    offsets or name) or :class:`~calibration.errors.SetupError`.
    """
    name = _text(name, "robot name", f"robot {name!r}")
    who = _text(who, "who", f"robot {name!r}")
    if len(name) > NAME_LENGTH:
        raise RegistryError(f"robot {name[:40]!r}...", f"name longer than {NAME_LENGTH} characters")
    if not ROBOT_NAME.fullmatch(name):
        raise RegistryError(
            f"robot {name!r}",
            "a name is letters, digits, '.', '_' and '-', starting with a letter or digit "
            "(it appears in commands, file names and URLs)",
        )
    setup_text = checked_setup_text(setup_path_or_text)
    if driver not in {d.value for d in Driver}:
        raise RegistryError(f"robot {name!r}", f"unknown driver {driver!r} (use sim or ur)")
    offsets = _offsets(prior_offsets, f"robot {name!r}")
    if session.scalar(select(RobotRow.id).where(RobotRow.name == name)) is not None:
        raise DuplicateRobot(name)
    now = clock()
    robot = RobotRow(
        name=name,
        setup_toml=setup_text,
        setup_sha256=setup_sha256(setup_text),
        driver=driver,
        address=address,
        thresholds=dict(thresholds or {}),
        created_at=now,
    )
    session.add(robot)
    session.flush()
    nominal = OffsetVersion(
        robot_id=robot.id,
        version=0,
        state=VersionState.ACTIVE.value,
        offsets=[float(v) for v in offsets],
        covariance=None,
        observability=None,
        verdict=None,
        residuals=None,
        run_id=None,
        software_version=software_version(),
        setup_sha256=robot.setup_sha256,
        identity_sha256=identity_hash(model_identity(setup_text), robot.setup_sha256, offsets),
        created_at=now,
        level="offsets",
    )
    session.add(nominal)
    session.flush()
    origin = "prior offsets given" if prior_offsets is not None else "offsets zero"
    _event(session, nominal, EventKind.CREATE, who, f"nominal model ({origin})", now)
    _event(session, nominal, EventKind.ACTIVATE, who, "version 0 of a new robot", now)
    return _robot_record(session, robot)


def add_candidate(
    session: Session,
    robot: str | StoredRobot,
    *,
    model: KinematicModel | None = None,
    offsets: Sequence[float] | np.ndarray | None = None,
    covariance: np.ndarray | None = None,
    observability: Mapping[str, Any] | None,
    verdict: Mapping[str, Any] | None,
    residuals: Mapping[str, Any] | None,
    run_id: int | None,
    software_version: str,
    who: str,
    clock: Clock,
) -> VersionRecord:
    """Store the next version of ``robot`` as a ``candidate`` with a ``create`` event.

    The version is ``model`` (any level), or, as before there were levels,
    ``offsets`` (shape (6,) [rad]) with their ``covariance`` (shape (6, 6)
    [rad^2] or None): a level-``offsets`` model. Give one of the two. NaN in a
    covariance marks an unknown entry (kept as JSON null); ``verdict``:
    ``{"ok": bool, "reasons": [...]}``.
    """
    stored = _resolved(session, robot)
    who = _text(who, "who", f"robot {stored.name!r}")
    kinematics = _candidate_model(model, offsets, covariance, stored.name)
    last = session.scalar(
        select(OffsetVersion.version)
        .where(OffsetVersion.robot_id == stored.id)
        .order_by(OffsetVersion.version.desc())
        .limit(1)
    )
    now = clock()
    candidate = OffsetVersion(
        robot_id=stored.id,
        version=(last if last is not None else -1) + 1,
        state=VersionState.CANDIDATE.value,
        offsets=[float(v) for v in kinematics.offsets],
        covariance=_covariance_json(kinematics.offsets_covariance),
        observability=_json_dict(observability),
        verdict=_json_dict(verdict),
        residuals=_json_dict(residuals),
        run_id=run_id,
        software_version=software_version,
        setup_sha256=stored.setup_sha256,
        identity_sha256=identity_hash(
            model_identity(stored.setup_toml), stored.setup_sha256, kinematics
        ),
        created_at=now,
        **_model_columns(kinematics),
    )
    session.add(candidate)
    session.flush()
    _event(session, candidate, EventKind.CREATE, who, "candidate from a solve", now)
    return _version_record(stored.name, candidate)


def activate(
    session: Session,
    robot: str | StoredRobot,
    version: int,
    *,
    who: str,
    reason: str,
    clock: Clock,
    kind: EventKind = EventKind.ACTIVATE,
) -> VersionRecord:
    """Make ``version`` the active one; the old active becomes ``superseded``; one event.

    ``kind`` is ``activate`` (the default) or ``rollback``. Refused (RegistryError):
    an empty reason, an unknown version, the version already active, a rejected one.
    """
    if kind not in (EventKind.ACTIVATE, EventKind.ROLLBACK):
        raise ValueError(f"activate moves the pointer by activate or rollback, not {kind}")
    stored = _resolved(session, robot)
    who, reason = _who_and_reason(who, reason, stored.name)
    target = _version_row(session, stored, version)
    if target.state == VersionState.ACTIVE:
        raise VersionMoveRefused(
            f"robot {stored.name!r}", f"version {version} is already the active one"
        )
    _check_move(stored.name, target, kind)
    current = _active_row(session, stored)
    current.state = VersionState.SUPERSEDED.value
    session.flush()  # the index must never see two active versions of one robot
    target.state = VersionState.ACTIVE.value
    session.flush()
    _event(session, target, kind, who, reason, clock())
    return _version_record(stored.name, target)


def rollback(
    session: Session, robot: str | StoredRobot, *, who: str, reason: str, clock: Clock
) -> VersionRecord:
    """Make the previously active version active again (a ``rollback`` event).

    The activations (``activate`` and ``rollback`` events) are replayed as a
    stack: an activation pushes, a rollback pops, so repeated rollbacks walk
    back through the history. Refused when no earlier version was active.
    """
    stored = _resolved(session, robot)
    who, reason = _who_and_reason(who, reason, stored.name)
    stack: list[int] = []
    for event_kind, number in session.execute(
        select(VersionEvent.kind, OffsetVersion.version)
        .join(OffsetVersion, VersionEvent.version_id == OffsetVersion.id)
        .where(OffsetVersion.robot_id == stored.id)
        .where(VersionEvent.kind.in_([EventKind.ACTIVATE.value, EventKind.ROLLBACK.value]))
        .order_by(VersionEvent.id)
    ):
        if event_kind == EventKind.ROLLBACK:
            stack.pop()
        else:
            stack.append(number)
    if len(stack) < 2:
        raise VersionMoveRefused(
            f"robot {stored.name!r}",
            "no earlier active version to roll back to (only one was active)",
        )
    return activate(
        session, stored, stack[-2], who=who, reason=reason, clock=clock, kind=EventKind.ROLLBACK
    )


def park(
    session: Session, robot: str | StoredRobot, version: int, *, who: str, reason: str, clock: Clock
) -> VersionRecord:
    """Park a candidate for an operator (an implausible jump, say); a ``park`` event."""
    return _change(session, robot, version, EventKind.PARK, who, reason, clock)


def reject(
    session: Session, robot: str | StoredRobot, version: int, *, who: str, reason: str, clock: Clock
) -> VersionRecord:
    """Reject a candidate or parked version, for good; a ``reject`` event."""
    return _change(session, robot, version, EventKind.REJECT, who, reason, clock)


def robot(session: Session, name: str) -> RobotRecord:
    """Return the robot called ``name`` with its active version (UnknownRobot if none)."""
    return _robot_record(session, robot_row(session, name))


def robots(session: Session) -> list[RobotRecord]:
    """Return every robot, by name."""
    rows = session.scalars(select(RobotRow).order_by(RobotRow.name)).all()
    return [_robot_record(session, row) for row in rows]


def active_version(session: Session, robot: str | StoredRobot) -> VersionRecord:
    """Return the active version of ``robot``."""
    stored = _resolved(session, robot)
    return _version_record(stored.name, _active_row(session, stored))


def versions(session: Session, robot: str | StoredRobot) -> list[VersionRecord]:
    """Return every version of ``robot``, by version number."""
    stored = _resolved(session, robot)
    rows = session.scalars(
        select(OffsetVersion)
        .where(OffsetVersion.robot_id == stored.id)
        .order_by(OffsetVersion.version)
    )
    return [_version_record(stored.name, v) for v in rows]


def events(session: Session, robot: str | StoredRobot) -> list[EventRecord]:
    """Return the events of every version of ``robot``, oldest first (in writing order)."""
    stored = _resolved(session, robot)
    found = session.execute(
        select(VersionEvent, OffsetVersion.version)
        .join(OffsetVersion, VersionEvent.version_id == OffsetVersion.id)
        .where(OffsetVersion.robot_id == stored.id)
        .order_by(VersionEvent.id)
    )
    return [
        EventRecord(
            robot=stored.name,
            version=number,
            kind=EventKind(event.kind),
            who=event.who,
            reason=event.reason,
            at=event.at,
        )
        for event, number in found
    ]


def _change(
    session: Session,
    robot: str | StoredRobot,
    version: int,
    kind: EventKind,
    who: str,
    reason: str,
    clock: Clock,
) -> VersionRecord:
    stored = _resolved(session, robot)
    who, reason = _who_and_reason(who, reason, stored.name)
    target = _version_row(session, stored, version)
    target.state = _check_move(stored.name, target, kind).value
    session.flush()
    _event(session, target, kind, who, reason, clock())
    return _version_record(stored.name, target)


def _check_move(robot: str, target: OffsetVersion, kind: EventKind) -> VersionState:
    state = VersionState(target.state)
    new = _MOVES.get((state, kind))
    if new is None:
        raise VersionMoveRefused(
            f"robot {robot!r}",
            f"version {target.version} is {state.value}: {kind.value} is not allowed from there",
        )
    return new


def _event(
    session: Session,
    version: OffsetVersion,
    kind: EventKind,
    who: str,
    reason: str,
    at: datetime,
) -> None:
    session.add(VersionEvent(version_id=version.id, kind=kind.value, who=who, reason=reason, at=at))
    session.flush()


# Built once: the interfaces look a robot up on every request, and building
# the statement and its cache key each time cost more than running it.
_ROBOT_BY_NAME = select(RobotRow).where(RobotRow.name == bindparam("name"))


def robot_row(session: Session, name: str) -> RobotRow:
    """Return the row of the robot called ``name`` (UnknownRobot when there is none)."""
    row = session.scalar(_ROBOT_BY_NAME, {"name": name})
    if row is None:
        raise UnknownRobot(name)
    return row


def stored_robot(row: RobotRow) -> StoredRobot:
    """Return the record of the robot's row ``row`` (from :func:`robot_row`, or a locked read)."""
    return StoredRobot(
        id=row.id,
        name=row.name,
        driver=row.driver,
        address=row.address,
        setup_toml=row.setup_toml,
        setup_sha256=row.setup_sha256,
        thresholds=dict(row.thresholds),
    )


def _resolved(session: Session, robot: str | StoredRobot) -> StoredRobot:
    """Return ``robot`` if it is the record already, else the record of the robot of that name."""
    return robot if isinstance(robot, StoredRobot) else stored_robot(robot_row(session, robot))


def _version_row(session: Session, robot: StoredRobot | RobotRow, version: int) -> OffsetVersion:
    row = session.scalar(
        select(OffsetVersion).where(
            OffsetVersion.robot_id == robot.id, OffsetVersion.version == version
        )
    )
    if row is None:
        raise UnknownVersion(robot.name, version)
    return row


def _active_row(session: Session, robot: StoredRobot | RobotRow) -> OffsetVersion:
    row = session.scalar(
        select(OffsetVersion).where(
            OffsetVersion.robot_id == robot.id, OffsetVersion.state == VersionState.ACTIVE.value
        )
    )
    if row is None:  # add_robot writes version 0 active; only a hand-edited store lacks one
        raise RegistryError(f"robot {robot.name!r}", "no active version in the store")
    return row


def _robot_record(session: Session, robot: RobotRow) -> RobotRecord:
    return RobotRecord(
        name=robot.name,
        driver=robot.driver,
        address=robot.address,
        setup_toml=robot.setup_toml,
        setup_sha256=robot.setup_sha256,
        thresholds=dict(robot.thresholds),
        created_at=robot.created_at,
        active=_version_record(robot.name, _active_row(session, robot)),
    )


def _version_record(robot: str, row: OffsetVersion) -> VersionRecord:
    """Return the record of the stored version ``row`` of ``robot`` (arrays read-only)."""
    offsets = _frozen(np.array(row.offsets, dtype=float))
    covariance = std = None
    if row.covariance is not None:
        covariance = _frozen(_matrix(row.covariance))
        std = _frozen(np.sqrt(np.diag(covariance)))
    return VersionRecord(
        robot=robot,
        version=row.version,
        state=VersionState(row.state),
        active=row.state == VersionState.ACTIVE,
        model=_stored_model(robot, row, covariance),
        offsets=offsets,
        covariance=covariance,
        std=std,
        observability=row.observability,
        verdict=row.verdict,
        residuals=row.residuals,
        run=row.run_id,
        software_version=row.software_version,
        setup_sha256=row.setup_sha256,
        hash=row.identity_sha256,
        created_at=row.created_at,
    )


def _frozen(array: np.ndarray) -> np.ndarray:
    """Return ``array``, made read-only (a record's arrays are as frozen as the record)."""
    array.setflags(write=False)
    return array


def _text(value: str, what: str, source: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise RegistryError(source, f"{what} must not be empty")
    return value.strip()


def _who_and_reason(who: str, reason: str, robot: str) -> tuple[str, str]:
    return _text(who, "who", f"robot {robot!r}"), _text(reason, "a reason", f"robot {robot!r}")


def _offsets(values: Sequence[float] | np.ndarray | None, source: str) -> np.ndarray:
    if values is None:
        return np.zeros(N_JOINTS)
    array = np.asarray(values, dtype=float)
    if array.shape != (N_JOINTS,) or not np.all(np.isfinite(array)):
        raise RegistryError(source, f"offsets must be 6 finite numbers [rad], got {values!r}")
    return array


def _candidate_model(
    model: KinematicModel | None,
    offsets: Sequence[float] | np.ndarray | None,
    covariance: np.ndarray | None,
    robot: str,
) -> KinematicModel:
    """Return the model a candidate stores: ``model``, or the offsets-only model of the rest."""
    source = f"robot {robot!r}"
    if model is not None:
        if offsets is not None or covariance is not None:
            raise RegistryError(source, "give a model, or offsets and covariance, not both")
        if not isinstance(model, KinematicModel):
            raise RegistryError(source, f"model must be a KinematicModel, got {model!r}")
        return model
    if offsets is None:
        raise RegistryError(source, "a candidate needs a model (or offsets)")
    values = _offsets(offsets, source)
    if covariance is not None:
        shape = np.shape(covariance)
        if shape != (N_JOINTS, N_JOINTS):
            raise RegistryError(source, f"covariance must be 6x6, got {shape}")
    try:
        return KinematicModel.offsets_only(values, covariance)
    except ValueError as exc:
        raise RegistryError(source, str(exc)) from exc


def _model_columns(model: KinematicModel) -> dict[str, Any]:
    """Return the columns of revision 0012 for ``model``; beyond ``level``, none at level offsets.

    Left unset at level offsets, they stay SQL NULL, as in the versions of before 0012.
    """
    if model.level == "offsets":
        return {"level": model.level}
    return {
        "level": model.level,
        "frame_errors": model.frame_errors.tolist(),
        "compliance": model.compliance.tolist(),
        "model_covariance": _covariance_json(model.covariance),
        "prior_std": None if model.prior_std is None else model.prior_std.tolist(),
    }


def _stored_model(robot: str, row: OffsetVersion, covariance: np.ndarray | None) -> KinematicModel:
    """Return the kinematic model of ``row``, whose offsets' covariance is ``covariance``."""
    try:
        if row.level == "offsets":
            return KinematicModel.offsets_only(row.offsets, covariance)
        return KinematicModel(
            level=row.level,  # type: ignore[arg-type]  # the database CHECKs the names
            offsets=np.array(row.offsets, dtype=float),
            frame_errors=np.array(row.frame_errors, dtype=float),
            compliance=np.array(row.compliance, dtype=float),
            covariance=None if row.model_covariance is None else _matrix(row.model_covariance),
            prior_std=None if row.prior_std is None else np.array(row.prior_std, dtype=float),
        )
    except (TypeError, ValueError) as exc:  # a row written by hand, or a broken one
        raise RegistryError(
            f"robot {robot!r}", f"version {row.version} holds no valid model: {exc}"
        ) from exc


def _matrix(rows: list[list[float | None]]) -> np.ndarray:
    """Return a stored covariance as floats, its nulls (unknown entries) as NaN."""
    return np.array([[np.nan if v is None else v for v in r] for r in rows], dtype=float)


def _covariance_json(covariance: np.ndarray | None) -> list[list[float | None]] | None:
    if covariance is None:
        return None
    # JSON has no NaN (PostgreSQL refuses it): an unknown entry is null.
    return [[None if not np.isfinite(v) else float(v) for v in r] for r in covariance]


def _json_dict(value: Mapping[str, Any] | None) -> dict[str, Any] | None:
    return None if value is None else dict(value)
