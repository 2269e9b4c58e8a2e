"""A fleet: two ``zerocal serve`` processes on one database share the robots; one is killed.

Each robot is served by one process (a lease in ``robot_owners``); when the
owner dies, the other takes the robot over once the lease has passed. Real
processes on the real PostgreSQL server (and on a SQLite file).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.commands.robot import robot_add
from service.runs.context import open_store
from tests.support.cells import EXAMPLE, FREE_PORTS
from tests.support.paths import ROOT

ROOT = ROOT
ZEROCAL = Path(sys.executable).with_name("zerocal")


def _serve(config: Path, url: str, log: Path) -> subprocess.Popen:
    env = {**os.environ, "ZEROCAL_DATABASE_URL": url}
    with log.open("w") as out:
        return subprocess.Popen(
            [str(ZEROCAL), "serve", "--config", str(config)], cwd=ROOT, env=env, stderr=out
        )


def _events(log: Path) -> list[dict]:
    return [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]


def _wait(log: Path, event: str, robot: str, timeout: float = 60.0) -> float:
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if any(e.get("event") == event and e.get("robot") == robot for e in _events(log)):
            return time.monotonic() - start
        time.sleep(0.2)
    pytest.fail(f"no {event} of {robot} in {log.read_text()[-2000:]}")


def test_a_robot_has_one_owner_and_the_other_takes_over_when_it_dies(
    database_url: str, tmp_path: Path
):
    with open_store(database_url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
    config = tmp_path / "zerocal.toml"
    config.write_text("[service]\ntick_s = 1\nlease_s = 3\n" + FREE_PORTS, encoding="utf-8")
    first_log, second_log = tmp_path / "a.log", tmp_path / "b.log"
    first = _serve(config, database_url, first_log)
    second = None
    try:
        _wait(first_log, "claimed", "cell1")
        second = _serve(config, database_url, second_log)
        time.sleep(4)  # several ticks of B: it must not claim the robot A serves
        assert not any(e.get("event") == "claimed" for e in _events(second_log))
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
        took = _wait(second_log, "claimed", "cell1")
        assert took < 30
    finally:
        for process in (first, second):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
