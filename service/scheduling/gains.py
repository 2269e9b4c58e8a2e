"""What a run would leave: the policy's check first and a calibration's gain, from the curves.

:func:`service.scheduling.policy.decide` asks these two questions of a robot whose
probability of exceeding the threshold by the horizon is over ``risk``, when
its :class:`~service.scheduling.decision.RobotSchedulingState` has the curves after a
check and after a calibration (:mod:`service.runs.policy_view`):

- :func:`settling_moment`: is there a moment, before the calibration's
  window or in it with room for both, where a check would settle the risk?
  A check settles it when the probability at the horizon after it is under
  ``risk``; or when the probability at the next window's start, over
  ``risk`` without it, is under ``risk`` after it (the production until the
  next chance to run one is covered: with a knock hazard in the curves, the
  check in the last window before the knock probability since the last run
  passes the risk); or, with the curve after a calibration, when before the next
  window it leaves the probability within ``risk`` of what a calibration
  right after it would, while that calibration would lower it by more than
  ``risk`` (the check tells as much as the calibration would fix; one that
  reads worse is followed by the calibration);
- :func:`calibration_gains`: would the calibration lower the probability
  at the start of the next window (what it protects: the production until
  the next chance to run one) by more than ``risk``?

Pure functions of their arguments, like the policy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import datetime, timedelta
from typing import Protocol

from service.scheduling.config import SchedulerConfig
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.plan import Window

SETTLE_GRID = 8  # moments of a window tried for a check that settles the risk


class Slot(Protocol):
    """A window seen from now: where a run could start and must stop."""

    @property
    def window(self) -> Window:
        """The idle window."""

    @property
    def start(self) -> datetime:
        """The earliest start in it, from now."""

    @property
    def deadline(self) -> datetime:
        """When a run in it must have stopped (its end minus the safe stop)."""


def calibration_gains(
    state: RobotSchedulingState,
    slots: Sequence[Slot],
    start: datetime | None,
    duration: timedelta | None,
    config: SchedulerConfig,
    horizon_end: datetime,
) -> bool:
    """Return whether a calibration from ``start`` lowers the risk before the next window.

    By more than ``risk``, at the start of the first window after it (the
    horizon when none). True when the state has no curve after a calibration
    (nothing to judge by) or there is no start.
    """
    after = state.exceedance_after_calibration
    if after is None or start is None or duration is None:
        return True
    end = start + duration
    near = next_start(slots, end, horizon_end)
    return after(end, near) < state.exceedance(near) - config.risk


def next_start(slots: Sequence[Slot], after: datetime, horizon_end: datetime) -> datetime:
    """Return the start of the first window after ``after`` (the horizon's end if none)."""
    return next((s.window.start for s in slots if s.window.start > after), horizon_end)


def settling_moment(
    state: RobotSchedulingState,
    slots: Sequence[Slot],
    config: SchedulerConfig,
    horizon_end: datetime,
    booked: Window | None,
) -> tuple[Slot, datetime] | None:
    """Return the window and start of the first check that settles the risk, if any.

    Searched in the windows up to the calibration's ``booked`` (in it only
    when it holds both the check and the calibration after it), from
    ``recheck_after`` after the last check. A check there may end after the
    predicted crossing: it still settles what it settles (a knock
    probability since the last run that has passed the risk, a warm-up rate
    not yet seen), and a mean over the threshold is not settled by any
    check (:func:`_settles`), so that case goes to the calibration. None
    when the state has no curve after a check or no moment settles it.
    """
    if state.exceedance_after_check is None:
        return None
    check = state.durations.check
    settles = _settles(state, slots, config, horizon_end)
    booked_start = next((s.start for s in slots if s.window == booked), None)
    earliest = None if state.last_check is None else state.last_check + config.recheck_after
    for slot in slots:
        last = booked is not None and slot.window == booked
        if booked_start is not None and slot.start > booked_start:
            break
        latest = slot.deadline - check - (state.durations.calibration if last else timedelta(0))
        first = slot.start if earliest is None else max(slot.start, earliest)
        start = None if first > latest else _first_settling(settles, first, latest, check)
        if start is not None:
            return slot, start
        if last:
            break
    return None


def _settles(
    state: RobotSchedulingState,
    slots: Sequence[Slot],
    config: SchedulerConfig,
    horizon_end: datetime,
) -> Callable[[datetime], bool]:
    """Return whether a check ending at a time settles the risk (see the module docstring)."""
    after, calibrated = state.exceedance_after_check, state.exceedance_after_calibration
    assert after is not None

    def settles(end: datetime) -> bool:
        if after(end, horizon_end) <= config.risk:
            return True
        near = next_start(slots, end, horizon_end)
        if after(end, near) <= config.risk < state.exceedance(near):
            return True  # without it over the risk by the next window, with it under
        if calibrated is None:
            return False
        fixed = calibrated(end + state.durations.calibration, near)
        return (
            fixed < state.exceedance(near) - config.risk and after(end, near) <= fixed + config.risk
        )

    return settles


def _first_settling(
    settles: Callable[[datetime], bool], first: datetime, latest: datetime, check: timedelta
) -> datetime | None:
    """Return the first start on a grid of ``[first, latest]`` whose check settles the risk."""
    span = latest - first
    for k in range(SETTLE_GRID + 1):
        start = first + span * (k / SETTLE_GRID)
        if settles(start + check):
            return start
    return None
