"""The daemon's tick on a frozen clock: it books, runs what is due, and never runs over a job.

A real store (SQLite), the emulated arm, the real monitor and scheduler.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from monitors.accuracy import cell_metric, tcp_error
from monitors.drift import DriftFilter
from service.commands.robot import robot_add, robot_force
from service.commands.schedule import robot_plan
from service.config.settings import ServiceConfig
from service.daemon.loop import Daemon
from service.drivers.connect import load_stored_setup
from service.runs.context import open_store
from service.store import history, registry, schedule, traceability
from service.store.models import AlertKind, RobotRow, Run
from tests.support.cells import EXAMPLE

T0 = datetime(2026, 12, 15, 6, 0, tzinfo=UTC)


class Clock:
    """The test's clock: moves only when told."""

    def __init__(self) -> None:
        self.now = T0

    def __call__(self) -> datetime:
        return self.now


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def _plan(tmp_path: Path, jobs: list[tuple[str, int, int]]) -> Path:
    """Write a plan over T0..T0+8h with jobs (id, start minute, end minute)."""
    doc = {
        "robot": "cell1",
        "horizon": {"start": _iso(T0), "end": _iso(T0 + timedelta(hours=8))},
        "jobs": [
            {
                "id": j,
                "start": _iso(T0 + timedelta(minutes=a)),
                "end": _iso(T0 + timedelta(minutes=b)),
            }
            for j, a, b in jobs
        ],
    }
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.fixture
def clock() -> Clock:
    return Clock()


def test_a_due_calibration_runs_in_its_window_and_a_short_window_is_left_alone(tmp_path, clock):
    config = tmp_path / "robot.toml"
    config.write_text("[calibration]\ncontacts = 24\n", encoding="utf-8")
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="ana", config_path=config)
        # A 2-minute gap first: too short for a calibration; then a long one.
        robot_plan(store, "cell1", _plan(tmp_path, [("J1", 2, 60), ("J2", 180, 240)]))
        daemon = Daemon(store, ServiceConfig(), clock=clock)
        (first,) = daemon.tick()
        with store.sessions() as session:
            assert session.scalars(select(Run)).all() == []  # nothing runs over J1
        assert first.window is not None and first.window.start == T0 + timedelta(minutes=60)
        clock.now = T0 + timedelta(minutes=61)  # inside the long window
        (second,) = daemon.tick()
        with store.sessions() as session:
            runs = session.scalars(select(Run)).all()
            booked = schedule.live_booking(session, "cell1")
        assert [(r.kind, r.requested_by) for r in runs] == [("calibration", "scheduler")]
        assert runs[0].state == "succeeded"
        assert booked is None or booked.state.value != "started"
        assert second.deadline is not None and second.deadline <= T0 + timedelta(minutes=180)
        # Traceability: each job's start is recorded at the first tick after it.
        with store.sessions() as session:
            (j1, j2) = traceability.jobs(session, "cell1")
        assert (j1.version, j1.error_bound_m) == (0, None)  # never measured: bound unknown
        assert j2.version is None  # not started yet
        clock.now = T0 + timedelta(minutes=181)
        daemon.tick()
        with store.sessions() as session:
            (j1, j2) = traceability.jobs(session, "cell1")
        assert j2.version == 1  # the calibration's version, active when J2 started
        # The bound is the filter's mean + 2 std predicted for the job's end.
        with store.sessions() as session:
            row = registry.robot_row(session, "cell1")
            filt = DriftFilter.from_state_dict(
                history.latest_estimate(session, row.id).filter_state
            )
            metric = cell_metric(load_stored_setup(row), np.random.default_rng(0))
        x, p = filt.predicted(j2.end)
        predicted = tcp_error(x[:6], p[:6, :6], metric)
        assert j2.error_bound_m == pytest.approx(predicted.rms_m + 2 * predicted.std_m, rel=1e-9)


def test_a_rejected_calibration_holds_automatic_ones_until_a_version_is_activated(tmp_path, clock):
    # The robot's noise model claims 1e-8: every candidate fails the verdict gate.
    config = tmp_path / "robot.toml"
    config.write_text(
        "[calibration]\ncontacts = 24\n[noise]\nq_std_rad = 1e-8\np_std_m = 1e-8\n",
        encoding="utf-8",
    )
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="ana", config_path=config)
        robot_plan(store, "cell1", _plan(tmp_path, [("J1", 300, 360)]))
        daemon = Daemon(store, ServiceConfig(), clock=clock)
        daemon.tick()  # never measured: a calibration at once; it is rejected
        clock.now += timedelta(minutes=10)
        (held,) = daemon.tick()
        with store.sessions() as session:
            runs = session.scalars(select(Run).order_by(Run.id)).all()
            standing = schedule.alerts(session, "cell1")
        # One run: the knock its contacts suggest (under a noise model that
        # small) is an alert only, no planned calibration.
        assert [(r.kind, r.state) for r in runs] == [("calibration", "rejected")]
        (alert,) = [a for a in standing if a.kind == AlertKind.CALIBRATION_REJECTED]
        assert alert.kind == AlertKind.CALIBRATION_REJECTED and alert.run_id == runs[0].id
        assert "verdict" in alert.reason
        assert held.action == "idle" and "an operator must act" in held.reason
        # The operator fixes the noise model and forces one: it runs despite the hold.
        with store.sessions.begin() as session:
            session.scalar(select(RobotRow).where(RobotRow.name == "cell1")).thresholds = {
                "calibration": {"contacts": 24}
            }
        robot_force(store, "cell1", reason="noise model corrected", who="ana")
        clock.now += timedelta(minutes=10)
        daemon.tick()
        with store.sessions() as session:
            assert registry.active_version(session, "cell1").version == 2
        clock.now += timedelta(minutes=10)
        daemon.tick()  # the activation cleared the hold
        with store.sessions() as session:
            kinds = {a.kind for a in schedule.alerts(session, "cell1")}
            assert AlertKind.CALIBRATION_REJECTED not in kinds
            assert schedule.calibration_hold(session, "cell1", at=clock.now) is None


def test_a_held_robot_gets_no_trigger_for_the_calibration_it_did_not_book(tmp_path, clock):
    """In a job, never measured: the policy would book a calibration after it; held, it is idle."""
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="ana")
        robot_plan(store, "cell1", _plan(tmp_path, [("J1", 0, 60), ("J2", 200, 260)]))
        clock.now = T0 + timedelta(minutes=10)  # in J1
        with store.sessions.begin() as session:
            schedule.raise_alert(
                session, "cell1", AlertKind.CALIBRATION_REJECTED, "held by the test", at=clock.now
            )
        daemon = Daemon(store, ServiceConfig(), clock=clock)
        (held,) = daemon.tick()
        assert held.action == "idle" and "an operator must act" in held.reason
        with store.sessions() as session:
            assert schedule.live_booking(session, "cell1") is None
        # Triggers: the windows' starts only, none for the calibration it did not book.
        assert daemon.wakeups["cell1"], daemon.wakeups
        assert all("booking" not in w.id for w in daemon.wakeups["cell1"]), daemon.wakeups
