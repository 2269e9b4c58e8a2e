"""The filter state stored in the accuracy estimates table continues after a restart.

Real stores: a SQLite file and the real PostgreSQL (the store's fixtures of
tests/service/store/conftest.py). After every check the estimate and the
filter's state are written; a new process (a new engine, nothing in memory)
reads the latest and continues exactly where the first left off.
"""

from __future__ import annotations

import numpy as np
from cells import THREE_PLATES_UR5E
from sqlalchemy import select
from sqlalchemy.orm import Session
from synthetic import T0, SyntheticChecks, at

from monitors.accuracy import current_error
from monitors.drift import FORMAT, DriftFilter
from service.store import registry
from service.store.engine import make_engine
from service.store.history import add_estimates, latest_estimate
from sim.drift import DriftConfig
from tests.service.store.conftest import (  # the store's real-database fixtures
    database_url,
    engine,
    fresh_postgres_url,
    migrated,
    postgres_template,
    sqlite_template,
)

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
        return session.scalars(select(registry.Robot.id).filter_by(name="r1")).one()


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
            row = (filt.time, error.rms_m, error.std_m, filt.state_dict())
            add_estimates(session, robot, [row], FORMAT)

    restarted_engine = make_engine(database_url)
    try:
        with Session(restarted_engine) as session:
            stored = latest_estimate(session, robot)
    finally:
        restarted_engine.dispose()
    assert stored is not None and stored.state_version == FORMAT
    assert stored.t == filt.time
    restarted = DriftFilter.from_state_dict(stored.filter_state or {})
    assert restarted.state_dict() == filt.state_dict()

    check = checks.check(1800.0 * 6, np.zeros(6))
    assert restarted.update_contacts(at(10800.0), check) == filt.update_contacts(at(10800.0), check)
    assert restarted.state_dict() == filt.state_dict()
