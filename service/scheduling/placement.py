"""Where the one calibration a scarce budget holds keeps the most production in tolerance.

:func:`service.scheduling.policy.decide` asks this of a robot whose cell-time budget
(:mod:`service.scheduling.budget`) is *scarce* (the level it will have saved by the
horizon, spending nothing, holds fewer than two calibrations) and whose
probability of exceeding the threshold by the horizon is over the risk. A
calibration is due, and the question is not when the risk passes its level
(rules 2-4, which assume the next calibration can follow whenever it is
due) but where the one calibration the robot can afford before the horizon
does the most good.
Its cost, for a calibration from ``s`` to ``s + d``, is the expected
out-of-tolerance job time up to the horizon:

    cost(s) = integral over the jobs before s of P(t) dt
            + integral over the jobs after s + d of P_cal(s + d, t) dt

and ``cost(none)`` the first integral over all the jobs to the horizon,
with ``P`` the state's exceedance curve and ``P_cal`` its curve after a
calibration (both with the knock hazard when the state has it,
:mod:`service.runs.policy_view`). The integrals are sums over a :data:`GRID`
grid of the job time (the time between the windows, a job running now
included), each step weighed by its length.

The candidates are the windows where a calibration fits and the budget
holds it: a warm window (right after a job) at its start, a cold one as
late as it fits (rule 3's convention), never before the budget holds it.
The least cost wins when it is lower than ``cost(none)`` by more than the
calibration's expected robot time: a calibration is bought when it keeps
more production in tolerance than it takes of the cell. Otherwise none
is, and the robot saves what it has (when no window holds one within the
budget, rule 7's move or alert applies as for any budget).

A pure function of its arguments, like the policy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

from service.scheduling.config import SchedulerConfig
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.gains import Slot
from service.scheduling.plan import Window

__all__ = ["GRID", "Placement", "best_calibration", "job_spans"]

GRID = timedelta(minutes=10)  # the job time's grid for the expected out-of-tolerance time


@dataclass(frozen=True, kw_only=True)
class Placement:
    """The best calibration's window and start, and what it keeps in tolerance.

    ``slot`` None: no calibration lowers the cost by more than its robot
    time (``start`` is then None too). ``none`` and ``cost``: the expected
    out-of-tolerance job time to the horizon without a calibration and
    with the chosen one (``cost`` is ``none`` when there is none);
    ``candidates``: the windows where a calibration fits within the budget.
    """

    slot: Slot | None
    start: datetime | None
    none: timedelta
    cost: timedelta
    candidates: int


def job_spans(
    windows: Sequence[Window], now: datetime, horizon_end: datetime
) -> list[tuple[datetime, datetime]]:
    """Return the job time from ``now`` to ``horizon_end``: the spans between the windows."""
    spans, t = [], now
    for window in sorted(windows, key=lambda w: w.start):
        if window.start > t:
            spans.append((t, min(window.start, horizon_end)))
        t = max(t, window.end)
    if horizon_end > t:
        spans.append((t, horizon_end))
    return [(a, b) for a, b in spans if b > a]


def best_calibration(
    now: datetime,
    state: RobotSchedulingState,
    slots: Sequence[Slot],
    windows: Sequence[Window],
    config: SchedulerConfig,
    horizon_end: datetime,
) -> Placement:
    """Return where the one calibration the budget holds costs least (see the module docstring).

    ``state`` must have a budget and the curve after a calibration.
    """
    budget, after = state.budget, state.exceedance_after_calibration
    if budget is None or after is None:
        raise ValueError("best_calibration needs a budget and the curve after a calibration")
    duration = state.durations.calibration
    grid = _grid(job_spans(windows, now, horizon_end))
    before = [weight * state.exceedance(t) for t, weight in grid]
    none = sum(before)
    best: tuple[float, Slot | None, datetime | None] = (none, None, None)
    candidates = 0
    for slot in slots:
        start = _start(slot, duration, config, budget.earliest("calibration", slot.start))
        if start is None:
            continue
        candidates += 1
        end = start + duration
        cost = sum(p for (t, _), p in zip(grid, before, strict=True) if t < start) + sum(
            weight * after(end, t) for t, weight in grid if t >= end
        )
        if cost < best[0]:
            best = (cost, slot, start)
    if none - best[0] <= budget.expected.calibration.total_seconds():
        best = (none, None, None)
    return Placement(
        slot=best[1],
        start=best[2],
        none=timedelta(seconds=none),
        cost=timedelta(seconds=best[0]),
        candidates=candidates,
    )


def _start(
    slot: Slot, duration: timedelta, config: SchedulerConfig, held_from: datetime | None
) -> datetime | None:
    """Return a calibration's start in ``slot`` (None: it does not fit, within the budget)."""
    latest = slot.deadline - duration
    if held_from is None or latest < slot.start:
        return None
    start = slot.start if slot.window.warm else max(slot.start, latest - config.late_slack)
    start = max(start, held_from)
    return start if start <= latest else None


def _grid(spans: Sequence[tuple[datetime, datetime]]) -> list[tuple[datetime, float]]:
    """Return a :data:`GRID` grid over ``spans``: each step's midpoint and length [s].

    A span's last step is what is left of it.
    """
    points = []
    for a, b in spans:
        while a < b:
            end = min(a + GRID, b)
            points.append((a + (end - a) / 2, (end - a).total_seconds()))
            a = end
    return points
