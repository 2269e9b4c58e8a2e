"""The scheduler's tables through the real store, on a SQLite file and the real PostgreSQL.

Plans replace older ones from their horizon start; bookings move when the
plan changes; alerts stand until cleared; jobs carry their traceability and
the suspect ones are found. The overrun test runs a real check on the
emulated arm with the :class:`DeadlineGuard` as the operations' phase hook;
the frozen wall clock is moved 5 s per contact by the hook (the emulated arm
keeps its own time), so the deadline comes in the middle of the run.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select

from calibration.errors import InputError
from service.commands.robot import robot_add, robot_force
from service.commands.schedule import robot_jobs, robot_plan
from service.runs.context import Store, open_store
from service.runs.journal import Request
from service.runs.operations import Operations
from service.runs.policy_view import plan_exposure
from service.scheduling.config import SchedulerConfig
from service.scheduling.deadline import DeadlineGuard, DeadlineReached
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.durations import DEFAULT_SECONDS_PER_CONTACT, durations
from service.scheduling.plan import Job, Plan
from service.scheduling.policy import decide
from service.store import history, registry, schedule, traceability
from service.store.models import AlertKind, Booking, BookingState, Requester, Run, RunState
from tests.support.cells import EXAMPLE

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
CONFIG = SchedulerConfig()
DUR = durations(DEFAULT_SECONDS_PER_CONTACT, CONFIG)
HORIZON_END = T0 + timedelta(hours=8)
SCHEDULER = Request(Requester.SCHEDULER, "scheduler", "booked check")


def at(minutes: float) -> datetime:
    return T0 + timedelta(minutes=minutes)


@dataclass
class Clock:
    """The wall clock of a test: moves only when told."""

    now: datetime = T0

    def __call__(self) -> datetime:
        return self.now


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def store(database_url: str, clock: Clock, tmp_path: Path) -> Iterator[Store]:
    with open_store(database_url, environ={}, config={}, clock=clock) as opened:
        config = tmp_path / "arm.toml"
        config.write_text("[check]\ncontacts = 6\n", encoding="utf-8")
        robot_add(opened, "arm", setup=EXAMPLE, driver="sim", who="ana", config_path=config)
        yield opened


def plan(jobs: list[tuple[str, float, float]], start: float = 0, end: float = 480) -> Plan:
    return Plan(
        robot="arm",
        horizon_start=at(start),
        horizon_end=at(end),
        jobs=tuple(Job(id=j, start=at(s), end=at(e)) for j, s, e in jobs),
    )


def store_plan(store: Store, clock: Clock, p: Plan) -> None:
    with store.sessions.begin() as session:
        schedule.store_plan(session, p, clock=clock)


def windows(store: Store, since: datetime) -> list[tuple[datetime, datetime]]:
    with store.sessions() as session:
        return [(w.start, w.end) for w in schedule.windows(session, "arm", since=since)]


def policy(p, now: datetime, end: datetime = HORIZON_END):
    """Return the decision function of a robot whose risk is ``p`` (for rebooking)."""
    state = RobotSchedulingState(exceedance=p, last_check=now, durations=DUR)
    return lambda found: decide(now, state, found, [], CONFIG, horizon_end=end)


def ramp(cross_minutes: float):
    return lambda t: min(1.0, CONFIG.risk * (t - T0).total_seconds() / (cross_minutes * 60.0))


def test_a_newer_plan_replaces_the_older_from_its_horizon_start(store: Store, clock: Clock):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 120, 180), ("C", 300, 360)]))
    assert windows(store, T0) == [(at(60), at(120)), (at(180), at(300)), (at(360), at(480))]
    store_plan(store, clock, plan([("D", 200, 240)], start=150, end=600))
    with store.sessions() as session:
        assert [j.job for j in traceability.jobs(session, "arm")] == ["A", "B", "D"]
    # B (kept: it started before 150) runs into the new horizon; C is gone.
    assert windows(store, T0) == [(at(60), at(120)), (at(180), at(200)), (at(240), at(600))]
    assert windows(store, at(250)) == [(at(240), at(600))]


def test_a_booked_calibration_moves_when_the_plan_changes(store: Store, clock: Clock):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 90, 200), ("C", 230, 480)]))
    p = ramp(260)
    with store.sessions.begin() as session:
        found = schedule.windows(session, "arm", since=clock())
        first = schedule.book(session, "arm", policy(p, clock())(found), clock=clock)
    assert first is not None and first.kind == "calibration" and first.start == at(200)
    # The cell controller fills most of that window: the calibration moves to the
    # last one before the crossing that still holds it.
    store_plan(store, clock, plan([("B2", 200, 228), ("C", 230, 480)], start=195, end=480))
    with store.sessions.begin() as session:
        moved = schedule.rebook_on_plan_change(
            session, "arm", policy(p, clock()), stop_s=CONFIG.stop_s, clock=clock
        )
        states = session.scalars(select(Booking.state).order_by(Booking.id)).all()
    assert moved is not None and moved.id != first.id and moved.start == at(60)
    assert states == [BookingState.MOVED, BookingState.BOOKED]


def test_a_booking_the_shrunk_window_still_holds_stays_with_a_new_deadline(
    store: Store, clock: Clock
):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 120, 480)]))
    with store.sessions.begin() as session:
        found = schedule.windows(session, "arm", since=clock())
        first = schedule.book(session, "arm", policy(ramp(150), clock())(found), clock=clock)
    assert first is not None and first.start == at(60)
    store_plan(store, clock, plan([("B", 80, 480)], start=70, end=480))
    with store.sessions.begin() as session:
        kept = schedule.rebook_on_plan_change(
            session, "arm", policy(ramp(150), clock()), stop_s=CONFIG.stop_s, clock=clock
        )
    assert kept is not None and kept.id == first.id
    assert kept.deadline == at(80) - timedelta(seconds=CONFIG.stop_s)


def test_an_alert_is_raised_when_no_window_fits_and_cleared_when_one_does(
    store: Store, clock: Clock
):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 62, 480)]))  # a 2 min gap only
    for _ in range(2):  # deciding again keeps one standing alert
        with store.sessions.begin() as session:
            found = schedule.windows(session, "arm", since=clock())
            booked = schedule.book(session, "arm", policy(ramp(200), clock())(found), clock=clock)
        assert booked is None
    with store.sessions() as session:
        standing = schedule.alerts(session, "arm")
    assert [a.kind for a in standing] == [AlertKind.NO_WINDOW]
    assert "no idle window holds a calibration" in standing[0].reason
    store_plan(store, clock, plan([("B", 100, 480)], start=62, end=480))
    with store.sessions.begin() as session:
        schedule.rebook_on_plan_change(
            session, "arm", policy(ramp(200), clock()), stop_s=CONFIG.stop_s, clock=clock
        )
    with store.sessions() as session:
        assert schedule.alerts(session, "arm") == []
        assert len(schedule.alerts(session, "arm", standing=False)) == 1


def test_a_forced_request_is_read_from_the_planned_run_and_takes_the_next_window_that_fits(
    store: Store, clock: Clock
):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 62, 100), ("C", 130, 480)]))
    forced = robot_force(store, "arm", reason="new tool", who="ana")
    with store.sessions.begin() as session:
        requests = schedule.forced_requests(session, "arm")
        found = schedule.windows(session, "arm", since=clock())
        state = RobotSchedulingState(exceedance=lambda t: 0.0, last_check=None, durations=DUR)
        booked = schedule.book(
            session, "arm", decide(clock(), state, found, requests, CONFIG), clock=clock
        )
    assert [r.run_id for r in requests] == [forced.id]
    assert requests[0].at_once  # an operator's: from the window's start
    assert booked is not None and booked.request_run_id == forced.id
    assert booked.window.start == at(100) and booked.kind == "calibration"


def test_jobs_carry_their_version_and_bound_and_the_suspect_ones_are_listed(
    store: Store, clock: Clock
):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 90, 150), ("C", 200, 260)]))
    with store.sessions.begin() as session:
        robot_id = registry.robot_row(session, "arm").id
        history.add_estimates(session, robot_id, [(at(-1), 1e-4, 2e-5, {})], 1)
        first = traceability.record_job_start(session, "arm", "A", at=at(0))
        traceability.record_job_start(session, "arm", "B", at=at(90), error_bound_m=6e-4)
        traceability.record_job_start(session, "arm", "C", at=at(200), error_bound_m=1e-4)
        listed = traceability.suspect_jobs(session, "arm", threshold_m=5e-4)
    assert first.version == 0 and first.error_bound_m == pytest.approx(1.4e-4)
    assert [(j.job, "error bound" in (j.suspect or "")) for j in listed] == [("B", True)]


def test_a_knock_makes_the_jobs_since_the_check_before_it_suspect(store: Store, clock: Clock):
    store_plan(store, clock, plan([("A", 0, 60), ("B", 90, 150), ("C", 200, 260)]))
    clock.now = at(70)
    store.operations.run_check("arm", request=SCHEDULER)  # ends at 06:70: before B
    with store.sessions.begin() as session:
        for job, start in (("A", 0), ("B", 90), ("C", 200)):
            traceability.record_job_start(session, "arm", job, at=at(start), error_bound_m=1e-4)
        schedule.raise_alert(session, "arm", AlertKind.KNOCK, "knock suspected", at=at(170))
        listed = traceability.suspect_jobs(session, "arm", threshold_m=5e-4)
    assert [j.job for j in listed] == ["B"]
    assert "knock detected" in (listed[0].suspect or "")


def test_an_overrunning_run_is_stopped_before_the_job(store: Store, clock: Clock):
    guard = DeadlineGuard(clock)

    def hook(phase: str) -> None:
        if phase.startswith("probing: contact"):
            clock.now += timedelta(seconds=5)  # the wall clock a contact takes
        guard(phase)

    operations = Operations(store.engine, clock=clock, phase_hook=hook)
    job_start = T0 + timedelta(seconds=12 + CONFIG.stop_s)  # a 6-contact check needs ~60 s
    guard.arm(job_start - timedelta(seconds=CONFIG.stop_s), "J1043")
    with pytest.raises(DeadlineReached, match="stopped before job J1043"):
        operations.run_check("arm", request=SCHEDULER)
    with store.sessions() as session:
        run = session.scalars(select(Run)).one()
        measured = schedule.measured_runs(session, "arm")
    assert "stopped before job J1043" in (run.state_reason or "")
    assert run.ended_at is not None and run.ended_at < job_start
    assert run.state != RunState.SUCCEEDED
    assert measured == []  # a stopped run does not measure the time per contact


def test_a_stopped_run_is_marked_aborted(store: Store, clock: Clock):
    guard = DeadlineGuard(clock)
    operations = Operations(store.engine, clock=clock, phase_hook=guard)
    guard.arm(clock(), "J1043")
    with pytest.raises(DeadlineReached):
        operations.run_check("arm", request=SCHEDULER)
    with store.sessions() as session:
        assert session.scalars(select(Run.state)).one() == RunState.ABORTED


def test_the_time_per_contact_comes_from_the_runs_that_ended(store: Store, clock: Clock):
    outcome = store.operations.run_check("arm", request=SCHEDULER)
    with store.sessions() as session:
        measured = schedule.measured_runs(session, "arm")
        last = schedule.last_check(session, "arm")
    assert measured == [(pytest.approx(outcome.cell_time_s), 6)]
    assert last == T0


def test_the_plan_command_stores_a_file_and_refuses_a_bad_one_naming_the_job(
    store: Store, clock: Clock, tmp_path: Path
):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan([("J1042", 0, 45)]).to_json()), encoding="utf-8")
    stored = robot_plan(store, "arm", path)
    assert [(w.start, w.end, w.after_job) for w in stored.windows] == [(at(45), at(480), "J1042")]
    assert [j.job for j in robot_jobs(store, "arm")] == ["J1042"]
    bad = plan([("J1042", 0, 45)]).to_json()
    bad["jobs"][0]["start"] = "2026-12-14T06:00:00"  # type: ignore[index]
    path.write_text(json.dumps(bad), encoding="utf-8")
    with pytest.raises(InputError, match=r"job 'J1042'\.start .* has no zone"):
        robot_plan(store, "arm", path)
    with pytest.raises(InputError, match="threshold"):
        robot_jobs(store, "arm", suspect=True)
    assert robot_jobs(store, "arm", suspect=True, threshold_m=5e-4) == []


def test_the_knock_history_counts_the_knock_alerts_since_the_robot_was_added(
    store: Store, clock: Clock
):
    with store.sessions.begin() as session:
        added = registry.robot_row(session, "arm").created_at
        assert schedule.knock_history(session, "arm") == (0, added)
        schedule.raise_alert(session, "arm", AlertKind.KNOCK, "run 3: a knock", at=clock())
        schedule.raise_alert(session, "arm", AlertKind.NO_WINDOW, "no window", at=clock())
        schedule.raise_alert(session, "arm", AlertKind.KNOCK, "run 9: a knock", at=clock())
        schedule.clear_alerts(session, "arm", AlertKind.KNOCK, at=clock())
        # Cleared or not, a knock happened: both count; other alerts do not.
        assert schedule.knock_history(session, "arm") == (2, added)


def test_the_knock_exposure_is_the_time_the_stored_plans_cover(store: Store, clock: Clock):
    with store.sessions() as session:
        wall = plan_exposure(session, "arm")
        assert wall(T0, at(60)) == 3600.0  # no plan yet: wall time
    store_plan(store, clock, plan([("A", 0, 60), ("B", 120, 180)], end=480))
    store_plan(store, clock, plan([("C", 1440, 1500)], start=1440, end=1920))  # the next day
    with store.sessions() as session:
        exposure = plan_exposure(session, "arm")
    assert exposure(T0, at(1920)) == 16 * 3600.0  # the two 8 h plans; the night not counted
    assert exposure(at(-60), T0) == 3600.0  # before the first plan: wall time
    assert exposure(at(1920), at(1980)) == 3600.0  # after the last: wall time
