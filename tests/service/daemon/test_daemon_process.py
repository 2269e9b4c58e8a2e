"""``zerocal serve`` as a real process: SIGTERM during a calibration stops it safely.

The run stops at its next contact (the arm retracted at clearance), is marked
``aborted`` with the reason, no version is written, and the process exits 0.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.commands.robot import robot_add
from service.commands.schedule import robot_plan
from service.runs.context import open_store
from service.store.engine import make_engine
from service.store.models import OffsetVersion, Run
from tests.support.cells import EXAMPLE, FREE_PORTS
from tests.support.paths import ROOT

ROOT = ROOT
ZEROCAL = Path(sys.executable).with_name("zerocal")


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def test_sigterm_during_a_calibration_aborts_it_and_the_service_exits_0(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'z.db'}"
    now = datetime.now(UTC).replace(microsecond=0)
    plan = tmp_path / "plan.json"
    plan.write_text(
        json.dumps(
            {
                "robot": "cell1",
                "horizon": {
                    "start": _iso(now - timedelta(minutes=1)),
                    "end": _iso(now + timedelta(hours=8)),
                },
                "jobs": [
                    {
                        "id": "J1",
                        "start": _iso(now + timedelta(hours=2)),
                        "end": _iso(now + timedelta(hours=3)),
                    }
                ],
            }
        ),
        encoding="utf-8",
    )
    with open_store(url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        robot_plan(store, "cell1", plan)
    config = tmp_path / "zerocal.toml"
    config.write_text("[service]\ntick_s = 1\n" + FREE_PORTS, encoding="utf-8")
    env = {**os.environ, "ZEROCAL_DATABASE_URL": url}
    process = subprocess.Popen(
        [str(ZEROCAL), "serve", "--config", str(config)],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        assert process.stderr is not None
        for line in process.stderr:
            if json.loads(line).get("event") == "start":
                break
            assert time.monotonic() < deadline, "the service did not start an operation"
        time.sleep(0.5)  # into the probing
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        if process.stderr is not None:
            process.stderr.close()
    engine = make_engine(url)
    try:
        with Session(engine) as session:
            (run,) = session.scalars(select(Run)).all()
            versions = session.scalars(select(OffsetVersion.version)).all()
    finally:
        engine.dispose()
    assert run.state == "aborted" and "service stopping" in (run.state_reason or "")
    assert versions == [0]  # nothing half-written, no candidate
