"""The filter state stored in the accuracy estimates table continues after a restart.

Real stores: a SQLite file and the real PostgreSQL (the store's fixtures of
tests/service/store/conftest.py). After every check the estimate and the
filter's state are written; a new process (a new engine, nothing in memory)
reads the latest and continues exactly where the first left off.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from monitors.accuracy import current_error
from monitors.drift import FORMAT, DriftFilter
from service.store import registry
from service.store.engine import make_engine
from service.store.history import add_estimates, latest_estimate, learning_window
from service.store.models import RobotRow
from sim.drift import DriftConfig
from tests.service.store.conftest import (  # the store's real-database fixtures
    database_url,
    engine,
    fresh_postgres_url,
    migrated,
    postgres_template,
    sqlite_template,
)
from tests.support.cells import THREE_PLATES_UR5E
from tests.support.drift_synthetic import T0, SyntheticChecks, at

__all__ = [
    "database_url",
    "engine",
    "fresh_postgres_url",
    "migrated",
    "postgres_template",
    "sqlite_template",
]


def _robot(engine) -> int:
    with Session(engine) as session, session.begin():
        registry.add_robot(
            session,
            name="r1",
            setup_path_or_text=THREE_PLATES_UR5E,
            driver="sim",
            who="t",
            clock=lambda: T0,
        )
        return session.scalars(select(RobotRow.id).filter_by(name="r1")).one()


def test_a_restarted_service_continues_from_the_stored_state(
    migrated, database_url, three_plates, metric
):
    robot = _robot(migrated)
    checks = SyntheticChecks(
        three_plates, DriftConfig(walk_std=2e-6, seed=6), np.random.default_rng(6)
    )
    filt = DriftFilter(np.ones(6, dtype=bool), T0, covariance=np.eye(6) * 1e-8, version_id=1)
    for k in range(1, 6):
        filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
        error = current_error(filt, metric)
        with Session(migrated) as session, session.begin():
            row = (filt.time, error.rms_m, error.std_m, filt.state_dict(), filt.take_joined())
            add_estimates(session, robot, [row], FORMAT)

    restarted_engine = make_engine(database_url)
    try:
        with Session(restarted_engine) as session:
            stored = latest_estimate(session, robot)
            assert stored is not None and stored.filter_state is not None
            checks_held = DriftFilter.window_size(stored.filter_state)
            window = learning_window(session, robot, checks_held)
    finally:
        restarted_engine.dispose()
    assert stored.state_version == FORMAT
    assert stored.t == filt.time
    assert checks_held == 5 and window == filt.window_
    restarted = DriftFilter.from_state_dict(stored.filter_state, window)
    assert restarted.state_dict() == filt.state_dict()

    check = checks.check(1800.0 * 6, np.zeros(6))
    assert restarted.update_contacts(at(10800.0), check) == filt.update_contacts(at(10800.0), check)
    assert restarted.state_dict() == filt.state_dict()


def test_a_filter_restarted_from_the_store_learns_as_the_one_that_never_stopped(
    migrated, three_plates
):
    robot = _robot(migrated)
    checks = SyntheticChecks(
        three_plates, DriftConfig(walk_std=3e-6, seed=4), np.random.default_rng(4)
    )
    never = DriftFilter(np.ones(6, dtype=bool), T0, covariance=np.eye(6) * 1e-8, version_id=1)
    with Session(migrated) as session, session.begin():
        add_estimates(session, robot, [(never.time, 0.0, 0.0, never.state_dict())], FORMAT)
    for k in range(1, 25):
        check = checks.check(1800.0 * k, np.zeros(6))
        with Session(migrated) as session, session.begin():  # as the monitor: load, update, write
            latest = latest_estimate(session, robot)
            assert latest is not None and latest.filter_state is not None
            size = DriftFilter.window_size(latest.filter_state)
            filt = DriftFilter.from_state_dict(
                latest.filter_state, learning_window(session, robot, size)
            )
            got = filt.update_contacts(at(1800.0 * k), check)
            row = (filt.time, 0.0, 0.0, filt.state_dict(), filt.take_joined())
            add_estimates(session, robot, [row], FORMAT)
        assert got == never.update_contacts(at(1800.0 * k), check)
        assert filt.state_dict() == never.state_dict() and filt.window_ == never.window_
    assert never.walk_intensity_ != DriftFilter(np.ones(6, dtype=bool), T0).walk_intensity_
