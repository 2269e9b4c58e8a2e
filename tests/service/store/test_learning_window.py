"""The drift filter's learning window, kept once beside the states (revision 0010).

Real stores (SQLite and PostgreSQL, the fixtures of conftest.py): the checks each
estimate added come back oldest first; a store written before 0010 (a format-1
state holding its window) continues from that window; a monitor whose terms
were lost says so and learns on. (A filter reloaded from the store at every
check learns as one that never stopped: tests/monitors/test_persisted.py.)
"""

from __future__ import annotations

import logging
from datetime import timedelta

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from monitors.drift import FORMAT, DriftFilter
from service.runs.monitor import Monitor
from service.store.history import HistoryError, add_estimates, latest_estimate, learning_window
from service.store.models import AccuracyEstimate
from tests.service.store.test_history import T0, _robot


def term(k: int) -> list[list[float]]:
    """Return a check's terms, told apart by ``k``."""
    return [[float(k)], [float(k) / 10.0]]


def _write(engine, robot_id, rows, state_version=FORMAT) -> None:
    with Session(engine) as session, session.begin():
        add_estimates(session, robot_id, rows, state_version)


def _window(engine, robot_id, checks):
    with Session(engine) as session:
        return learning_window(session, robot_id, checks)


def test_the_window_is_the_newest_checks_oldest_first(migrated):
    robot = _robot(migrated)
    rows = []
    for k in range(6):  # checks 0..5; the rows between add none; row 4 added two (a knock's pair)
        t = T0 + timedelta(minutes=10 * k)
        added = [term(40), term(4)] if k == 4 else [term(k)]
        rows += [(t, 1e-4, 1e-5, {"k": k}, added), (t + timedelta(minutes=5), 1e-4, 1e-5, {})]
    _write(migrated, robot, rows)
    assert _window(migrated, robot, 3) == [term(40), term(4), term(5)]
    assert _window(migrated, robot, 7) == [term(k) for k in (0, 1, 2, 3, 40, 4, 5)]
    assert _window(migrated, robot, 0) == []
    assert _window(migrated, robot, 9) == _window(migrated, robot, 7)  # all it holds


def test_a_store_written_before_0010_continues_from_the_window_its_last_state_holds(migrated):
    robot = _robot(migrated)
    old = {"format": 1, "window": [term(k) for k in range(5)]}
    _write(migrated, robot, [(T0, 1e-4, 1e-5, {"format": 1, "window": [term(9)]})], 1)
    _write(migrated, robot, [(T0 + timedelta(minutes=1), 1e-4, 1e-5, old)], 1)
    later = [(T0 + timedelta(minutes=2 + k), 1e-4, 1e-5, {}, [term(10 + k)]) for k in range(2)]
    _write(migrated, robot, later)
    assert _window(migrated, robot, 7) == [*old["window"], term(10), term(11)]
    assert _window(migrated, robot, 4) == [term(3), term(4), term(10), term(11)]


def test_bad_terms_are_refused_and_nothing_is_written(migrated):
    robot = _robot(migrated)
    rows = [(T0, 1e-4, 1e-5, {}, [term(1)]), (T0 + timedelta(minutes=1), 1e-4, 1e-5, {}, [])]
    with pytest.raises(HistoryError, match="estimate 1: walk_terms must be a non-empty list"):
        _write(migrated, robot, rows)
    with pytest.raises(HistoryError, match="estimate 0: expected"):
        _write(migrated, robot, [(T0, 1e-4, 1e-5, {}, [term(1)], "more")])
    with Session(migrated) as session:
        assert session.scalar(select(func.count()).select_from(AccuracyEstimate)) == 0


def test_a_monitor_whose_window_terms_were_lost_says_so_and_learns_on(migrated, caplog):
    """A store taken back past 0010 and up again: its format-2 states count terms it lost."""
    robot = _robot(migrated)
    sessions = sessionmaker(bind=migrated)
    state = DriftFilter(np.ones(6, dtype=bool), T0, version_id=0).state_dict()
    _write(migrated, robot, [(T0, 1e-4, 1e-5, {**state, "checks": 5})])  # 5 counted, none kept
    monitor = Monitor(sessions)
    with caplog.at_level(logging.WARNING, logger="zerocal.monitor"), sessions.begin() as session:
        monitor.apply(session, "r1", T0 + timedelta(hours=1), power_cycle)
    (warned,) = [r for r in caplog.records if r.getMessage() == "learning window incomplete"]
    assert (warned.counted, warned.found) == (5, 0)
    with Session(migrated) as session:
        latest = latest_estimate(session, robot)
    assert latest is not None and latest.filter_state is not None
    assert latest.filter_state["checks"] == 0  # the window starts again; the walk scale is kept
    assert latest.filter_state["walk_scale"] == state["walk_scale"]


def power_cycle(filt, metric, t):
    return filt.event(t, "power_cycle")
