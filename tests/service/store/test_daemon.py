"""The daemon's tick on a frozen clock: it books, runs what is due, and never runs over a job.

A real store (SQLite), the emulated arm, the real monitor and scheduler.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select

from service.commands.robot import open_store, robot_add
from service.commands.schedule import robot_plan
from service.config import ServiceConfig
from service.daemon import Daemon
from service.store import schedule
from service.store.models import Run
from tests.cells import EXAMPLE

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
