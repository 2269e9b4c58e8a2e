"""Rule 5 of the policy: a check right after a job when a knock in it is likely enough.

A knock in a job is found only by the next measurement; the check in the
window right after the job makes that the first window after it. The rule
applies only when the other rules start nothing now, only once a window
(not when a check or calibration ended since the window began), only after
a job (not in a cold window) and only when the knock probability since the
last check is at least ``check_band x risk``.
"""

from __future__ import annotations

from datetime import datetime, timedelta

from service.scheduling.decision import ForcedRequest, RobotSchedulingState
from service.scheduling.plan import Window
from service.scheduling.policy import decide
from tests.support.scheduling import CONFIG, DUR, at

BAND = CONFIG.check_band * CONFIG.risk  # 1.25 % at the defaults


def windows(*spans: tuple[float, float, str | None]) -> list[Window]:
    return [Window(start=at(s), end=at(e), after_job=a) for s, e, a in spans]


LAST_CHECK = at(0)


def calm(p_knock: float | None, last_check: datetime | None = LAST_CHECK) -> RobotSchedulingState:
    """A state whose drift risk is nil; the knock probability since the last check is fixed."""
    return RobotSchedulingState(
        exceedance=lambda t: 0.0,
        last_check=last_check,
        durations=DUR,
        knock_since=None if p_knock is None else (lambda t: p_knock),
    )


def test_a_check_comes_in_the_window_right_after_a_job_when_a_knock_is_likely_enough():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    decision = decide(at(60), calm(2 * BAND), plan, [], CONFIG)
    assert decision.action == "check" and decision.window == plan[0]
    assert decision.start == at(60) and decision.duration == DUR.check
    assert "job J1" in decision.reason and "P(knock since)" in decision.reason


def test_below_the_band_no_check_comes_for_a_knock():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    assert decide(at(60), calm(0.5 * BAND), plan, [], CONFIG).action == "idle"


def test_a_window_already_checked_in_gets_no_second_check():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    decision = decide(at(63), calm(2 * BAND, last_check=at(62)), plan, [], CONFIG)
    assert decision.action == "idle"


def test_a_cold_window_has_no_job_before_it_to_check_for():
    plan = windows((60, 75, None), (200, 480, "J2"))
    assert decide(at(60), calm(2 * BAND), plan, [], CONFIG).action == "idle"


def test_without_a_knock_hazard_the_rule_does_nothing():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    assert decide(at(60), calm(None), plan, [], CONFIG).action == "idle"


def test_a_window_too_short_for_a_check_gets_none():
    plan = windows((60, 61, "J1"), (200, 480, "J2"))  # a check needs about 1.5 min
    assert decide(at(60), calm(2 * BAND), plan, [], CONFIG).action == "idle"


def test_before_the_window_nothing_starts_the_window_start_decides():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    assert decide(at(30), calm(2 * BAND), plan, [], CONFIG).action == "idle"


def test_a_forced_request_comes_before_the_check_for_a_knock():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    request = ForcedRequest(kind="calibration", created_at=at(50), reason="operator")
    decision = decide(at(60), calm(2 * BAND), plan, [request], CONFIG)
    assert decision.action == "calibrate" and "operator" in decision.reason


def test_a_calibration_that_starts_now_is_not_delayed_by_the_check():
    plan = windows((60, 75, "J1"), (200, 480, "J2"))
    risky = RobotSchedulingState(
        exceedance=lambda t: 0.0 if t < at(100) else 0.5,  # crossing in the next job
        last_check=at(0),
        durations=DUR,
        knock_since=lambda t: 2 * BAND,
    )
    decision = decide(at(60), risky, plan, [], CONFIG)
    assert decision.action == "calibrate" and decision.start == at(60)


def test_the_check_fits_before_a_run_booked_later_in_the_same_window_or_is_left_out():
    # a cold window with a job before (after_job set) but the booking late in it:
    # a calibration in a cold window goes as late as it fits; warm ones start at once,
    # so a booking later in the window is a settling check at a later moment.
    plan = windows((60, 100, "J1"), (300, 480, "J2"))

    def settling(last_check: float, knock: float | None) -> RobotSchedulingState:
        return RobotSchedulingState(
            exceedance=lambda t: 0.0 if t < at(200) else 0.5,
            last_check=at(last_check),  # recheck_after (10 min) holds a settling check back
            durations=DUR,
            exceedance_after_check=lambda _t, t: 0.0,
            knock_since=None if knock is None else (lambda t: knock),
        )

    booked = decide(at(60), settling(55, None), plan, [], CONFIG)
    assert booked.action == "check" and booked.start == at(65) and "settles" in booked.reason
    decision = decide(at(60), settling(55, 2 * BAND), plan, [], CONFIG)
    # the knock check (from 60, DUR.check) ends before the settling check's start (65)
    assert DUR.check < timedelta(minutes=5)
    assert decision.action == "check" and decision.start == at(60)
    assert "job J1" in decision.reason
    # a settling check from 61 leaves no room for one before it: the booking stands
    tight = decide(at(60), settling(51, 2 * BAND), plan, [], CONFIG)
    assert tight.start == at(61) and "settles" in tight.reason
