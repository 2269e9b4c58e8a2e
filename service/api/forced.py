"""Where a forced calibration goes: its booking, or the window the scheduler's rule gives it now.

A forced request is a ``planned`` run; the daemon books it at its next tick
(:func:`service.scheduling.policy.decide`: a forced request takes the first idle
window whose remaining time holds it, the oldest request first). Until then
the API answers with what that rule gives now: the same function over the
same stored windows, requests and measured durations the daemon reads, so
the window shown is the one the tick will book unless the plan or the
requests change in between.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

from service.config.settings import RobotPolicy
from service.runs.context import Store
from service.scheduling.config import SchedulerConfig
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.durations import durations, seconds_per_contact
from service.scheduling.plan import Window
from service.scheduling.policy import decide
from service.store import schedule


@dataclass(frozen=True, kw_only=True)
class Expected:
    """The forced run's window: booked already, or as the rule places it now (None: no window)."""

    booked: bool
    window: Window | None
    start: datetime | None
    deadline: datetime | None
    duration: timedelta | None
    note: str

    def to_json(self) -> dict[str, object]:
        """Return the window part of the 202 reply."""
        window = self.window
        return {
            "booked": self.booked,
            "window": None
            if window is None
            else {
                "start": window.start,
                "end": window.end,
                "after_job": window.after_job,
                "before_job": window.before_job,
            },
            "start": self.start,
            "deadline": self.deadline,
            "duration_s": None if self.duration is None else self.duration.total_seconds(),
            "note": self.note,
        }


def expected_window(store: Store, name: str, run_id: int, policy: RobotPolicy) -> Expected:
    """Return where the forced run ``run_id`` of robot ``name`` is, or will be, booked."""
    now = store.clock()
    with store.sessions() as session:
        live = schedule.live_booking(session, name)
        if live is not None and live.request_run_id == run_id:
            return Expected(
                booked=True,
                window=live.window,
                start=live.start,
                deadline=live.deadline,
                duration=live.duration,
                note=live.reason,
            )
        windows = schedule.windows(session, name, since=now)
        requests = schedule.forced_requests(session, name)
        end = schedule.horizon_end(session, name)
        per_contact = seconds_per_contact(schedule.measured_runs(session, name))
    config = SchedulerConfig(risk=policy.risk)
    # A forced request is served before any risk is weighed: only the durations count.
    state = RobotSchedulingState(
        exceedance=lambda _t: 1.0, last_check=None, durations=durations(per_contact, config)
    )
    decision = decide(now, state, windows, requests, config, horizon_end=end)
    if decision.run_id != run_id:
        return Expected(
            booked=False,
            window=None,
            start=None,
            deadline=None,
            duration=None,
            note=f"served after the request of run {decision.run_id}, which waits before it",
        )
    return Expected(
        booked=False,
        window=decision.window,
        start=decision.start,
        deadline=decision.deadline,
        duration=decision.duration,
        note=decision.reason
        if decision.window is None
        else f"the scheduler books it at its next tick: {decision.reason}",
    )
