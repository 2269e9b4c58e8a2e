"""The autonomy bench's fast emulation is honest: its contacts and calibrations match their models.

Seeded statistical checks. A check's residuals, whitened by the noise
model's variance after removing ``-row . e_true``, are N(0, 1): over 1,000
contacts the mean square is 1 within 4 standard errors (sqrt(2/1000) each).
A calibration's error ``active - true``, whitened by the design covariance,
is N(0, I_6): over 300 calibrations the mean of ``e^T C^-1 e / 6`` is 1
within 4 standard errors (sqrt(2/1800)).
"""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from bench import autonomy
from bench.autonomy import run_robot
from bench.autonomy_emulation import EmulatedRobot, build_cell, random_shift
from bench.autonomy_report import ZERO, matched_budgets, over_streams
from service.scheduling import policy as scheduler
from service.scheduling.budget import SHIFT
from service.scheduling.config import SchedulerConfig

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)


@pytest.fixture(scope="module")
def cell():
    return build_cell(SchedulerConfig())


def test_a_checks_residuals_have_the_noise_models_spread(cell):
    shift = random_shift(0, T0, cell)
    robot = EmulatedRobot(cell, shift, np.random.default_rng(1))
    t = T0 + timedelta(minutes=30)
    e_true = shift.true_at(t) - robot.active
    z = []
    for _ in range(200):
        m = robot.contacts(t)
        z.extend((m.residuals + m.rows @ e_true) / np.sqrt(m.variances))
    assert len(z) == 1000
    assert abs(np.mean(np.square(z)) - 1.0) < 4 * np.sqrt(2 / 1000)
    assert abs(np.mean(z)) < 4 / np.sqrt(1000)


def test_a_calibrations_error_is_drawn_from_the_designs_covariance(cell):
    shift = random_shift(1, T0, cell)
    robot = EmulatedRobot(cell, shift, np.random.default_rng(2))
    inverse = np.linalg.inv(cell.design.covariance)
    whitened = []
    for k in range(300):
        start = T0 + timedelta(seconds=10 * k)
        robot.calibrate(start)
        e = robot.active - shift.true_at(start + robot.duration("calibration"))
        whitened.append(e @ inverse @ e / 6)
    assert abs(np.mean(whitened) - 1.0) < 4 * np.sqrt(2 / 1800)
    assert robot.filt.version_id == robot.version  # the filter restarted at every activation


def test_the_shift_starts_from_its_initial_error_with_the_filter_at_its_start(cell):
    shift = random_shift(2, T0, cell)
    robot = EmulatedRobot(cell, shift, np.random.default_rng(3))
    e = shift.true[0] - robot.active
    np.testing.assert_allclose(e, shift.initial_error, atol=1e-15)
    assert robot.filt.time == shift.start
    error = robot.true_error()
    assert error[0] == pytest.approx(float(np.sqrt(e @ cell.metric @ e)))
    assert shift.in_job.any() and not shift.in_job[0]  # a window at the shift's start


def test_the_next_shift_carries_the_error_without_the_warm_up_and_the_robots_history(cell):
    first = random_shift(3, T0, cell)
    second = random_shift(4, T0 + timedelta(days=1), cell)
    robot = EmulatedRobot(cell, first, np.random.default_rng(4))
    robot.check(T0 + timedelta(minutes=30))
    robot.knocks = 2  # as if two checks had flagged a knock
    filt, last_check, measured = robot.filt, robot.last_check, len(robot.measured)
    end = first.end
    carried = first.true_at(end) - robot.active - first.warmed_at(end)
    robot.next_shift(second)
    e = second.true[0] - robot.active
    np.testing.assert_allclose(e, carried + second.overnight, atol=1e-15)
    assert np.linalg.norm(first.warmed_at(end)) > 0  # the warm-up was there and is gone
    assert robot.filt is filt and robot.filt.time == second.start  # the power cycle
    assert (robot.knocks, robot.last_check, len(robot.measured)) == (2, last_check, measured)
    assert robot.runs == [] and robot.shift is second
    with pytest.raises(ValueError, match="after"):
        robot.next_shift(first)


def test_the_cool_down_over_a_night_is_not_taken_for_a_knock(cell):
    """A robot calibrated warm at a shift's end, cooled over the night: no knock at the next check.

    The next shift starts with the warm-up gone (the emulator's night), and
    the filter is power-cycled. Over 40 seeded robot-nights without a knock
    in between, the first check of the morning (5 min in) is flagged at most
    twice (0.04 expected at the 99.9 % level; the filter's widening at the
    power cycle, by the warm-up's plateau, is what holds it: without it 39 of
    these 40 checks were flagged).
    """
    flagged, nights = 0, 0
    for k in range(60):
        evening = random_shift(2 * k, T0, cell)
        morning = random_shift(2 * k + 1, T0 + timedelta(days=1), cell)
        robot = EmulatedRobot(cell, evening, np.random.default_rng(k))
        calibrated = evening.end - robot.duration("calibration") - timedelta(minutes=1)
        looked = morning.start + timedelta(minutes=5)
        after = (calibrated - evening.start).total_seconds()
        before = (looked - morning.start).total_seconds()
        knocked = any(kn.time >= after for kn in evening.drift.knocks) or any(
            kn.time <= before for kn in morning.drift.knocks
        )
        if knocked:
            continue
        robot.calibrate(calibrated)
        robot.next_shift(morning)
        flagged += robot.check(looked).knock_suspected
        nights += 1
        if nights == 40:
            break
    assert nights == 40
    assert flagged <= 2, flagged


def test_a_budgeted_robot_spends_at_most_its_cap_and_its_share_of_the_job_time(cell):
    """Three shifts of this policy with a budget of 1 % of job time (cap: 8 h of jobs' worth)."""
    shifts = [random_shift(k, T0 + timedelta(days=k), cell) for k in range(3)]
    share = 0.01
    free = run_robot("this policy", cell, shifts)
    capped = run_robot("this policy", cell, shifts, budget_share=share)
    allowed = share * (capped.production_s + SHIFT.total_seconds())
    assert capped.robot_s <= allowed + 1e-6
    assert free.robot_s > allowed  # the budget binds: without it the policy spends more
    assert capped.calibrations >= 1  # and the budget is spent, not hoarded
    assert capped.overlaps == 0


def test_a_scarce_budget_places_its_calibration_from_the_real_filters_curves(cell, monkeypatch):
    """Two shifts at (a)'s budget (0.69 % of job time): rule 7's placement is what decides.

    The spy records the decisions of the real :func:`service.scheduling.policy.decide`, fed by the
    drift filter's curves as the daemon feeds it; without the curve after a calibration, or
    with a budget that is never scarce, no decision would name the placement.
    """
    decisions = []

    def recorded(*args, **kwargs):
        decision = scheduler.decide(*args, **kwargs)
        decisions.append(decision)
        return decision

    monkeypatch.setattr(autonomy, "decide", recorded)
    shifts = [random_shift(k, T0 + timedelta(days=k), cell) for k in range(2)]
    outcome = run_robot("this policy", cell, shifts, budget_share=0.0069)
    placed = [d for d in decisions if "holds one calibration to" in d.reason]
    assert placed, {d.reason for d in decisions}
    assert any(d.action == "calibrate" for d in placed)
    assert outcome.calibrations >= 1 and outcome.overlaps == 0


def test_stream_zero_is_the_tables_and_another_stream_draws_other_noise_on_the_same_shift(cell):
    shift = [random_shift(0, T0, cell)]
    table = run_robot("this policy", cell, shift)
    again = run_robot("this policy", cell, shift, stream=0)
    other = run_robot("this policy", cell, shift, stream=1)
    assert replace(again, wall_s=0.0) == replace(table, wall_s=0.0)
    assert other.production_s == table.production_s  # the same plan
    assert (other.calibrations, other.robot_s) != (table.calibrations, table.robot_s)


def _shares(*percent: float):
    return [
        replace(ZERO, production_s=100.0, out_of_tolerance_s=p, robot_s=3600.0) for p in percent
    ]


def test_over_streams_gives_the_paired_difference_with_its_standard_error():
    """Differences -1, -2, -3 pp: mean -2, spread 1, standard error 1 / sqrt(3) = 0.58."""
    base, ours = _shares(18.0, 19.0, 20.0), _shares(17.0, 17.0, 17.0)
    text = over_streams("(c)", list(zip(base, ours, strict=True)))
    assert "ours - baseline -2.00 +- 0.58 pp" in text
    assert text.endswith("better")
    assert "mean 19.00 % vs 17.00 %" in text


def test_over_streams_says_not_resolved_within_two_standard_errors_and_worse_beyond():
    """+1, -1, +3 pp: mean 1, spread 2, standard error 1.15: not resolved; +1, +1.2, +1.4: worse."""
    base = _shares(18.0, 18.0, 18.0)
    unclear = list(zip(base, _shares(19.0, 17.0, 21.0), strict=True))
    assert over_streams("(c)", unclear).endswith("not resolved")
    assert over_streams("(c)", list(zip(base, _shares(19.0, 19.2, 19.4), strict=True))).endswith(
        "worse"
    )
    with pytest.raises(ValueError, match="at least two streams"):
        over_streams("(c)", unclear[:1])


def test_the_exact_time_budget_spends_more_of_the_baselines_time_and_never_more_than_it(cell):
    """Two robots of three shifts against (c): the formula's share leaves about 9 % unspent."""
    robots = [[random_shift(k + j, T0 + timedelta(days=j), cell) for j in range(3)] for k in (0, 3)]
    base = sum((run_robot("(c) check > thr", cell, r) for r in robots), ZERO)
    (share,) = matched_budgets({"(c)": base}, ["(c)"], len(robots)).values()
    _, at_most = autonomy.at_robot_time(cell, robots, base.robot_s, share)
    found, exact = autonomy.at_robot_time(cell, robots, base.robot_s, share, exact=True)
    assert at_most.robot_s < 0.95 * base.robot_s
    assert 0.97 * base.robot_s <= exact.robot_s <= base.robot_s
    assert found > share
