"""The deadline guard: a run that overruns its window is stopped at its next contact.

:class:`DeadlineGuard` is the phase hook of :class:`service.runs.operations.Operations`:
armed with a decision's deadline (its window's end minus the safe-stop time,
:mod:`service.scheduling.policy`), it raises :class:`DeadlineReached` at the first
contact boundary at or after it, where the arm stands retracted at
clearance; the operations mark the run ``aborted`` with the reason.
"""

from __future__ import annotations

from datetime import datetime

from calibration.errors import ZerocalError
from service.core.clock import Clock, iso


class DeadlineReached(ZerocalError):
    """A run was stopped to leave the robot free for ``job`` (at ``at``, deadline ``deadline``)."""

    def __init__(self, job: str | None, deadline: datetime, at: datetime) -> None:
        self.job, self.deadline, self.at = job, deadline, at
        before = f"job {job}" if job is not None else "the end of the plan's horizon"
        super().__init__(f"stopped before {before} at {iso(at)} (deadline {iso(deadline)})")


class DeadlineGuard:
    """A phase hook that stops the run once ``clock()`` reaches the armed deadline.

    Pass it as :class:`service.runs.operations.Operations`' ``phase_hook``; arm it
    before a run with the decision's deadline and the job that follows, disarm
    it after. The hook is called after each contact is stored (the arm then
    stands retracted at clearance), so raising there is a safe stop.
    """

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.deadline: datetime | None = None
        self.job: str | None = None

    def arm(self, deadline: datetime, job: str | None) -> None:
        """Stop runs from ``deadline`` on, naming ``job`` (the one that follows)."""
        self.deadline, self.job = deadline, job

    def disarm(self) -> None:
        """Let runs go on without a deadline."""
        self.deadline, self.job = None, None

    def __call__(self, phase: str) -> None:
        """Raise :class:`DeadlineReached` when the armed deadline has come."""
        if self.deadline is None:
            return
        now = self.clock()
        if now >= self.deadline:
            raise DeadlineReached(self.job, self.deadline, now)


def deadline_guard(deadline: datetime, clock: Clock, job: str | None = None) -> DeadlineGuard:
    """Return a :class:`DeadlineGuard` armed with ``deadline`` (before ``job``)."""
    guard = DeadlineGuard(clock)
    guard.arm(deadline, job)
    return guard
