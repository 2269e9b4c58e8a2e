"""The store's error categories: the database is unusable; a robot is held by another run.

The command line maps :class:`StoreError` to its own exit code (10, "store
unavailable or inconsistent"); the HTTP API will map it to 503.
:class:`RobotLockError` is not a store failure (the database works; the robot
is taken): it is its own category, for the edges to map (a "busy" exit code,
HTTP 409).
:class:`HistoryError` is not a store failure either: it is an input error
(a bad estimate, time range or interval of the accuracy history).
"""

from __future__ import annotations

from datetime import UTC, datetime

from calibration.errors import InputError, ZerocalError


class StoreError(ZerocalError):
    """The database at ``url`` is unusable: a bad URL, unreachable, or not a schema we know.

    ``url`` is shown with its password hidden.
    """

    def __init__(self, url: str, problem: str) -> None:
        self.url = url
        self.problem = problem
        super().__init__(f"database {url}: {problem}")


class RobotLockError(ZerocalError):
    """A robot's run lock could not be had or was lost (see :mod:`service.store.locks`)."""


class RobotBusy(RobotLockError):
    """Another run holds ``robot``: names that run (or the holder still starting one).

    ``holder`` is who holds it as shown ("pid 4242 on cell-pc"), None when the
    holder has not written its name yet; ``taken_at`` when it took the robot
    (aware UTC); ``run_kind`` "check" or "calibration" when known.
    """

    def __init__(
        self,
        robot: str,
        run_id: int | None,
        holder: str | None,
        taken_at: datetime | None,
        *,
        run_kind: str | None = None,
    ) -> None:
        self.robot = robot
        self.run_id = run_id
        self.holder = holder
        self.taken_at = taken_at
        self.run_kind = run_kind
        who = holder if holder is not None else "a holder that has not named itself yet"
        since = f"since {_utc_text(taken_at)}" if taken_at is not None else ""
        if run_id is None:
            text = f"a run being started by {who} holds it" + (f" ({since})" if since else "")
        else:
            kind = f" ({run_kind})" if run_kind else ""
            text = f"run {run_id}{kind} holds it ({who}" + (f" {since})" if since else ")")
        super().__init__(f"robot {robot!r} is busy: {text}")


class LockLost(RobotLockError):
    """The hold on ``robot`` is gone: the lease was taken over, or the lock's connection dropped.

    The run that held it must stop moving the robot: another may own it now.
    """

    def __init__(self, robot: str, detail: str) -> None:
        self.robot = robot
        self.detail = detail
        super().__init__(f"lock on robot {robot!r} lost: {detail}")


class HistoryError(InputError):
    """An estimate, a time range or an interval that cannot be stored or asked for."""


def _utc_text(moment: datetime) -> str:
    """Return ``moment`` as ``2026-12-15T19:00:00Z`` (to the second, UTC)."""
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
