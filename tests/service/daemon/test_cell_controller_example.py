"""examples/cell_controller.py against a real ``zerocal serve`` (HTTP API and OPC UA on loopback).

The example runs as a user runs it, a process of its own, over a short
shift (two jobs of 2 s, gaps of 1 s), with a controller token for HTTP and
the same token as the OPC UA user's password. What it printed is checked,
and what it did is read back from the store: the plan with each job's
actual start (the re-sent plan is how a start is reported), the collision
recorded with the token's name, every write in the audit log. The plan
helpers (a shift from now, a started job) are checked on their own first.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import socket
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import ModuleType

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from bench.api_serve import ROOT, serving
from service.commands.robot import robot_add
from service.runs.context import open_store
from service.store import tokens
from service.store.engine import make_engine
from service.store.models import ControllerEvent, PlannedJob, TokenRole
from tests.support.cells import EXAMPLE, EXAMPLES

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)


def _example() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "cell_controller", EXAMPLES / "cell_controller.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


example = _example()


def _t(text: str) -> datetime:
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def test_the_shift_plan_is_a_gap_then_jobs_each_followed_by_a_gap():
    plan = example.shift_plan("cell1", T0, 2, timedelta(minutes=45), timedelta(minutes=15))
    assert plan == {
        "robot": "cell1",
        "horizon": {"start": "2026-12-14T06:00:00.000Z", "end": "2026-12-14T08:15:00.000Z"},
        "jobs": [
            {"id": "J1", "start": "2026-12-14T06:15:00.000Z", "end": "2026-12-14T07:00:00.000Z"},
            {"id": "J2", "start": "2026-12-14T07:15:00.000Z", "end": "2026-12-14T08:00:00.000Z"},
        ],
    }


def test_a_late_start_moves_the_job_and_pushes_back_only_the_jobs_it_would_overlap():
    plan = example.shift_plan("cell1", T0, 3, timedelta(minutes=45), timedelta(minutes=15))
    late = example.started(plan, "J1", T0 + timedelta(minutes=35))  # 20 min late
    starts = [(_t(j["start"]), _t(j["end"])) for j in late["jobs"]]
    assert starts[0] == (T0 + timedelta(minutes=35), T0 + timedelta(minutes=80))
    assert starts[1] == (T0 + timedelta(minutes=80), T0 + timedelta(minutes=125))  # pushed 5 min
    assert starts[2] == (T0 + timedelta(minutes=135), T0 + timedelta(minutes=180))  # untouched
    assert late["horizon"] == plan["horizon"]
    early = example.started(plan, "J3", T0 + timedelta(minutes=130))  # 5 min early
    assert _t(early["jobs"][2]["start"]) == T0 + timedelta(minutes=130)
    assert early["jobs"][:2] == plan["jobs"][:2]
    overrun = example.started(plan, "J3", T0 + timedelta(minutes=160))  # past the horizon
    assert _t(overrun["horizon"]["end"]) == T0 + timedelta(minutes=205)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def service(tmp_path: Path):
    """Yield a running ``zerocal serve`` (API and OPC UA), its store's URL, a controller token."""
    url = f"sqlite:///{tmp_path / 'z.db'}"
    with open_store(url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        with store.sessions.begin() as session:
            _, secret = tokens.add_token(
                session, "cell7", TokenRole.CONTROLLER, clock=lambda: datetime.now(UTC)
            )
    with serving(url, tmp_path, ("cell1",), opcua_port=_free_port()) as served:
        yield served, url, secret


def test_the_example_posts_its_shift_and_collision_and_watches_the_robot_over_opc_ua(service):
    served, url, secret = service
    completed = subprocess.run(
        [
            *(sys.executable, str(EXAMPLES / "cell_controller.py"), "--api", served.api),
            *("--token", secret, "--robot", "cell1", "--opcua", str(served.opcua)),
            *("--user", "cell7", "--password", secret),
            *("--jobs", "2", "--job-s", "2", "--gap-s", "1", "--collision-s", "0.5"),
        ],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if k != "ZEROCAL_DATABASE_URL"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = completed.stdout
    assert completed.returncode == 0, out + completed.stderr
    assert "plan 1 stored: 2 jobs; idle windows " in out
    assert "accuracy: no estimate yet" in out  # before the collision: no check has run
    assert re.search(r"collision reported \(event \d+\): requests calibration \(run \d+\)", out)
    assert re.search(r"accuracy: \d+\.\d{3} mm \+- \d+\.\d{3} mm", out)
    assert "opcua: subscribed to EstimatedErrorMm" in out
    assert re.search(r"opcua cell1 axis zero offsets \[mrad\]:( [+-]\d+\.\d{3}){6}\n", out)
    assert re.search(r"opcua cell1\.EstimatedErrorMm = \d+\.\d{3} mm", out)  # after the collision
    assert "opcua cell1.CalibrationState = alert" in out  # the collision's standing alert
    assert "opcua event CalibrationDue on cell1: " in out
    assert out.rstrip().endswith("shift over")
    started = dict(re.findall(r"job (J\d) started at (\S+) \(planned", out))
    assert set(started) == {"J1", "J2"}
    engine = make_engine(url)
    try:
        with Session(engine) as session:
            jobs = dict(session.execute(select(PlannedJob.job, PlannedJob.start_at)).all())
            assert {k: v.astimezone(UTC) for k, v in jobs.items()} == {
                k: _t(v) for k, v in started.items()
            }
            event = session.scalars(select(ControllerEvent)).one()
            assert (event.kind, event.reported_by) == ("collision", "cell7")
            actions = [(e.who, e.action) for e in tokens.audit(session, robot="cell1")]
    finally:
        engine.dispose()
    assert actions.count(("cell7", "PUT /robots/{name}/plan")) == 3  # the plan, two job starts
    assert actions.count(("cell7", "POST /robots/{name}/events")) == 1
    assert json.dumps(served.error_lines()) == "[]"
