"""A scarce budget's one calibration, placed where it keeps the most production in tolerance.

:mod:`service.scheduling.placement` and rule 7 of :func:`service.scheduling.policy.decide`
with a frozen clock and hand-made curves, whose expected out-of-tolerance
job times are worked out in the comments (the grid's steps are 10 min).
"""

from __future__ import annotations

from datetime import timedelta

import pytest

from service.scheduling.budget import Budget
from service.scheduling.decision import RobotSchedulingState
from service.scheduling.placement import best_calibration, job_spans
from service.scheduling.plan import Window
from service.scheduling.policy import decide
from tests.service.scheduling.test_budget import budget
from tests.support.scheduling import CONFIG, DUR, at

# W1 [0, 30) before J1 (cold), J1 [30, 150), W2 [150, 180) after it (warm), J2 [180, 200),
# W3 [200, 260) after J2 (warm): 140 min of jobs to the horizon, the last window's end.
WINDOWS = [
    Window(start=at(0), end=at(30), before_job="J1"),
    Window(start=at(150), end=at(180), after_job="J1", before_job="J2"),
    Window(start=at(200), end=at(260), after_job="J2"),
]
HORIZON = at(260)


def state(p, p_calibrated, b: Budget | None) -> RobotSchedulingState:
    return RobotSchedulingState(
        exceedance=p,
        exceedance_after_calibration=p_calibrated,
        last_check=at(-60),
        durations=DUR,
        budget=b,
    )


def low_then_crossing(t):
    """4 % (under the risk) until minute 190 in J2, then over: 1."""
    return 0.04 if t < at(190) else 1.0


def calibrated(t_end, t):
    return 0.0  # a calibration keeps the robot in tolerance to the horizon


def test_the_job_time_is_what_lies_between_the_windows_from_now_to_the_horizon():
    assert job_spans(WINDOWS, at(0), HORIZON) == [(at(30), at(150)), (at(180), at(200))]
    assert job_spans(WINDOWS, at(40), HORIZON) == [(at(40), at(150)), (at(180), at(200))]
    assert job_spans(WINDOWS, at(160), at(300)) == [(at(180), at(200)), (at(260), at(300))]
    assert job_spans(WINDOWS[1:], at(100), at(190)) == [(at(100), at(150)), (at(180), at(190))]


def test_a_scarce_budget_buys_its_calibration_where_it_keeps_the_most_in_tolerance():
    # Without a budget, the calibration goes to the last warm window that ends before the
    # crossing: W2, at once.
    free = decide(at(0), state(low_then_crossing, calibrated, None), WINDOWS, [], CONFIG)
    assert free.action == "calibrate" and free.window == WINDOWS[1] and free.start == at(150)
    # Expected out-of-tolerance job time: none 0.04 x 130 + 10 = 15.2 min; in W1 0; in W2
    # 0.04 x 120 = 4.8 (J1 is before it); in W3 15.2. W1 wins, as late as it fits (cold).
    scarce = budget(200)  # 200 s saved, no job earns more: one calibration of 150 s
    got = decide(at(0), state(low_then_crossing, calibrated, scarce), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[0]
    latest = WINDOWS[0].end - timedelta(seconds=CONFIG.stop_s) - DUR.calibration
    assert got.start == latest - CONFIG.late_slack and got.duration == DUR.calibration
    assert got.deadline == WINDOWS[0].end - timedelta(seconds=CONFIG.stop_s)
    assert "holds one calibration to" in got.reason and "15.2 min of job time" in got.reason
    assert "0.0 min with it from" in got.reason
    placed = best_calibration(
        at(0), state(low_then_crossing, calibrated, scarce), [], WINDOWS, CONFIG, HORIZON
    )
    assert placed.slot is None and placed.candidates == 0  # no slot offered, none placed
    assert placed.none == timedelta(minutes=15.2)


def test_a_budget_that_holds_two_calibrations_leaves_the_risk_rule_its_window():
    roomy = budget(300)  # two calibrations' worth: not scarce
    got = decide(at(0), state(low_then_crossing, calibrated, roomy), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[1] and got.start == at(150)
    earning = budget(200, share=0.05, jobs=[(30, 150)])  # 360 s earned in J1: not scarce
    assert not earning.scarce(HORIZON) and budget(200).scarce(HORIZON)
    got = decide(at(0), state(low_then_crossing, calibrated, earning), WINDOWS, [], CONFIG)
    assert got.window == WINDOWS[1]


def test_the_placement_starts_no_earlier_than_the_budget_holds_it():
    # 100 s saved, 0.6 s a job minute at 1 %: 150 s from minute 30 + 50 / 0.6 = 113.3, in
    # J1; so W2 at its start is the first window within the budget (a cost of 4.8 min).
    b = budget(100, jobs=[(30, 150)])
    assert b.scarce(HORIZON)  # 100 + 72 = 172 s by the horizon
    got = decide(at(0), state(low_then_crossing, calibrated, b), WINDOWS, [], CONFIG)
    assert got.action == "calibrate" and got.window == WINDOWS[1] and got.start == at(150)
    assert "4.8 min with it" in got.reason


def test_a_calibration_worth_less_than_its_robot_time_is_not_bought():
    def crossing_when_idle(t):  # 0.2 % in the jobs; over the threshold only in W3, from 250
        return 0.002 if t < at(250) else 1.0

    # The risk rule calibrates (the probability at the horizon is 1) in W3; the job time at
    # risk is 0.002 x 140 = 0.28 min, less than a calibration's 150 s: the robot saves it.
    free = decide(at(0), state(crossing_when_idle, calibrated, None), WINDOWS, [], CONFIG)
    assert free.action == "calibrate" and free.window == WINDOWS[2]
    got = decide(at(0), state(crossing_when_idle, calibrated, budget(200)), WINDOWS, [], CONFIG)
    assert got.action == "idle" and got.kind is None
    assert "0.3 min of job time out of tolerance without it" in got.reason
    assert "lowers that by more than its robot time" in got.reason


def test_no_window_within_a_scarce_budget_is_the_budgets_alert_as_before():
    got = decide(at(0), state(low_then_crossing, calibrated, budget(100)), WINDOWS, [], CONFIG)
    assert got.action == "alert" and got.window is None
    assert "no idle window holds the calibration within the budget" in got.reason


def test_under_the_risk_a_scarce_budget_changes_nothing():
    def quiet(t):
        return 0.01  # under the risk at the horizon

    free = decide(at(0), state(quiet, calibrated, None), WINDOWS, [], CONFIG)
    got = decide(at(0), state(quiet, calibrated, budget(200)), WINDOWS, [], CONFIG)
    assert got.action == free.action == "idle"


def test_the_placement_needs_a_budget_and_the_curve_after_a_calibration():
    with pytest.raises(ValueError, match="needs a budget"):
        best_calibration(
            at(0), state(low_then_crossing, None, budget(200)), [], WINDOWS, CONFIG, HORIZON
        )
