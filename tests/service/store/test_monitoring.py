"""The drift monitor fed by the service's runs: estimates, restarts, knocks, a restarted service.

Real calibrations and checks of the emulated cell through the store (SQLite;
the store's own behaviour on PostgreSQL is tested with the history). The
truth is the emulated arm's hidden offsets, read only to compare.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from monitors.accuracy import cell_metric, tcp_error
from monitors.drift import FORMAT, DriftFilter
from service.commands.robot import robot_add, robot_knock
from service.drivers.connect import load_stored_setup
from service.drivers.emulated import arm_state
from service.runs.context import Store, open_store
from service.runs.journal import Request
from service.runs.monitor import Monitor
from service.store import history, registry
from service.store.models import AccuracyEstimate, Requester
from tests.support.cells import EXAMPLE

OPERATOR = Request(Requester.OPERATOR, "ana", "monitor test")


class Clock:
    """A test's wall clock, moved by hand."""

    def __init__(self) -> None:
        self.now = datetime(2026, 12, 15, 8, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        return self.now


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def store(tmp_path: Path, clock: Clock) -> Iterator[Store]:
    config = tmp_path / "robot.toml"
    config.write_text("[calibration]\ncontacts = 24\n", encoding="utf-8")
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as s:
        robot_add(s, "arm", setup=EXAMPLE, driver="sim", who="ana", config_path=config)
        yield s


def _true_error_m(store: Store, clock: Clock) -> float:
    """Return the true RMS TCP error of the active version over the working volume [m]."""
    with store.sessions() as session:
        row = registry.robot_row(session, "arm")
        truth = arm_state(session, row, clock=clock).true_offsets
        active = registry.active_version(session, "arm").offsets
        setup = load_stored_setup(row)
    metric = cell_metric(setup, np.random.default_rng(0))
    return tcp_error(truth - active, np.zeros((6, 6)), metric).rms_m


def test_every_run_writes_an_estimate_and_the_truth_lies_in_its_band(store: Store, clock: Clock):
    before = store.operations.run_check("arm", request=OPERATOR)
    truth = _true_error_m(store, clock)
    assert before.accuracy is not None and before.accuracy.restarted  # a new filter
    assert abs(before.accuracy.tcp_error_m - truth) < 3 * before.accuracy.tcp_error_std_m
    clock.now += timedelta(minutes=5)
    calibrated = store.operations.run_calibration("arm", request=OPERATOR)
    assert calibrated.activated and calibrated.accuracy is not None
    assert calibrated.accuracy.restarted and calibrated.accuracy.update.kind == "restart"
    clock.now += timedelta(minutes=5)
    after = store.operations.run_check("arm", request=OPERATOR)
    truth = _true_error_m(store, clock)
    assert after.accuracy is not None and not after.accuracy.restarted
    assert abs(after.accuracy.tcp_error_m - truth) < 3 * after.accuracy.tcp_error_std_m + 5e-6
    assert after.accuracy.tcp_error_m < 0.1 * before.accuracy.tcp_error_m
    with store.sessions() as session:
        rows = session.scalar(select(func.count()).select_from(AccuracyEstimate))
        latest = history.latest_estimate(session, registry.robot_row(session, "arm").id)
    assert rows == 3 and latest is not None and latest.state_version == FORMAT
    assert DriftFilter.from_state_dict(latest.filter_state).version_id == 1


def test_a_knock_is_flagged_at_the_next_check_and_asks_for_a_calibration(store: Store, clock):
    store.operations.run_calibration("arm", request=OPERATOR)
    clock.now += timedelta(minutes=10)
    quiet = store.operations.run_check("arm", request=OPERATOR)
    assert quiet.accuracy is not None and not quiet.accuracy.update.knock_suspected
    robot_knock(store, "arm", np.array([0.0, 0.005, 0.0, 0.0, 0.0, 0.0]))
    clock.now += timedelta(minutes=10)
    knocked = store.operations.run_check("arm", request=OPERATOR)
    assert knocked.accuracy is not None
    assert knocked.accuracy.update.knock_suspected
    assert knocked.accuracy.update.request == "calibration"


def test_a_restarted_service_continues_from_the_stored_filter(store: Store, clock: Clock):
    store.operations.run_calibration("arm", request=OPERATOR)
    clock.now += timedelta(minutes=10)
    first = store.operations.run_check("arm", request=OPERATOR)
    with store.sessions() as session:
        stored = history.latest_estimate(session, registry.robot_row(session, "arm").id)
    assert stored is not None
    again = Monitor(store.sessions)  # a new process: nothing in memory
    with store.sessions() as session:
        robot_id = registry.robot_row(session, "arm").id
        filt, restarted = again._filter(
            session,
            robot_id,
            load_stored_setup(registry.robot_row(session, "arm")),
            registry.active_version(session, "arm"),
            first.accuracy.t,
        )
    assert not restarted
    assert np.array_equal(filt.x_, DriftFilter.from_state_dict(stored.filter_state).x_)
    assert np.array_equal(filt.P_, DriftFilter.from_state_dict(stored.filter_state).P_)
