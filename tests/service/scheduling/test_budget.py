"""A robot's cell-time budget: what it counts, and how the policy keeps to it.

The budget's arithmetic (:mod:`service.scheduling.budget`) on hand-made runs; the
policy's rule 7 (:func:`service.scheduling.policy.decide`) with a frozen clock: a
calibration moves to where the budget holds it, a check that would leave no
calibration's worth is dropped, a person's request is outside the budget and
the monitor's is not; the daemon reads the budget from the service config and
the store (a real SQLite file, the emulated arm).
"""

from __future__ import annotations

from dataclasses import replace
from datetime import timedelta

import pytest
from sqlalchemy import select

import service.daemon.loop as daemon_module
from calibration.errors import InputError
from service.commands.robot import robot_add, robot_force
from service.commands.schedule import robot_plan
from service.config.settings import ServiceConfig
from service.daemon.loop import Daemon
from service.runs.context import open_store
from service.scheduling.budget import Budget, replay, typical
from service.scheduling.decision import ForcedRequest, RobotSchedulingState
from service.scheduling.durations import Durations
from service.scheduling.plan import Window
from service.scheduling.policy import decide, due_risk
from service.store import schedule
from service.store.models import Run
from tests.service.store.test_daemon import T0 as SHIFT_START
from tests.service.store.test_daemon import Clock, _plan
from tests.support.cells import EXAMPLE
from tests.support.scheduling import CONFIG, DUR, at

MIN = timedelta(minutes=1)
EXPECTED = Durations(check=timedelta(seconds=40), calibration=timedelta(seconds=150))


def budget(level_s: float, *, share: float = 0.01, cap_s: float = 600, jobs=()) -> Budget:
    """Return a budget at minute 0 holding ``level_s``; ``jobs`` (start, end minutes) earn."""
    return Budget(
        share=share,
        cap=timedelta(seconds=cap_s),
        level=timedelta(seconds=level_s),
        at=at(0),
        jobs=[(at(a), at(b)) for a, b in jobs],
        expected=EXPECTED,
    )


# -- the arithmetic -----------------------------------------------------------
def test_jobs_earn_their_share_runs_spend_their_time_and_the_cap_holds():
    jobs = [(at(0), at(100)), (at(200), at(300))]  # 100 min each: 60 s each at 1 %
    level = lambda until, runs=(), start_s=0.0: replay(  # noqa: E731
        0.01,
        timedelta(seconds=100),
        start=at(0),
        level=timedelta(seconds=start_s),
        jobs=jobs,
        runs=[(at(m), timedelta(seconds=s)) for m, s in runs],
        until=at(until),
    ).total_seconds()
    assert level(50) == pytest.approx(30.0)  # half a job
    assert level(150) == pytest.approx(60.0)  # no job, nothing earned
    assert level(300) == pytest.approx(100.0)  # 120 earned, capped at 100
    assert level(300, runs=[(150, 50)]) == pytest.approx(70.0)  # 60 - 50 + 60
    assert level(300, runs=[(50, 80)]) == pytest.approx(40.0)  # 30 - 80 + 30 + 60 (below 0)
    assert level(300, runs=[(400, 80)]) == pytest.approx(100.0)  # after until: not yet spent
    assert level(0, start_s=500) == pytest.approx(100.0)  # a level over the cap is the cap


def test_a_check_needs_a_calibrations_worth_and_a_calibration_its_own():
    b = budget(160)
    assert b.holds("calibration", at(0))  # 150 <= 160
    assert not b.holds("check", at(0))  # 40 + 150 > 160


def test_the_earliest_moment_is_when_the_jobs_have_earned_what_is_missing():
    b = budget(100, jobs=[(10, 20), (30, 130)])  # 1 %: 0.6 s a job minute
    assert b.earliest("calibration", at(0)) == at(30) + timedelta(seconds=(50 - 6) / 0.01)
    assert b.level_at(at(20)) == timedelta(seconds=106)
    assert b.earliest("calibration", at(200)) == at(200)  # 166 s by then
    assert budget(0, jobs=[(10, 20)]).earliest("calibration", at(0)) is None  # 6 s is all
    assert budget(150).earliest("calibration", at(5)) == at(5)  # it holds already
    assert budget(0, cap_s=100).earliest("calibration", at(0)) is None  # the cap never holds it


@pytest.mark.parametrize(
    ("share", "cap_s", "words"), [(0.0, 60, "share must be in"), (0.01, 0, "cap must be positive")]
)
def test_a_budget_must_have_a_share_and_a_cap(share: float, cap_s: float, words: str):
    with pytest.raises(InputError, match=words):
        budget(0, share=share, cap_s=cap_s)


def test_the_expected_time_is_the_median_of_the_kinds_runs_else_the_estimate():
    runs = [("check", timedelta(seconds=s)) for s in (30, 50, 34)]
    got = typical([*runs, ("calibration", timedelta(seconds=200))], EXPECTED)
    assert got == Durations(check=timedelta(seconds=34), calibration=timedelta(seconds=200))
    assert typical(runs, EXPECTED).calibration == EXPECTED.calibration  # none measured


# -- the policy -----------------------------------------------------------------
# A plan: window W1 [0, 30), job J1, W2 [60, 90) after it, job J2, W3 [120, 200).
WINDOWS = [
    Window(start=at(0), end=at(30), before_job="J1"),
    Window(start=at(60), end=at(90), after_job="J1", before_job="J2"),
    Window(start=at(120), end=at(200), after_job="J2"),
]


def rising(cross_minutes: float):
    """Return p(t): 0 until ``cross_minutes``, then 0.5 (the mean crosses there)."""
    return lambda t: 0.0 if t < at(cross_minutes) else 0.5


def with_budget(p, b: Budget | None) -> RobotSchedulingState:
    return RobotSchedulingState(exceedance=p, last_check=at(-60), durations=DUR, budget=b)


def test_a_calibration_the_budget_holds_is_left_as_the_policy_chose():
    free = decide(at(60), with_budget(rising(100), None), WINDOWS, [], CONFIG)
    capped = decide(at(60), with_budget(rising(100), budget(150)), WINDOWS, [], CONFIG)
    assert free.action == "calibrate" and free.start == at(60)
    assert capped == free


def test_a_calibration_the_budget_does_not_hold_yet_moves_to_where_it_does():
    free = decide(at(60), with_budget(rising(70), None), WINDOWS, [], CONFIG)
    assert free.action == "calibrate" and free.window == WINDOWS[1]
    # 90 s saved of the 150 needed; at 5 % a job minute earns 3 s: 20 job minutes to go.
    b = budget(90, share=0.05, jobs=[(90, 100)])  # 10 of them only
    got = decide(at(60), with_budget(rising(70), b), WINDOWS, [], CONFIG)
    assert got.action == "alert" and "no idle window holds the calibration" in got.reason
    b = budget(90, share=0.05, jobs=[(90, 120)])  # enough at minute 110, in J2: W3
    got = decide(at(60), with_budget(rising(70), b), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[2] and got.start == at(120)
    assert got.deadline == WINDOWS[2].end - timedelta(seconds=CONFIG.stop_s)
    assert "moved to" in got.reason and "budget of 5 % of job time" in got.reason


def test_no_window_within_the_budget_is_an_alert_naming_it():
    b = budget(100)  # and no job earns more
    got = decide(at(0), with_budget(rising(100), b), WINDOWS, [], CONFIG)
    assert got.action == "alert" and got.window is None and got.kind is None
    assert "no idle window holds the calibration within the budget" in got.reason


def test_a_check_that_would_leave_no_calibrations_worth_is_dropped():
    def settle(p: float):  # the risk is uncertainty's: a check brings it to p
        return lambda t_check, t: p

    state = RobotSchedulingState(
        exceedance=rising(100),
        exceedance_after_check=settle(0.0),
        last_check=at(-60),
        durations=DUR,
    )
    free = decide(at(0), state, WINDOWS, [], CONFIG)
    assert free.action == "check"
    roomy = RobotSchedulingState(**{**state.__dict__, "budget": budget(190)})
    got = decide(at(0), roomy, WINDOWS, [], CONFIG)  # 40 + 150 <= 190
    assert (got.action, got.window, got.start) == (free.action, free.window, free.start)
    tight = RobotSchedulingState(**{**state.__dict__, "budget": budget(189)})
    got = decide(at(0), tight, WINDOWS, [], CONFIG)
    assert got.action == "idle" and "would not leave a calibration's worth" in got.reason


def test_the_due_risk_rises_from_the_risk_with_a_full_bucket_to_budget_risk_with_an_empty_one():
    quiet = lambda t: 0.0  # noqa: E731
    risk, empty = CONFIG.risk, CONFIG.budget_risk
    assert due_risk(at(0), with_budget(quiet, None), CONFIG) == risk  # no budget
    assert due_risk(at(0), with_budget(quiet, budget(600)), CONFIG) == risk  # full: cap 600 s
    assert due_risk(at(0), with_budget(quiet, budget(0)), CONFIG) == pytest.approx(empty)
    half = due_risk(at(0), with_budget(quiet, budget(300)), CONFIG)
    assert half == pytest.approx((risk * empty) ** 0.5)  # geometric: 0.158 at 0.05 and 0.5
    refilled = budget(0, share=0.05, jobs=[(0, 200)])  # 3 s a job minute: 300 s by minute 100
    assert due_risk(at(100), with_budget(quiet, refilled), CONFIG) == pytest.approx(half)
    flat = replace(CONFIG, budget_risk=risk)  # as before the budget raised it
    assert due_risk(at(0), with_budget(quiet, budget(0)), flat) == risk
    low = replace(CONFIG, budget_risk=0.01)  # below the risk: never lowers it
    assert due_risk(at(0), with_budget(quiet, budget(0)), low) == risk


def test_a_budget_running_low_calibrates_a_likely_crossing_and_not_a_possible_one():
    def flat(p: float):  # the probability reaches p from minute 100 on
        return lambda t: 0.0 if t < at(100) else p

    possible, likely = flat(0.2), flat(0.6)
    full, low = budget(600), budget(160)  # 160 of 600 s: due at 0.05^0.27 x 0.5^0.73 = 0.271
    got = decide(at(60), with_budget(possible, full), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[1]  # 0.2 > 0.05
    got = decide(at(60), with_budget(possible, low), WINDOWS, [], CONFIG)  # checked 2 h ago
    assert got.action == "idle", got.reason
    assert "not over 0.271 (risk 0.05, raised with the budget's bucket 27 % full)" in got.reason
    got = decide(at(60), with_budget(likely, low), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[1]  # 0.6 > 0.27
    free = decide(at(60), with_budget(possible, None), WINDOWS, [], CONFIG)
    assert free.action == "calibrate"  # without a budget: at the risk


def test_a_persons_request_is_outside_the_budget_and_the_monitors_is_not():
    spent = budget(100)
    person = ForcedRequest(kind="calibration", created_at=at(-1), run_id=7)
    monitor = ForcedRequest(kind="calibration", created_at=at(-1), run_id=8, at_once=False)
    quiet = with_budget(lambda t: 0.0, spent)
    asked = decide(at(0), quiet, WINDOWS, [person], CONFIG)
    assert asked.action == "calibrate" and asked.start == at(0) and asked.run_id == 7
    flagged = decide(at(0), quiet, WINDOWS, [monitor], CONFIG)
    assert flagged.action == "alert" and flagged.run_id == 8
    assert "within the budget" in flagged.reason


# -- the daemon -------------------------------------------------------------------
def test_the_daemon_keeps_its_own_calibration_within_the_budget_but_serves_an_operator(tmp_path):
    clock = Clock()
    config = tmp_path / "robot.toml"
    config.write_text("[calibration]\ncontacts = 24\n", encoding="utf-8")
    capped = {"budget_percent": 1, "budget_cap_min": 1}  # 60 s: no calibration fits
    service = ServiceConfig.from_dict({"robots": {"cell1": capped}}, "z.toml")
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="ana", config_path=config)
        robot_plan(store, "cell1", _plan(tmp_path, [("J1", 120, 180)]))
        daemon = Daemon(store, service, clock=clock)
        (first,) = daemon.tick()  # never measured: a calibration, but 60 s holds none
        assert first.action == "alert" and "within the budget" in first.reason
        with store.sessions() as session:
            assert session.scalars(select(Run)).all() == []
            (alert,) = schedule.alerts(session, "cell1")
        assert "budget of 1 % of job time (cap 1.0 min): 1.0 min saved" in alert.reason
        robot_force(store, "cell1", reason="after maintenance", who="ana")
        clock.now = SHIFT_START + timedelta(minutes=1)
        (second,) = daemon.tick()  # the operator's: outside the budget
        assert second.action == "calibrate" and second.run_id is not None
        with store.sessions() as session:
            asked, served = session.scalars(select(Run).order_by(Run.id)).all()
            assert (asked.requested_by, asked.state) == ("operator", "succeeded")
            assert asked.state_reason == f"served by run {served.id}"
            assert (served.requested_by, served.serves_run_id) == ("scheduler", asked.id)
            # The operator's run is not the service's own: nothing of the budget is spent.
            spent = schedule.spent_runs(session, "cell1", since=SHIFT_START, now=clock.now)
            assert spent == []
            (times,) = schedule.recent_robot_times(session, "cell1")
            # (the test's clock stands still during the run: its robot time is 0 here)
            assert times == ("calibration", served.ended_at - served.started_at)
            # A run of its own is counted, a run still going until now.
            own = dict(
                robot_id=served.robot_id,
                kind="check",
                requested_by="scheduler",
                requester="t",
                reason="t",
                created_at=at(1),
            )
            session.add(Run(**own, state="succeeded", started_at=at(2), ended_at=at(3)))
            session.add(Run(**own, state="running", started_at=at(4)))
            monitor = Run(**own, state="succeeded")  # the monitor's request, served
            session.add(monitor)
            session.flush()
            session.add(
                Run(
                    **own,
                    state="succeeded",
                    started_at=at(5),
                    ended_at=at(5.5),
                    serves_run_id=monitor.id,
                )
            )
            session.flush()
            spent = schedule.spent_runs(session, "cell1", since=at(0), now=at(6))
        assert sorted(spent) == [(at(2), MIN), (at(4), 2 * MIN), (at(5), MIN / 2)]


def test_the_daemon_judges_with_the_configs_budget_risk(tmp_path, monkeypatch):
    seen: list[tuple[float, float, float]] = []
    real = daemon_module.decide

    def spy(now, state, windows, requests, config, **kw):  # observes, decides as the real one
        seen.append((config.risk, config.budget_risk, due_risk(now, state, config)))
        return real(now, state, windows, requests, config, **kw)

    monkeypatch.setattr(daemon_module, "decide", spy)
    clock = Clock()
    own = {"budget_percent": 1, "budget_cap_min": 1, "risk": 0.1, "budget_risk": 0.3}
    service = ServiceConfig.from_dict({"robots": {"cell1": own}}, "z.toml")
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="ana")
        robot_plan(store, "cell1", _plan(tmp_path, [("J1", 120, 180)]))
        Daemon(store, service, clock=clock).tick()
    ((risk, budget_risk, due),) = seen
    assert (risk, budget_risk) == (0.1, 0.3)
    assert due == pytest.approx(0.1)  # a full bucket (the week replayed from full): the risk
