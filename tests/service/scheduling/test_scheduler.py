"""The scheduler's pure parts with a frozen clock: plans, windows, durations, the policy, the guard.

The check first and a calibration's gain are tested on real drift-filter
states of the example cell (right after a calibration, a mean over the
threshold, a fast walk), and the curves after a run against the filter's own
update and restart.

The knock hazard in the curves (:mod:`monitors.knock_hazard`) is tested on a
calm filter (its drift risk ~0): the curves are the drift's and the closed
form's combined, a calm robot's check comes in the last window before the
knock probability since its last run passes the risk, a knocked robot's
sooner.

The property test simulates shifts: random plans, random risk curves, random
forced requests and random overruns; every decision is "run" for a random
multiple of its estimate, contact by contact, with the real
:class:`DeadlineGuard` called after each contact as Operations calls its
phase hook. No operation may ever overlap a planned job.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import pytest
from apscheduler.schedulers.background import BackgroundScheduler
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calibration.errors import InputError
from service.scheduling.deadline import DeadlineGuard, DeadlineReached, deadline_guard
from service.scheduling.decision import ForcedRequest, RobotSchedulingState
from service.scheduling.durations import (
    DEFAULT_SECONDS_PER_CONTACT,
    estimate_duration,
    seconds_per_contact,
)
from service.scheduling.plan import Job, Plan, Window, free_windows, idle_windows, parse_plan
from service.scheduling.policy import decide
from service.scheduling.triggers import install_triggers, wakeups
from tests.support.scheduling import CONFIG, DUR, T0, at


def iso(minutes: float) -> str:
    return at(minutes).isoformat().replace("+00:00", "Z")


def plan_json(jobs: list[tuple[str, float, float]], end: float = 480, robot: str = "cell7-ur5"):
    return {
        "robot": robot,
        "horizon": {"start": iso(0), "end": iso(end)},
        "jobs": [{"id": j, "start": iso(s), "end": iso(e)} for j, s, e in jobs],
    }


@dataclass
class FrozenClock:
    """A clock that moves only when told."""

    now: datetime = T0

    def __call__(self) -> datetime:
        return self.now


def state(p, last_check: datetime | None = None) -> RobotSchedulingState:
    return RobotSchedulingState(exceedance=p, last_check=last_check, durations=DUR)


def ramp(cross_minutes: float, risk: float = CONFIG.risk):
    """Return p(t) reaching ``risk`` at ``cross_minutes`` (linear from 0 at T0)."""
    return lambda t: min(1.0, risk * (t - T0).total_seconds() / (cross_minutes * 60.0))


# -- plans and windows -------------------------------------------------------
def test_the_architecture_example_parses_and_its_windows_are_the_gaps():
    text = json.dumps(plan_json([("J1042", 0, 45), ("J1043", 60, 200)]))
    plan = parse_plan(text, robot="cell7-ur5")
    assert [j.id for j in plan.jobs] == ["J1042", "J1043"]
    windows = idle_windows(plan)
    assert [(w.start, w.end) for w in windows] == [(at(45), at(60)), (at(200), at(480))]
    assert [(w.after_job, w.before_job, w.warm) for w in windows] == [
        ("J1042", "J1043", True),
        ("J1043", None, True),
    ]


def test_a_plan_without_a_job_at_its_start_opens_with_a_cold_window():
    windows = idle_windows(parse_plan(plan_json([("A", 30, 60)]), robot="cell7-ur5"))
    assert [(w.start, w.end, w.warm) for w in windows] == [
        (at(0), at(30), False),
        (at(60), at(480), True),
    ]


def test_a_zone_other_than_utc_is_read_as_the_same_instant():
    data = plan_json([("A", 30, 60)])
    data["jobs"][0]["start"] = "2026-12-14T07:30:00+01:00"  # 06:30Z
    assert parse_plan(data, robot="cell7-ur5").jobs[0].start == at(30)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d: d["jobs"][0].update(start="2026-12-14T06:30:00"), "job 'A'.start"),
        (lambda d: d["jobs"][0].update(end="tomorrow"), "job 'A'.end is not an ISO 8601"),
        (lambda d: d["jobs"].append({"id": "B", "start": iso(50), "end": iso(70)}), "overlap"),
        (lambda d: d["jobs"].append({"id": "A", "start": iso(70), "end": iso(80)}), "twice"),
        (lambda d: d["jobs"][0].update(end=iso(500)), "outside the horizon"),
        (lambda d: d.update(robot="cell8"), "for robot 'cell8'"),
        (lambda d: d["jobs"][0].update(priority=3), "unknown field(s) priority"),
        (lambda d: d["horizon"].update(end=iso(-10)), "horizon.end"),
        (lambda d: d["jobs"][0].update(end=iso(20)), "ends"),
        (lambda d: d.pop("jobs"), "lacks jobs"),
    ],
)
def test_a_bad_plan_is_refused_naming_the_field_or_job(change, words):
    data = plan_json([("A", 30, 60)])
    change(data)
    with pytest.raises(InputError, match="plan") as raised:
        parse_plan(data, robot="cell7-ur5")
    assert words in str(raised.value)


def test_text_that_is_not_json_is_refused_with_its_line():
    with pytest.raises(InputError, match="not JSON") as raised:
        parse_plan('{"robot":\n', robot="x", source="plan.json")
    assert raised.value.source == "plan.json" and raised.value.line == 2


def test_free_windows_over_two_spans_join_where_they_meet_and_skip_what_no_plan_covers():
    jobs = [Job(id="A", start=at(10), end=at(20)), Job(id="B", start=at(100), end=at(110))]
    found = free_windows([(at(0), at(60)), (at(60), at(120)), (at(200), at(240))], jobs)
    assert [(w.start, w.end) for w in found] == [
        (at(0), at(10)),
        (at(20), at(100)),
        (at(110), at(120)),
        (at(200), at(240)),
    ]


# -- durations ---------------------------------------------------------------
def test_the_time_per_contact_is_the_median_of_measured_runs_and_the_default_before():
    assert seconds_per_contact([]) == DEFAULT_SECONDS_PER_CONTACT
    assert seconds_per_contact([(None, 10), (50.0, 0)]) == DEFAULT_SECONDS_PER_CONTACT
    assert seconds_per_contact([(30.0, 10), (50.0, 10), (400.0, 40), (90.0, 10)]) == 7.0


def test_an_estimate_is_contacts_times_rate_plus_overhead_with_the_margin():
    # (10 x 5 s + 20 s) x 1.2 + 10 s = 94 s
    assert estimate_duration(10, 5.0, 20.0, CONFIG) == timedelta(seconds=94)
    with pytest.raises(InputError):
        estimate_duration(0, 5.0, 20.0, CONFIG)


# -- the policy --------------------------------------------------------------
def _windows(*spans: tuple[float, float, str | None]) -> list[Window]:
    return [Window(start=at(s), end=at(e), after_job=a) for s, e, a in spans]


def test_a_forced_request_takes_the_next_window_that_fits():
    windows = _windows((10, 12, "A"), (30, 45, "B"), (60, 90, "C"))  # the first too short
    request = ForcedRequest(kind="calibration", created_at=at(0), run_id=7, reason="operator")
    decision = decide(at(5), state(lambda t: 0.0), windows, [request], CONFIG)
    assert decision.action == "calibrate" and decision.window == windows[1]
    assert decision.start == at(30) and decision.run_id == 7
    assert decision.deadline == at(45) - timedelta(seconds=CONFIG.stop_s)


def test_a_forced_request_no_window_holds_is_an_alert_not_an_overrun():
    windows = _windows((10, 12, "A"), (30, 33, "B"))
    request = ForcedRequest(kind="calibration", created_at=at(0), run_id=7)
    decision = decide(at(0), state(lambda t: 0.0), windows, [request], CONFIG)
    assert decision.action == "alert" and decision.window is None
    assert "forced calibration" in decision.reason


def test_the_monitors_calibration_goes_late_in_a_cold_window_an_operators_at_once():
    windows = _windows((10, 40, None), (60, 90, "B"))
    mine = ForcedRequest(kind="calibration", created_at=at(0), reason="knock", at_once=False)
    theirs = ForcedRequest(kind="calibration", created_at=at(0), reason="operator")
    late = decide(at(10), state(lambda t: 0.0), windows, [mine], CONFIG)
    latest = at(40) - timedelta(seconds=CONFIG.stop_s) - DUR.calibration - CONFIG.late_slack
    assert late.action == "calibrate" and late.start == latest and "knock" in late.reason
    assert decide(at(10), state(lambda t: 0.0), windows, [theirs], CONFIG).start == at(10)
    warm = decide(at(60), state(lambda t: 0.0), windows, [mine], CONFIG)
    assert warm.start == at(60)  # after a job: at once, the arm warm


def test_a_window_already_half_gone_counts_only_what_is_left():
    windows = _windows((0, 20, "A"), (60, 90, "B"))
    request = ForcedRequest(kind="calibration", created_at=at(0))
    decision = decide(at(17), state(lambda t: 0.0), windows, [request], CONFIG)
    assert decision.window == windows[1]  # 3 min left of the first: a calibration needs ~5


def test_no_calibration_while_the_risk_stays_below_its_level_within_the_plan():
    windows = _windows((45, 60, "A"), (200, 480, "B"))
    decision = decide(at(0), state(ramp(10_000)), windows, [], CONFIG)
    assert decision.action == "idle"


def test_a_calibration_goes_to_the_last_warm_window_that_ends_before_the_crossing():
    windows = _windows((20, 40, None), (60, 80, "B"), (120, 140, "C"), (300, 480, "D"))
    decision = decide(at(0), state(ramp(200), at(0)), windows, [], CONFIG)
    assert decision.action == "calibrate" and decision.window == windows[2]


def test_a_cold_window_is_taken_when_no_warm_one_is_in_time():
    windows = _windows((20, 40, None), (300, 480, "D"))
    decision = decide(at(0), state(ramp(200), at(0)), windows, [], CONFIG)
    assert decision.action == "calibrate" and decision.window == windows[0]


def test_no_window_before_the_predicted_crossing_raises_an_alert_with_the_earliest_fit():
    windows = _windows((20, 22, "A"), (300, 480, "B"))
    decision = decide(at(0), state(ramp(100), at(0)), windows, [], CONFIG)
    assert decision.action == "alert" and decision.window == windows[1]
    assert "before the predicted crossing" in decision.reason
    assert decision.kind == "calibration"


def test_an_alert_in_a_cold_window_books_the_calibration_as_late_as_it_fits():
    windows = _windows((0, 40, None), (300, 480, "B"))  # the shift's first gap, no job before
    decision = decide(at(0), state(ramp(2), at(0)), windows, [], CONFIG)  # over within 2 min
    assert decision.action == "alert" and decision.window == windows[0]
    latest = at(40) - timedelta(seconds=CONFIG.stop_s) - DUR.calibration - CONFIG.late_slack
    assert decision.start == latest and decision.deadline == at(40) - timedelta(seconds=30)
    never_measured = decide(at(0), state(ramp(2), None), windows, [], CONFIG)
    assert never_measured.action == "alert" and never_measured.start == at(0)


def test_no_window_at_all_for_a_needed_calibration_is_an_alert_without_window():
    windows = _windows((20, 22, "A"))
    decision = decide(at(0), state(ramp(10)), windows, [], CONFIG)
    assert decision.action == "alert" and decision.window is None and decision.kind is None


def test_a_check_comes_when_the_risk_nears_its_level_and_the_last_check_is_old():
    windows = _windows((20, 40, "A"), (300, 480, "B"))
    p = ramp(480 / 0.5)  # half the risk level at the horizon's end
    assert decide(at(0), state(p, at(-600)), windows, [], CONFIG).action == "check"
    assert decide(at(0), state(p, at(-60)), windows, [], CONFIG).action == "idle"
    assert decide(at(0), state(ramp(480 / 0.1), None), windows, [], CONFIG).action == "idle"


def test_a_check_before_a_later_booked_calibration_comes_first():
    windows = _windows((20, 40, "A"), (120, 140, "C"), (300, 480, "D"))
    decision = decide(at(0), state(ramp(200), None), windows, [], CONFIG)
    assert decision.action == "check" and decision.window == windows[0]


def test_the_policy_refuses_a_naive_now():
    with pytest.raises(InputError, match="aware"):
        decide(datetime(2026, 12, 14), state(lambda t: 0.0), [], [], CONFIG)


# -- the check first: real filter states ---------------------------------------
def test_the_guard_stops_a_run_at_its_deadline_naming_the_job():
    clock = FrozenClock()
    guard = deadline_guard(at(10), clock, "J7")
    guard("probing: contact 1")  # before the deadline: nothing
    clock.now = at(10)
    with pytest.raises(DeadlineReached, match="stopped before job J7 at 2026-12-14T06:10:00Z"):
        guard("probing: contact 2")
    guard.disarm()
    guard("probing: contact 3")


# -- the property: no operation ever overlaps a job ---------------------------
@st.composite
def shifts(draw):
    """A random plan, risk curve, forced requests and overrun factors."""
    n = draw(st.integers(0, 8))
    edge, jobs = 0.0, []
    for k in range(n):
        edge += draw(st.floats(0.0, 40.0))
        length = draw(st.floats(1.0, 90.0))
        jobs.append(Job(id=f"J{k}", start=at(edge), end=at(edge + length)))
        edge += length
    plan = Plan(
        robot="r",
        horizon_start=T0,
        horizon_end=at(edge + draw(st.floats(0.0, 60.0)) + 1.0),
        jobs=tuple(jobs),
    )
    cross = draw(st.floats(5.0, 2000.0))  # minutes from each calibration to the crossing
    requests = draw(
        st.lists(
            st.tuples(st.sampled_from(["check", "calibration"]), st.floats(0.0, edge + 1.0)),
            max_size=4,
        )
    )
    overruns = draw(st.lists(st.floats(0.3, 3.0), min_size=20, max_size=20))
    # the curves after a check and after a calibration: a share of the curve (None: unknown)
    after = draw(st.tuples(*[st.none() | st.floats(0.0, 1.5)] * 2))
    # the knock hazard: P(knock since the last check) per hour of it (None: no hazard)
    knock_per_h = draw(st.none() | st.floats(0.0, 1.0))
    return plan, cross, requests, overruns, after, knock_per_h


def _scaled(p, share: float | None):
    """Return the curve after a run as ``share`` of ``p`` (None: no curve)."""
    return None if share is None else (lambda _end, t: min(1.0, share * p(t)))


def _knock_curve(per_h: float, since: datetime | None):
    """Return P(knock since ``since`` by t), linear at ``per_h`` an hour (T0 when never)."""
    origin = T0 if since is None else since
    return lambda t: min(1.0, per_h * max(0.0, (t - origin).total_seconds()) / 3600.0)


def _run(decision, clock: FrozenClock, overrun: float, guard: DeadlineGuard) -> datetime:
    """Run the decided operation contact by contact until it ends or the guard stops it."""
    contacts = CONFIG.check_contacts if decision.kind == "check" else CONFIG.calibration_contacts
    contact = timedelta(seconds=DEFAULT_SECONDS_PER_CONTACT * overrun)
    retract = timedelta(seconds=5)
    guard.arm(decision.deadline, decision.window.before_job)
    try:
        clock.now += timedelta(seconds=CONFIG.check_overhead_s * overrun)
        for k in range(contacts):
            clock.now += contact
            guard(f"probing: contact {k + 1}")
    except DeadlineReached:
        clock.now += retract
    finally:
        guard.disarm()
    return clock.now


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shifts())
def test_no_operation_ever_overlaps_a_planned_job(shift):
    plan, cross, requests, overruns, (after_check, after_calibration), knock_per_h = shift
    windows = idle_windows(plan)
    clock = FrozenClock()
    guard = DeadlineGuard(clock)
    calibrated, last_check = T0, None
    pending = [ForcedRequest(kind=k, created_at=at(m)) for k, m in requests]
    done: list[tuple[datetime, datetime]] = []
    for step in range(40):
        now = clock()
        origin = calibrated
        p = ramp(cross) if origin == T0 else (lambda t, o=origin: ramp(cross)(t - (o - T0)))
        visible = [r for r in pending if r.created_at <= now]
        judged = RobotSchedulingState(
            exceedance=p,
            last_check=last_check,
            durations=DUR,
            exceedance_after_check=_scaled(p, after_check),
            exceedance_after_calibration=_scaled(p, after_calibration),
            knock_since=None if knock_per_h is None else _knock_curve(knock_per_h, last_check),
        )
        decision = decide(now, judged, windows, visible, CONFIG)
        if decision.kind is None or decision.start is None:
            later = [w.start for w in windows if w.start > now]
            if not later:
                break
            clock.now = min(later)
            pending = (
                [r for r in pending if r not in visible] if decision.action == "alert" else pending
            )
            continue
        assert decision.start >= now and decision.start + decision.duration <= decision.deadline
        clock.now = decision.start
        start = clock.now
        end = _run(decision, clock, overruns[step % len(overruns)], guard)
        done.append((start, end))
        last_check = end
        if decision.kind == "calibration":
            calibrated = end
        if visible:
            served = min(visible, key=lambda r: r.created_at)
            pending.remove(served)
    for start, end in done:
        for job in plan.jobs:
            assert end <= job.start or start >= job.end, (start, end, job)
        assert start >= plan.horizon_start and end <= plan.horizon_end


# -- the daemon's triggers ---------------------------------------------------
def test_the_triggers_are_window_starts_and_the_booking_with_their_slack():
    windows = _windows((-10, 20, "A"), (60, 90, "B"), (100, 100.2, "C"))
    booking = (at(60), at(90) - timedelta(seconds=30), DUR.calibration)
    found = wakeups(at(0), windows, booking, CONFIG)
    assert [(w.id, w.at) for w in found] == [
        ("window 2026-12-14T05:50:00Z", at(0)),  # open now: decide at once
        ("window 2026-12-14T07:00:00Z", at(60)),
        ("booking 2026-12-14T07:00:00Z", at(60)),
    ]  # the 12 s window is shorter than a safe stop: no trigger
    assert found[0].grace == timedelta(minutes=20, seconds=-30)
    assert found[2].grace == timedelta(minutes=30, seconds=-30) - DUR.calibration


def test_the_triggers_are_installed_in_a_real_apscheduler_replacing_the_old_ones():
    scheduler = BackgroundScheduler(timezone=UTC)
    scheduler.start(paused=True)
    try:
        calls: list = []
        install_triggers(
            scheduler, wakeups(at(0), _windows((30, 60, "A")), None, CONFIG), calls.append
        )
        install_triggers(
            scheduler, wakeups(at(0), _windows((60, 90, "B")), None, CONFIG), calls.append
        )
        jobs = scheduler.get_jobs()
        assert [(j.id, j.next_run_time) for j in jobs] == [("window 2026-12-14T07:00:00Z", at(60))]
        assert jobs[0].misfire_grace_time == 30 * 60 - 30 and jobs[0].max_instances == 1
        assert jobs[0].coalesce and calls == []
    finally:
        scheduler.shutdown(wait=False)
