"""When to check and when to calibrate: a pure policy over the drift risk and the idle windows.

:func:`decide` is a function of (now, the robot's risk curves, the idle
windows, the forced requests, the configuration); it reads no clock and no
database, so the daemon, the demo, the tests and the benchmark share it. It
returns one :class:`~service.scheduling.decision.Decision`: the next operation
and the window it runs in, or idle, or an alert, with the reason in words.
The rules, in order, with the budget's due risk (:func:`due_risk`) and what
the daemon asks of the policy when: ``service/scheduling/README.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

from calibration.errors import InputError
from service.core.clock import iso
from service.scheduling.config import SOURCE, SchedulerConfig
from service.scheduling.decision import Decision, ForcedRequest, RobotSchedulingState
from service.scheduling.durations import Durations
from service.scheduling.gains import calibration_gains, next_start, settling_moment
from service.scheduling.placement import best_calibration
from service.scheduling.plan import Window


@dataclass(frozen=True)
class _Slot:
    """A window as seen from ``now``: where an operation could start and must stop."""

    window: Window
    start: datetime
    deadline: datetime

    def holds(self, duration: timedelta) -> bool:
        return self.start + duration <= self.deadline


def decide(
    now: datetime,
    state: RobotSchedulingState,
    windows: Sequence[Window],
    requests: Sequence[ForcedRequest],
    config: SchedulerConfig,
    *,
    horizon_end: datetime | None = None,
) -> Decision:
    """Return the next operation for the robot (see the module docstring for the rule).

    ``horizon_end``: the end of what the plan speaks for (default: the last
    window's end); the risk of a crossing is judged up to it, since after the
    last window no calibration is known to fit before it.
    """
    if now.tzinfo is None:
        raise InputError(SOURCE, "now must be an aware time")
    stop = timedelta(seconds=config.stop_s)
    slots = [
        _Slot(w, max(w.start, now), w.end - stop) for w in sorted(windows, key=lambda w: w.start)
    ]
    slots = [s for s in slots if s.start < s.deadline]
    if requests:
        request = min(requests, key=lambda r: r.created_at)
        forced = _forced(request, slots, state.durations, config)
        return forced if request.at_once else _within_budget(forced, state, slots)
    if not windows:
        return Decision(action="idle", reason="no plan: no idle window known")
    decision = _by_risk(now, state, slots, windows, config, horizon_end)
    decision = _after_job(now, state, slots, config, decision) or decision
    placed = _placed(now, state, slots, windows, config, horizon_end, decision)
    return placed or _within_budget(decision, state, slots)


def _placed(
    now: datetime,
    state: RobotSchedulingState,
    slots: list[_Slot],
    windows: Sequence[Window],
    config: SchedulerConfig,
    horizon_end: datetime | None,
    decision: Decision,
) -> Decision | None:
    """Return rule 7's decision for a scarce budget (None: not scarce, or nothing to change)."""
    budget = state.budget
    horizon = _horizon(windows, horizon_end)
    if budget is None or state.exceedance_after_calibration is None or not budget.scarce(horizon):
        return None
    if state.exceedance(horizon) <= config.risk:
        return None  # rules 2-6 judge it as without a budget
    best = best_calibration(now, state, slots, windows, config, horizon)
    words = (
        f"the {budget.describe(now)} holds one calibration to {iso(horizon)}: expected "
        f"{_min(best.none)} min of job time out of tolerance without it"
    )
    if best.slot is None or best.start is None:
        if decision.kind != "calibration" or not best.candidates:
            return None  # a check or idle, or no window within the budget: as any budget
        return Decision(
            action="idle",
            reason=f"{decision.reason}; but {words}, and no calibration the budget holds "
            "lowers that by more than its robot time",
        )
    duration = state.durations.calibration
    return Decision(
        action="calibrate",
        reason=f"{words}, {_min(best.cost)} min with it from {iso(best.start)}",
        window=best.slot.window,
        start=best.start,
        deadline=best.slot.deadline,
        duration=duration,
    )


def _horizon(windows: Sequence[Window], horizon_end: datetime | None) -> datetime:
    """Return the end of what the plan speaks for: the last window's end or ``horizon_end``."""
    return max([w.end for w in windows] + ([horizon_end] if horizon_end else []))


def _min(d: timedelta) -> str:
    return f"{d.total_seconds() / 60.0:.1f}"


def _within_budget(decision: Decision, state: RobotSchedulingState, slots: list[_Slot]) -> Decision:
    """Return ``decision`` within the robot's budget (rule 7 of the module docstring)."""
    budget, kind, start = state.budget, decision.kind, decision.start
    if budget is None or kind is None or start is None or budget.holds(kind, start):
        return decision
    if kind == "check":
        return Decision(
            action="idle",
            reason=f"{decision.reason}; but the check would not leave a calibration's worth of "
            f"the {budget.describe(start)}",
        )
    duration = state.durations.calibration
    from_ = budget.earliest(kind, start)
    if from_ is not None:
        for slot in slots:
            at = max(slot.start, from_, start)  # never earlier than the policy chose
            if slot.window.end > start and at + duration <= slot.deadline:
                return replace(
                    decision,
                    window=slot.window,
                    start=at,
                    deadline=slot.deadline,
                    reason=f"{decision.reason}; moved to {iso(at)} by the {budget.describe(start)}",
                )
    return Decision(
        action="alert",
        reason=f"{decision.reason}; but no idle window holds the calibration within the "
        f"{budget.describe(start)}",
        run_id=decision.run_id,
    )


def _by_risk(
    now: datetime,
    state: RobotSchedulingState,
    slots: list[_Slot],
    windows: Sequence[Window],
    config: SchedulerConfig,
    horizon_end: datetime | None,
) -> Decision:
    """Return the decision of rules 2-4 (and 6) of the module docstring."""
    horizon_end = _horizon(windows, horizon_end)
    at_horizon = state.exceedance(horizon_end)
    due = due_risk(now, state, config)
    level = _level(now, state, config, due)
    booked: _Slot | None = None
    if at_horizon > due:
        calibration = _calibration(now, state, slots, config, at_horizon)
        settling = settling_moment(state, slots, config, horizon_end, calibration.window)
        if settling is not None:
            slot, start = settling
            return Decision(
                action="check",
                reason=f"P(exceed by the horizon) = {at_horizon:.3g} > {level}: a check "
                "first, it settles the risk",
                window=slot.window,
                start=start,
                deadline=slot.deadline,
                duration=state.durations.check,
            )
        gains = replace(config, risk=due)
        if not calibration_gains(
            state, slots, calibration.start, calibration.duration, gains, horizon_end
        ):
            check = _check(now, state, slots, config, at_horizon, before=None, watching=horizon_end)
            return check or Decision(
                action="idle",
                reason=f"P(exceed by {iso(horizon_end)}) = {at_horizon:.3g} > {level},"
                " but a calibration would not lower it by more than the risk",
            )
        if calibration.action != "calibrate" or calibration.start == slots[0].start:
            return calibration
        booked = next(s for s in slots if s.window == calibration.window)
        check = _check(now, state, slots, config, at_horizon, before=booked)
        return check if check is not None else calibration
    check = _check(now, state, slots, config, at_horizon, before=None)
    if check is not None:
        return check
    if at_horizon < config.check_band * config.risk:
        why = f"below {config.check_band * config.risk:.3g}"
    elif at_horizon > config.risk:
        why = f"not over {level}; checked recently or no window holds a check"
    else:
        why = "checked recently or no window holds a check"
    return Decision(
        action="idle", reason=f"P(exceed by {iso(horizon_end)}) = {at_horizon:.3g}, {why}"
    )


def due_risk(now: datetime, state: RobotSchedulingState, config: SchedulerConfig) -> float:
    """Return the level over which a calibration is due at ``now`` (rule 2).

    ``risk`` without a budget; with one, :meth:`service.scheduling.budget.Budget.due_risk`.
    """
    if state.budget is None:
        return config.risk
    return state.budget.due_risk(now, config.risk, config.budget_risk)


def _level(now: datetime, state: RobotSchedulingState, config: SchedulerConfig, due: float) -> str:
    """Return the level a calibration is due at, in words (and why it is not ``risk``)."""
    if due <= config.risk or state.budget is None:
        return f"{config.risk:.3g}"
    return f"{due:.3g} (risk {config.risk:.3g}, raised with the {state.budget.describe_fill(now)})"


def _after_job(
    now: datetime,
    state: RobotSchedulingState,
    slots: list[_Slot],
    config: SchedulerConfig,
    decision: Decision,
) -> Decision | None:
    """Return rule 5's check (after a job, for a knock in it), None when it does not apply."""
    if state.knock_since is None or not slots or slots[0].start > now:
        return None
    slot = slots[0]
    if not slot.window.warm or (state.last_check and state.last_check >= slot.window.start):
        return None  # no job since the last check
    if decision.start is not None and decision.start <= now and decision.kind is not None:
        return None  # a run starts now anyway
    duration = state.durations.check
    booked = decision.window == slot.window and decision.start is not None
    room = decision.start if booked and decision.start is not None else slot.deadline
    if now + duration > room:
        return None
    p_knock = state.knock_since(now)
    if p_knock < config.check_band * config.risk:
        return None
    return _in(
        slot,
        "check",
        duration,
        f"job {slot.window.after_job} ended since the last check: P(knock since) = "
        f"{p_knock:.3g} >= {config.check_band * config.risk:.3g}, a check finds it now",
    )


def _forced(
    request: ForcedRequest, slots: list[_Slot], durations_: Durations, config: SchedulerConfig
) -> Decision:
    """Return the forced request in the first window that holds it, or an alert."""
    duration = durations_.of(request.kind)
    action = "check" if request.kind == "check" else "calibrate"
    for slot in slots:
        if slot.holds(duration):
            decision = _in(
                slot, action, duration, f"{request.reason} ({request.kind})", request.run_id
            )
            late = not request.at_once and action == "calibrate" and not slot.window.warm
            return _late(decision, slot, duration, config) if late else decision
    return Decision(
        action="alert",
        reason=f"no idle window in the plan holds the forced {request.kind} "
        f"({duration.total_seconds():.0f} s)",
        run_id=request.run_id,
    )


def _calibration(
    now: datetime,
    state: RobotSchedulingState,
    slots: list[_Slot],
    config: SchedulerConfig,
    at_horizon: float,
) -> Decision:
    """Return the calibration's window: the last (warm preferred) that ends before the crossing."""
    duration = state.durations.calibration
    fitting = [s for s in slots if s.holds(duration)]
    if not fitting:
        return Decision(
            action="alert",
            reason=f"P(exceed) reaches {at_horizon:.3g} > {config.risk:.3g} within the plan and "
            f"no idle window holds a calibration ({duration.total_seconds():.0f} s)",
        )
    in_time = [s for s in fitting if state.exceedance(s.start + duration) <= config.risk]
    if not in_time:
        first = fitting[0]
        alert = _in(
            first,
            "alert",
            duration,
            f"no idle window holds a calibration before the predicted crossing "
            f"(P = {state.exceedance(first.start + duration):.3g} > {config.risk:.3g} at the end "
            f"of the earliest, {iso(first.start)})",
        )
        if first.window.warm or state.last_check is None:
            return alert  # never measured: at once, what it finds is the first thing known
        return _late(alert, first, duration, config)
    warm = [s for s in in_time if s.window.warm]
    chosen = (warm or in_time)[-1]
    decision = _in(
        chosen,
        "calibrate",
        duration,
        f"P(exceed by the horizon) = {at_horizon:.3g} > {config.risk:.3g}; the last "
        f"{'warm ' if warm else ''}window that ends in time",
    )
    return decision if chosen.window.warm else _late(decision, chosen, duration, config)


def _late(
    decision: Decision, slot: _Slot, duration: timedelta, config: SchedulerConfig
) -> Decision:
    """Return ``decision`` moved as late in its cold window as it fits, ``late_slack`` to spare.

    A cold window: the arm is not warmer at its start, and no job runs in
    it, so the calibration closest to the next job keeps what it finds
    longest (one tick's slack before the last moment). An alert's too: the
    error in an idle window costs no production, and a calibration at the
    window's start would leave the rest of the window to the drift, which
    the next decision would calibrate away again.
    """
    latest = slot.deadline - duration - config.late_slack
    return replace(decision, start=max(slot.start, latest))


def _check(
    now: datetime,
    state: RobotSchedulingState,
    slots: list[_Slot],
    config: SchedulerConfig,
    at_horizon: float,
    *,
    before: _Slot | None,
    watching: datetime | None = None,
) -> Decision | None:
    """Return a check in the first window that holds it when one could change the decision.

    ``watching`` (the horizon's end): the risk is over its level and no run
    would lower it now; then one check a window, whatever ``check_every``
    says, in the windows after which the probability at the next window's
    start (the horizon's end after the last) is over ``risk``.
    """
    if at_horizon < config.check_band * config.risk:
        return None
    recent = state.last_check is not None and now - state.last_check < config.check_every
    if recent and watching is None:
        return None
    duration = state.durations.check
    for slot in slots:
        if before is not None and slot.start + duration > before.start:
            return None
        if watching is not None and not _watched(state, slot, slots, config, watching):
            continue  # this window had its check, or the risk holds until the next one
        if slot.holds(duration):
            why = (
                "no run would lower it now: watched, one check a window"
                if watching
                else "a check could change the decision"
            )
            return _in(
                slot,
                "check",
                duration,
                f"P(exceed by the horizon) = {at_horizon:.3g} (risk {config.risk:.3g}): {why}",
            )
    return None


def _watched(
    state: RobotSchedulingState,
    slot: _Slot,
    slots: list[_Slot],
    config: SchedulerConfig,
    horizon_end: datetime,
) -> bool:
    """Return whether a watched robot's check belongs in ``slot`` (see :func:`_check`)."""
    if state.last_check is not None and state.last_check >= slot.window.start:
        return False
    near = next_start(slots, slot.start + state.durations.check, horizon_end)
    return state.exceedance(near) > config.risk


def _in(
    slot: _Slot, action: str, duration: timedelta, reason: str, run_id: int | None = None
) -> Decision:
    """Return ``action`` in ``slot``."""
    return Decision(
        action=action,
        reason=reason,
        window=slot.window,
        start=slot.start,
        deadline=slot.deadline,
        duration=duration,
        run_id=run_id,
    )
