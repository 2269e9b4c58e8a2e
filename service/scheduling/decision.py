"""The policy's inputs and output: what it knows of a robot, a request, a decision.

:func:`service.scheduling.policy.decide` maps (now, :class:`RobotSchedulingState`,
the idle windows, the :class:`ForcedRequest` list,
:class:`~service.scheduling.config.SchedulerConfig`) to one :class:`Decision`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta

from service.core.clock import iso
from service.scheduling.budget import Budget
from service.scheduling.durations import Durations
from service.scheduling.plan import Window

__all__ = [
    "ACTIONS",
    "CheckedExceedance",
    "Decision",
    "Exceedance",
    "ForcedRequest",
    "RobotSchedulingState",
]

Exceedance = Callable[[datetime], float]
CheckedExceedance = Callable[[datetime, datetime], float]  # (run's end, t) -> probability
ACTIONS = ("calibrate", "check", "idle", "alert")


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
