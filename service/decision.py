"""The policy's inputs and output: its parameters, what it knows of a robot, a request, a decision.

:func:`service.scheduler.decide` maps (now, :class:`RobotSchedulingState`,
the idle windows, the :class:`ForcedRequest` list, :class:`SchedulerConfig`)
to one :class:`Decision`; :mod:`service.scheduler` re-exports the four classes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from calibration.errors import InputError
from service.budget import Budget
from service.durations import Durations
from service.plan import Window

__all__ = [
    "ACTIONS",
    "SOURCE",
    "CheckedExceedance",
    "Decision",
    "Exceedance",
    "ForcedRequest",
    "RobotSchedulingState",
    "SchedulerConfig",
    "iso",
]

SOURCE = "scheduler"
Exceedance = Callable[[datetime], float]
CheckedExceedance = Callable[[datetime, datetime], float]  # (run's end, t) -> probability
ACTIONS = ("calibrate", "check", "idle", "alert")


@dataclass(frozen=True, kw_only=True)
class SchedulerConfig:
    """The policy's parameters (SI; the durations' margin: :mod:`service.durations`)."""

    risk: float = 0.05  # acceptable probability of exceeding the threshold
    # With a cell-time budget: the risk at which a calibration is due when the
    # bucket is empty (service.scheduler.due_risk); ``risk`` when it is full.
    budget_risk: float = 0.5
    check_band: float = 0.25  # a check is worth it from check_band x risk on
    check_every: timedelta = timedelta(hours=4)  # no two unforced checks closer
    recheck_after: timedelta = timedelta(minutes=10)  # a settling check after the last check
    late_slack: timedelta = timedelta(seconds=60)  # a cold window's calibration: before its end
    margin_fraction: float = 0.2
    margin_s: float = 10.0
    stop_s: float = 30.0  # a safe stop: finish the contact under way, retract
    check_contacts: int = 6
    calibration_contacts: int = 40
    check_overhead_s: float = 20.0  # connect, tare, move to the first pose
    calibration_overhead_s: float = 60.0  # the same plus the solve and the gates

    def __post_init__(self) -> None:
        if not 0 < self.risk < 1:
            raise InputError(SOURCE, f"risk must be in (0, 1), got {self.risk!r}")
        if not 0 < self.budget_risk < 1:
            raise InputError(SOURCE, f"budget_risk must be in (0, 1), got {self.budget_risk!r}")
        if not 0 < self.check_band <= 1:
            raise InputError(SOURCE, f"check_band must be in (0, 1], got {self.check_band!r}")
        for name in ("margin_fraction", "margin_s", "stop_s"):
            if getattr(self, name) < 0:
                raise InputError(SOURCE, f"{name} must not be negative")
        for name in ("check_contacts", "calibration_contacts"):
            if getattr(self, name) < 1:
                raise InputError(SOURCE, f"{name} must be at least 1")


@dataclass(frozen=True, kw_only=True)
class RobotSchedulingState:
    """What the policy knows of a robot, computed by the caller from its drift filter.

    ``exceedance(t)``: the probability that the TCP error exceeds the
    threshold at ``t`` (non-decreasing in ``t`` between checks, as the
    filter's prediction is); ``exceedance_after_check(t_check, t)`` the
    same after a check at ``t_check`` that reads the predicted mean (the
    preposterior; None: not known, no check comes first);
    ``exceedance_after_calibration(t_cal, t)`` the same after a calibration
    ending at ``t_cal`` (the error reset to 0 with the calibration's
    covariance, the rates kept; None: every calibration is taken to help);
    ``last_check``
    when the last check or calibration ended; ``durations`` the estimates
    of the robot's runs; ``knock_since(t)`` the probability that a knock
    has happened between ``last_check`` and ``t`` (None: no knock hazard,
    no check after a job for it); ``budget`` the robot's cell-time budget
    with what it has spent (None: no budget).
    """

    exceedance: Exceedance
    last_check: datetime | None
    durations: Durations
    exceedance_after_check: CheckedExceedance | None = None
    exceedance_after_calibration: CheckedExceedance | None = None
    knock_since: Exceedance | None = None
    budget: Budget | None = None


@dataclass(frozen=True, kw_only=True)
class ForcedRequest:
    """A run asked for outside the policy: an operator's (a planned run) or the filter's.

    ``at_once``: start at the window's start (a person asked: an operator, a
    controller's report); False for the monitor's own (after a knock), which
    in a cold window goes as late as it fits, as the policy's calibrations do.
    """

    kind: str  # "check" or "calibration"
    created_at: datetime
    run_id: int | None = None
    reason: str = "forced"
    at_once: bool = True


@dataclass(frozen=True, kw_only=True)
class Decision:
    """What to do next: an action, in ``window``, from ``start``, stopped by ``deadline``.

    ``action`` is one of :data:`ACTIONS`. For ``idle`` the window and times
    are None; for ``alert`` they name the earliest window that holds a
    calibration, if there is one (the daemon raises the alert and books it).
    """

    action: str
    reason: str
    window: Window | None = None
    start: datetime | None = None
    deadline: datetime | None = None
    duration: timedelta | None = None
    run_id: int | None = None  # the forced request served, if any

    @property
    def kind(self) -> str | None:
        """Return the run kind the decision starts ("check"/"calibration"), None if none."""
        if self.action == "check":
            return "check"
        if self.action in ("calibrate", "alert") and self.window is not None:
            return "calibration"
        return None

    def to_json(self) -> dict[str, object]:
        """Return the decision as a JSON-ready dict (times ISO UTC)."""
        return {
            "action": self.action,
            "reason": self.reason,
            "window": None
            if self.window is None
            else {"start": iso(self.window.start), "end": iso(self.window.end)},
            "start": None if self.start is None else iso(self.start),
            "deadline": None if self.deadline is None else iso(self.deadline),
            "duration_s": None if self.duration is None else self.duration.total_seconds(),
            "run_id": self.run_id,
        }


def iso(moment: datetime) -> str:
    """Return ``moment`` as ISO 8601 UTC with a Z."""
    return moment.astimezone(UTC).isoformat().replace("+00:00", "Z")
