"""What the offset-version registry hands out: plain frozen records, and its errors.

The registry (:mod:`service.store.registry`) never returns ORM objects: a
record is a snapshot that outlives its session and cannot write back to the
database by accident. Offsets are in rad, covariances in rad^2, times aware UTC.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np

from calibration.errors import InputError
from service.store.models import EventKind, OffsetVersion, VersionState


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
    """The robot has no offset version of that number."""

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


@dataclass(frozen=True, kw_only=True, eq=False)
class VersionRecord:
    """One offset version of a robot, as stored.

    Attributes
    ----------
    offsets : ndarray, shape (6,)
        Joint offsets [rad] (q_model = q_read + offsets); read-only.
    covariance : ndarray, shape (6, 6), or None
        Their covariance [rad^2] (NaN where unknown); None for version 0.
    std : ndarray, shape (6,), or None
        Square roots of the covariance diagonal [rad].
    hash : str
        :func:`service.store.registry.identity_hash` of (model, setup, offsets).
    """

    robot: str
    version: int
    state: VersionState
    active: bool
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


@dataclass(frozen=True, kw_only=True)
class EventRecord:
    """Something that happened to a version of a robot: what, to which, who, why, when."""

    robot: str
    version: int
    kind: EventKind
    who: str
    reason: str
    at: datetime


def version_record(robot: str, row: OffsetVersion) -> VersionRecord:
    """Return the record of the stored version ``row`` of ``robot`` (arrays read-only)."""
    offsets = frozen(np.array(row.offsets, dtype=float))
    covariance = std = None
    if row.covariance is not None:
        covariance = np.array(
            [[np.nan if v is None else v for v in r] for r in row.covariance], dtype=float
        )
        std = frozen(np.sqrt(np.diag(covariance)))
        covariance = frozen(covariance)
    return VersionRecord(
        robot=robot,
        version=row.version,
        state=VersionState(row.state),
        active=row.state == VersionState.ACTIVE,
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


def frozen(array: np.ndarray) -> np.ndarray:
    """Return ``array``, made read-only (a record's arrays are as frozen as the record)."""
    array.setflags(write=False)
    return array
