"""``zerocal serve`` killed (SIGKILL) mid-calibration and started again: nothing lost or twice.

Real processes on a real SQLite file and the MuJoCo arm. The robot is
calibrated once before (its filter has a stored state), then an operator
forces a calibration; the first service starts it and is killed during the
probing. The second service, started at once on the same host, finds the
interrupted run aborted (its contacts kept), takes the robot over without
waiting for the dead one's lease, serves the operator's request exactly once,
and its monitor continues from the stored filter state.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from sqlalchemy import func, select

from monitors.drift import DriftFilter
from service.commands.robot import robot_add, robot_force, robot_knock
from service.commands.schedule import robot_plan
from service.runs.context import open_store
from service.runs.journal import Request
from service.store import history, registry
from service.store.engine import make_engine
from service.store.models import Booking, Contact, Requester, Run
from tests.support.cells import EXAMPLE, FREE_PORTS
from tests.support.paths import ROOT

ROOT = ROOT
ZEROCAL = Path(sys.executable).with_name("zerocal")


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


class _Service:
    """A real ``zerocal serve`` whose JSON log lines a thread collects (never blocking the test)."""

    def __init__(self, config: Path, url: str) -> None:
        self.process = subprocess.Popen(
            [str(ZEROCAL), "serve", "--config", str(config)],
            cwd=ROOT,
            env={**os.environ, "ZEROCAL_DATABASE_URL": url},
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.put(line)

    def until(self, event: str, timeout_s: float) -> dict:
        """Return the first log line of ``event``; fail on a line that is not JSON or on time."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                raise AssertionError(f"no {event!r} within {timeout_s} s") from None
            entry = json.loads(line)  # every line of the service's log is one JSON object
            if entry.get("event") == event:
                return entry

    def stop(self, sig: int) -> int:
        try:
            self.process.send_signal(sig)
            return self.process.wait(timeout=60)
        finally:
            if self.process.poll() is None:
                self.process.kill()
                self.process.wait()
            self.reader.join(10)  # the pipe ends with the process
            assert self.process.stderr is not None
            self.process.stderr.close()


def _until_probing(url: str, *, timeout_s: float) -> None:
    """Wait until a running run has stored its first contacts (the arm is probing)."""
    engine = make_engine(url)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            with engine.connect() as connection:
                probing = connection.execute(
                    select(func.count(Contact.id))
                    .join(Run, Run.id == Contact.run_id)
                    .where(Run.state == "running", Run.phase == "probing")
                ).scalar_one()
            if probing >= 2:
                return
            time.sleep(0.05)
    finally:
        engine.dispose()
    raise AssertionError(f"no run was probing within {timeout_s} s")


def test_a_killed_service_restarts_from_the_store(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'z.db'}"
    now = datetime.now(UTC).replace(microsecond=0)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({
        "robot": "cell1",
        "horizon": {"start": _iso(now - timedelta(minutes=1)),
                    "end": _iso(now + timedelta(hours=8))},
        "jobs": [{"id": "J1", "start": _iso(now + timedelta(hours=2)),
                  "end": _iso(now + timedelta(hours=3))}],
    }), encoding="utf-8")  # fmt: skip
    settings = tmp_path / "robot.toml"
    settings.write_text("[calibration]\ncontacts = 24\n", encoding="utf-8")
    with open_store(url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test", config_path=settings)
        store.operations.run_calibration(
            "cell1", request=Request(Requester.OPERATOR, "test", "commissioning")
        )
        robot_plan(store, "cell1", plan)
        robot_knock(store, "cell1", np.array([0.0, 0.0, 0.003, 0.0, 0.0, 0.0]))  # to gain from
        request = robot_force(store, "cell1", reason="the fixture was hit", who="ana")
        with store.sessions() as session:
            row = registry.robot_row(session, "cell1")
            before = history.latest_estimate(session, row.id)
    config = tmp_path / "zerocal.toml"
    config.write_text("[service]\ntick_s = 1\n" + FREE_PORTS, encoding="utf-8")

    first = _Service(config, url)
    try:
        first.until("start", 60)
        _until_probing(url, timeout_s=60)
    finally:
        first.stop(signal.SIGKILL)
    second = _Service(config, url)
    try:
        second.until("ended", 120)
    finally:
        assert second.stop(signal.SIGTERM) == 0

    with open_store(url, environ={}, config={}) as store, store.sessions() as session:
        runs = session.scalars(select(Run).order_by(Run.id)).all()
        started = session.scalars(select(Booking.state)).all()
        row = registry.robot_row(session, "cell1")
        after = history.latest_estimate(session, row.id)
        active = registry.active_version(session, "cell1")
        killed_contacts = session.scalars(select(Contact.id).where(Contact.run_id == runs[2].id))
        kept = len(killed_contacts.all())
    commissioning, forced, killed, served = runs[:4]
    assert len(runs) == 4  # nothing scheduled twice
    assert forced.id == request.id and forced.state == "succeeded"
    assert forced.state_reason == f"served by run {served.id}"
    assert killed.state == "aborted" and "process ended during probing" in killed.state_reason
    assert kept > 0  # the contacts it made are kept
    assert served.state == "succeeded" and active.run == served.id
    assert "started" not in started
    # The monitor went on from the stored state: its estimate after the served
    # calibration is relative to the new version, with the walk it had learned.
    latest = DriftFilter.from_state_dict(after.filter_state)
    stored = DriftFilter.from_state_dict(before.filter_state)
    assert latest.version_id == active.version and latest.t_ > stored.t_
    assert latest.walk_intensity_ == stored.walk_intensity_
    assert commissioning.state == "succeeded"
