"""The robot commands on offset versions: list them, move the pointer, export one.

Typed functions over an open :class:`service.runs.context.Store`, as in
:mod:`service.commands.robot`. Moves are the operator's (``who``) with a reason;
the registry refuses what the states forbid, naming the version. ``audit``
(the interfaces' audit log) is called in the move's transaction with the
version made active, so the move and its record commit together or not at all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy.orm import Session

from calibration.errors import InputError
from calibration.io.atomic import write_all
from calibration.io.export import calibrated_urdf, offsets_json
from service.drivers.connect import load_stored_setup
from service.runs.context import Store
from service.store import registry
from service.store.registry import EventRecord, RobotRecord, UnknownVersion, VersionRecord
from service.store.wake import announce

Audit = Callable[[Session, VersionRecord], None]


def version_json(version: VersionRecord) -> dict[str, object]:
    """Return a version as the JSON object of ``robot versions --json``."""
    std = (
        None
        if version.std is None
        else [None if not np.isfinite(s) else float(s) for s in version.std]
    )
    return {
        "robot": version.robot,
        "version": version.version,
        "state": version.state.value,
        "active": version.active,
        "offsets": version.offsets.tolist(),
        "std": std,
        "hash": version.hash,
        "created_at": version.created_at.isoformat(),
        "run": version.run,
        "software_version": version.software_version,
        "setup_sha256": version.setup_sha256,
        "verdict": version.verdict,
    }


def robot_json(record: RobotRecord) -> dict[str, object]:
    """Return a robot and its active version as a JSON object."""
    return {
        "name": record.name,
        "driver": record.driver,
        "address": record.address,
        "setup_sha256": record.setup_sha256,
        "created_at": record.created_at.isoformat(),
        "active": version_json(record.active),
    }


def event_json(event: EventRecord) -> dict[str, object]:
    """Return an event of the audit trail as a JSON object."""
    return {
        "robot": event.robot,
        "version": event.version,
        "kind": event.kind.value,
        "who": event.who,
        "reason": event.reason,
        "at": event.at.isoformat(),
    }


@dataclass(frozen=True, kw_only=True)
class VersionsListing:
    """A robot's versions and the audit trail of their events."""

    versions: list[VersionRecord]
    events: list[EventRecord]


def versions_json(listing: VersionsListing) -> list[dict[str, object]]:
    """Return ``robot versions --json``: a list of versions, each with its own events."""
    out = []
    for version in listing.versions:
        doc = version_json(version)
        doc["events"] = [event_json(e) for e in listing.events if e.version == version.version]
        out.append(doc)
    return out


def robot_versions(store: Store, name: str) -> VersionsListing:
    """Return every version of the robot and every event, oldest first."""
    with store.sessions() as session:
        return VersionsListing(
            versions=registry.versions(session, name), events=registry.events(session, name)
        )


def robot_activate(
    store: Store, name: str, version: int, *, reason: str, who: str, audit: Audit | None = None
) -> VersionRecord:
    """Make ``version`` the active one (a parked candidate, or an older version)."""
    with store.sessions.begin() as session:
        record = registry.activate(
            session, name, version, who=who, reason=reason, clock=store.clock
        )
        announce(session, name)
        if audit is not None:
            audit(session, record)
        return record


def robot_rollback(
    store: Store, name: str, *, reason: str, who: str, audit: Audit | None = None
) -> VersionRecord:
    """Make the previously active version active again."""
    with store.sessions.begin() as session:
        record = registry.rollback(session, name, who=who, reason=reason, clock=store.clock)
        announce(session, name)
        if audit is not None:
            audit(session, record)
        return record


def robot_urdf(store: Store, name: str, version: int | None = None) -> tuple[VersionRecord, str]:
    """Return a version (default: the active one) and the calibrated URDF text of it."""
    with store.sessions() as session:
        setup = load_stored_setup(registry.robot_row(session, name))
        chosen = _version(session, name, version)
    return chosen, calibrated_urdf(setup.robot, chosen.offsets)


def _version(session: Session, name: str, version: int | None) -> VersionRecord:
    """Return robot ``name``'s ``version`` (None: the active one); UnknownVersion if none."""
    listed = registry.versions(session, name)
    found = [v for v in listed if (v.active if version is None else v.version == version)]
    if not found:
        raise UnknownVersion(name, version)
    return found[0]


@dataclass(frozen=True, kw_only=True)
class ExportOutcome:
    """What ``robot export`` wrote."""

    version: VersionRecord
    written: tuple[Path, ...]

    def to_json(self) -> dict[str, object]:
        """Return the version exported and the files written."""
        return {
            "robot": self.version.robot,
            "version": self.version.version,
            "hash": self.version.hash,
            "written": [str(p) for p in self.written],
        }


def robot_export(
    store: Store,
    name: str,
    *,
    version: int | None = None,
    urdf: Path | None = None,
    json_path: Path | None = None,
) -> ExportOutcome:
    """Write a version (default: the active one) as a calibrated URDF and/or an offsets JSON."""
    if urdf is None and json_path is None:
        raise InputError("robot export", "give --urdf FILE, --json FILE or both")
    if urdf is not None and json_path is not None and urdf.resolve() == json_path.resolve():
        raise InputError("--urdf/--json", f"both name {urdf}: the second would replace the first")
    with store.sessions() as session:
        setup = load_stored_setup(registry.robot_row(session, name))
        chosen = _version(session, name, version)
    std = chosen.std if chosen.std is not None else np.full(6, np.nan)
    identifiable = np.isfinite(std)
    files: dict[Path, str] = {}
    if urdf is not None:
        files[urdf] = calibrated_urdf(setup.robot, chosen.offsets)
    if json_path is not None:
        files[json_path] = offsets_json(setup.robot, chosen.offsets, std, identifiable)
    write_all(files, inputs=(setup.robot.urdf_path,))
    return ExportOutcome(version=chosen, written=tuple(files))
