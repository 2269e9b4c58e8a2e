"""The drift filter's learning window, kept once beside the states (revision 0010).

Real stores (SQLite and PostgreSQL, the fixtures of conftest.py): the checks each
estimate added come back oldest first; a store written before 0010 (a format-1
state holding its window) continues from that window. (A filter reloaded from
the store at every check learns as one that never stopped:
tests/monitors/test_persisted.py.)
"""

from __future__ import annotations

from datetime import timedelta

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from monitors.drift import FORMAT
from service.store.history import HistoryError, add_estimates, learning_window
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
    with pytest.raises(
        HistoryError, match="counts 8 checks in its learning window and the store holds 7"
    ):
        _window(migrated, robot, 8)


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
