"""A robot's status as the interfaces show it: state, active version, accuracy now.

One read model for the HTTP API, the OPC UA server and the metrics, so the
three never disagree. The accuracy is the stored filter state propagated to
now without a measurement (the uncertainty grows with the time since the
last check): the TCP error over the working volume with its std, the
probability that it exceeds the robot's threshold now, and the predicted
crossing (the first time that probability passes the robot's risk within
its horizon; :func:`monitors.accuracy.predicted_crossing`).

The state, first that applies: ``calibrating`` or ``checking`` (a run of the
robot is running), ``alert`` (a standing scheduler alert), ``in_production``
(now is inside a planned job), ``idle``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from monitors.accuracy import predicted_crossing, tcp_error
from monitors.drift import READABLE, DriftFilter
from service.config.settings import RobotPolicy
from service.drivers.connect import load_stored_setup
from service.runs.monitor import Monitor
from service.store import history, registry, schedule
from service.store.models import PlannedJob, RobotRow, Run, RunState
from service.store.registry import VersionRecord
from service.store.schedule import AlertRecord, BookingRecord


class RobotActivity(StrEnum):
    """What a robot is doing, as an interface shows it."""

    IDLE = "idle"
    IN_PRODUCTION = "in_production"
    CHECKING = "checking"
    CALIBRATING = "calibrating"
    ALERT = "alert"


@dataclass(frozen=True, kw_only=True)
class Accuracy:
    """The estimated TCP error now: SI units, times aware UTC.

    ``estimated_at`` is the time of the last stored state (the last update);
    ``upper_bound_m`` is mean + 2 std, the bound traceability records.
    """

    t: datetime
    estimated_at: datetime
    tcp_error_m: float
    tcp_error_std_m: float
    upper_bound_m: float
    threshold_m: float
    risk: float
    probability_over_threshold: float
    predicted_crossing: datetime | None  # None: not within the horizon
    horizon_s: float
    version: int | None  # the version the filter's error is relative to
    monitored: tuple[bool, ...]
    # Each joint's estimated offset error now, true - active [rad], and its std; None where
    # not monitored (the setup does not identify that offset).
    offset_error_rad: tuple[float | None, ...] = ()
    offset_error_std_rad: tuple[float | None, ...] = ()

    @property
    def seconds_to_crossing(self) -> float | None:
        """Return the time from ``t`` to the predicted crossing [s] (0 once passed)."""
        if self.predicted_crossing is None:
            return None
        return max((self.predicted_crossing - self.t).total_seconds(), 0.0)

    def to_json(self) -> dict[str, object]:
        """Return the estimate as JSON (m, s, ISO 8601 UTC)."""
        crossing = self.predicted_crossing
        return {
            "t": self.t.isoformat(),
            "estimated_at": self.estimated_at.isoformat(),
            "tcp_error_m": self.tcp_error_m,
            "tcp_error_std_m": self.tcp_error_std_m,
            "upper_bound_m": self.upper_bound_m,
            "threshold_m": self.threshold_m,
            "risk": self.risk,
            "probability_over_threshold": self.probability_over_threshold,
            "predicted_crossing": None if crossing is None else crossing.isoformat(),
            "seconds_to_crossing": self.seconds_to_crossing,
            "horizon_s": self.horizon_s,
            "version": self.version,
            "monitored": list(self.monitored),
            "offset_error_rad": list(self.offset_error_rad),
            "offset_error_std_rad": list(self.offset_error_std_rad),
        }


@dataclass(frozen=True, kw_only=True)
class RobotStatus:
    """A robot now: its state, active version, accuracy (None before its first run)."""

    name: str
    driver: str
    state: RobotActivity
    active: VersionRecord
    accuracy: Accuracy | None
    alerts: tuple[AlertRecord, ...]
    booking: BookingRecord | None
    running_run: int | None
    job: str | None = None  # the planned job now is inside, if any (in production, or not)

    def to_json(self) -> dict[str, object]:
        """Return the status as JSON."""
        booking = self.booking
        return {
            "name": self.name,
            "driver": self.driver,
            "state": self.state.value,
            "active_version": {
                "version": self.active.version,
                "hash": self.active.hash,
                "offsets_rad": [float(v) for v in self.active.offsets],
            },
            "accuracy": None if self.accuracy is None else self.accuracy.to_json(),
            "alerts": [
                {"kind": a.kind, "at": a.at.isoformat(), "reason": a.reason} for a in self.alerts
            ],
            "booking": None
            if booking is None
            else {
                "kind": booking.kind,
                "start": booking.start.isoformat(),
                "deadline": booking.deadline.isoformat(),
                "reason": booking.reason,
            },
            "running_run": self.running_run,
        }


@dataclass(frozen=True, kw_only=True)
class _Known:
    """What a robot's newest estimate gives, while it is the newest (see :class:`AccuracyCache`)."""

    estimate_id: int
    setup_sha256: str
    state: dict[str, Any] | None  # None: the newest estimate has no usable filter state
    metric: np.ndarray | None
    answer: tuple[tuple[float, float, float], datetime, Accuracy] | None = None  # policy, asked


class AccuracyCache:
    """The interfaces' memory of each robot's newest estimate, and of the answer last given.

    :func:`accuracy_now` reads a robot's newest estimate (44 kB of filter
    state as JSON), parses the robot's setup and searches the predicted
    crossing at every call: about 6 ms of CPU, the most of an accuracy read.
    With a cache it first asks the store for the id of the newest estimate
    (an index read, in the caller's transaction) and reuses what it holds for
    that id and the robot's setup hash; any write that adds an estimate (an
    observation, an event, a run: through this process or another) changes
    the id, so the next read computes anew. Estimates are never changed in
    place. The answer itself is reused for a read with the same policy whose
    "now" is at most ``reuse_s`` after the now it was computed for (and not
    before it): its ``t`` says which time it holds for, at most ``reuse_s``
    (1 s) before the reader's now, while the error's uncertainty grows over
    hours. ``reuse_s = 0`` reuses only for the same now (a frozen clock).

    Thread-safe: entries are immutable and replaced whole under a lock; two
    readers that compute at once both give a right answer, the later one
    kept.
    """

    def __init__(self, *, reuse_s: float = 1.0) -> None:
        if not (math.isfinite(reuse_s) and reuse_s >= 0):
            raise ValueError(f"reuse_s must be a finite number >= 0, got {reuse_s!r}")
        self.reuse = timedelta(seconds=reuse_s)
        self._lock = threading.Lock()
        self._known: dict[int, _Known] = {}

    def _get(self, robot_id: int) -> _Known | None:
        with self._lock:
            return self._known.get(robot_id)

    def _put(self, robot_id: int, known: _Known) -> None:
        with self._lock:
            self._known[robot_id] = known


def accuracy_now(
    session: Session,
    monitor: Monitor,
    name: str,
    policy: RobotPolicy,
    now: datetime,
    *,
    cache: AccuracyCache | None = None,
) -> Accuracy | None:
    """Return robot ``name``'s accuracy at ``now`` (None before any stored estimate).

    ``cache``: reuse what the newest estimate gave while it is the newest
    (:class:`AccuracyCache`); None computes it all from the store.
    """
    row = registry.robot_row(session, name)
    if cache is None:
        latest = history.latest_estimate(session, row.id)
        if latest is None or latest.state_version not in READABLE or not latest.filter_state:
            return None
        metric = monitor.metric(row.setup_sha256, load_stored_setup(row))
        return _accuracy(latest.filter_state, metric, policy, now)
    latest_id = history.latest_estimate_id(session, row.id)
    if latest_id is None:
        return None
    known = cache._get(row.id)
    if known is None or (known.estimate_id, known.setup_sha256) != (latest_id, row.setup_sha256):
        known = _known(session, monitor, row, latest_id)
        cache._put(row.id, known)
    if known.state is None or known.metric is None:
        return None
    key = (policy.threshold_m, policy.risk, policy.horizon_s)
    if known.answer is not None:
        was_key, asked, answer = known.answer
        if was_key == key and asked <= now <= asked + cache.reuse:
            return answer
    answer = _accuracy(known.state, known.metric, policy, now)
    cache._put(row.id, replace(known, answer=(key, now, answer)))
    return answer


def _known(session: Session, monitor: Monitor, row: RobotRow, estimate_id: int) -> _Known:
    """Return what estimate ``estimate_id`` of robot ``row`` gives: its state and the metric."""
    latest = history.estimate_by_id(session, estimate_id)
    if latest is None or latest.state_version not in READABLE or not latest.filter_state:
        return _Known(
            estimate_id=estimate_id, setup_sha256=row.setup_sha256, state=None, metric=None
        )
    return _Known(
        estimate_id=estimate_id,
        setup_sha256=row.setup_sha256,
        state=latest.filter_state,
        metric=monitor.metric(row.setup_sha256, load_stored_setup(row)),
    )


def _accuracy(
    state: dict[str, Any], metric: np.ndarray, policy: RobotPolicy, now: datetime
) -> Accuracy:
    """Return the accuracy at ``now`` of the filter ``state`` (a stored ``state_dict``)."""
    filt = DriftFilter.from_state_dict(state)
    estimated_at = filt.time
    filt.advance(max(now, filt.time))
    mean, cov = filt.offset_error()
    error = tcp_error(mean, cov, metric)
    horizon = timedelta(seconds=policy.horizon_s)
    crossing = predicted_crossing(filt, metric, policy.threshold_m, policy.risk, horizon)
    return Accuracy(
        t=filt.time,
        estimated_at=estimated_at,
        tcp_error_m=error.rms_m,
        tcp_error_std_m=error.std_m,
        upper_bound_m=error.rms_m + 2.0 * error.std_m,
        threshold_m=policy.threshold_m,
        risk=policy.risk,
        probability_over_threshold=crossing.probability_now,
        predicted_crossing=crossing.time,
        horizon_s=policy.horizon_s,
        version=filt.version_id,
        monitored=tuple(bool(m) for m in np.asarray(filt.monitored)),
        offset_error_rad=_per_joint(mean, filt.monitored),
        offset_error_std_rad=_per_joint(np.sqrt(np.clip(np.diag(cov), 0.0, None)), filt.monitored),
    )


def _per_joint(values: np.ndarray, monitored: np.ndarray) -> tuple[float | None, ...]:
    """Return ``values`` (6,) as floats, None where the joint is not monitored."""
    return tuple(float(v) if m else None for v, m in zip(values, monitored, strict=True))


def robot_status(
    session: Session,
    monitor: Monitor,
    name: str,
    policy: RobotPolicy,
    now: datetime,
    *,
    cache: AccuracyCache | None = None,
) -> RobotStatus:
    """Return robot ``name``'s status at ``now`` (see the module docstring; ``cache`` as there)."""
    row = registry.robot_row(session, name)
    running = session.execute(
        select(Run.id, Run.kind).where(Run.robot_id == row.id, Run.state == RunState.RUNNING)
    ).first()
    alerts = tuple(schedule.alerts(session, name))
    in_job = session.scalar(
        select(PlannedJob.job).where(
            PlannedJob.robot_id == row.id, PlannedJob.start_at <= now, PlannedJob.end_at > now
        )
    )
    if running is not None:
        state = (
            RobotActivity.CALIBRATING if running.kind == "calibration" else RobotActivity.CHECKING
        )
    elif alerts:
        state = RobotActivity.ALERT
    elif in_job is not None:
        state = RobotActivity.IN_PRODUCTION
    else:
        state = RobotActivity.IDLE
    return RobotStatus(
        name=name,
        driver=row.driver,
        state=state,
        active=registry.active_version(session, name),
        accuracy=accuracy_now(session, monitor, name, policy, now, cache=cache),
        alerts=alerts,
        booking=schedule.live_booking(session, name),
        running_run=None if running is None else int(running.id),
        job=in_job,
    )
