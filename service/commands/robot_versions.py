"""The robot commands on versions: list them, move the pointer, export one.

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
from calibration.io.export import URCalibration, calibrated_urdf, offsets_json, ur_calibration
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
        "level": version.model.level,
        "offsets": version.offsets.tolist(),
        "std": std,
        "frame_errors": version.model.frame_errors.tolist(),
        "compliance": version.model.compliance.tolist(),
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
    return chosen, calibrated_urdf(setup.robot, chosen.model)


def _version(session: Session, name: str, version: int | None) -> VersionRecord:
    """Return robot ``name``'s ``version`` (None: the active one); UnknownVersion if none."""
    listed = registry.versions(session, name)
    found = [v for v in listed if (v.active if version is None else v.version == version)]
    if not found:
        raise UnknownVersion(name, version)
    return found[0]


@dataclass(frozen=True, kw_only=True)
class ExportOutcome:
    """What ``robot export`` wrote, and how well a UR calibration reproduces the model."""

    version: VersionRecord
    written: tuple[Path, ...]
    ur: URCalibration | None = None

    def to_json(self) -> dict[str, object]:
        """Return the version exported, the files written and the UR calibration's fit."""
        doc: dict[str, object] = {
            "robot": self.version.robot,
            "version": self.version.version,
            "level": self.version.model.level,
            "hash": self.version.hash,
            "written": [str(p) for p in self.written],
        }
        if self.ur is not None:
            doc["ur_calibration"] = self.ur.to_json()
        return doc


def robot_export(
    store: Store,
    name: str,
    *,
    version: int | None = None,
    urdf: Path | None = None,
    json_path: Path | None = None,
    ur_calibration_path: Path | None = None,
) -> ExportOutcome:
    """Write a version (default: the active one) as a URDF, a JSON and/or a UR calibration.

    The URDF has the corrected joint origins; the JSON the offsets and the
    rest of the model; the UR calibration (``calibration.conf``, a UR arm
    only) the DH deltas fitted to the corrected model, whose fit the outcome
    reports. All of them or none are written.

    Raises
    ------
    InputError
        No output given, two outputs naming one file, an output refused by
        :func:`calibration.io.atomic.write_all`; ModelError (an InputError)
        for a UR calibration of an arm that is not a UR.
    """
    outputs = {"--urdf": urdf, "--json": json_path, "--ur-calibration": ur_calibration_path}
    given = {option: path for option, path in outputs.items() if path is not None}
    if not given:
        raise InputError(
            "robot export", "give at least one of --urdf FILE, --json FILE, --ur-calibration FILE"
        )
    _distinct(given)
    with store.sessions() as session:
        setup = load_stored_setup(registry.robot_row(session, name))
        chosen = _version(session, name, version)
    ur = None if ur_calibration_path is None else ur_calibration(setup.robot, chosen.model)
    std = chosen.std if chosen.std is not None else np.full(6, np.nan)
    identifiable = np.isfinite(std)
    files: dict[Path, str] = {}
    if urdf is not None:
        files[urdf] = calibrated_urdf(setup.robot, chosen.model)
    if json_path is not None:
        files[json_path] = offsets_json(setup.robot, chosen.model, std, identifiable, ur=ur)
    if ur_calibration_path is not None and ur is not None:
        files[ur_calibration_path] = ur.conf_text()
    write_all(files, inputs=(setup.robot.urdf_path,))
    return ExportOutcome(version=chosen, written=tuple(files), ur=ur)


def _distinct(given: dict[str, Path]) -> None:
    """Refuse two outputs naming one file: the second would replace the first."""
    seen: dict[Path, str] = {}
    for option, path in given.items():
        earlier = seen.get(path.resolve())
        if earlier is not None:
            raise InputError(
                f"{earlier}/{option}", f"both name {path}: the second would replace the first"
            )
        seen[path.resolve()] = option
