"""``zerocal serve`` acts when something happens, not at its next interval tick.

One real process (SQLite file, MuJoCo arm, uvicorn on loopback) with
``tick_s = 3600``: after its first tick nothing but a trigger can make it
decide within the test. A plan put over HTTP wakes it at once (the booking
is in the store within seconds), and the booked calibration starts at the
window's start (a one-off trigger), not an hour later. A plan stored by
another process (the CLI) wakes it too: NOTIFY on PostgreSQL, the polled
wake-up counter on SQLite. The tick loop's own
rule (ticks never overlap, and a wake-up during a tick is never lost) is
tested on a daemon in this process, its tick held on an event.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx
import pytest

from service.commands.robot import robot_add
from service.config.settings import ServiceConfig
from service.daemon.loop import Daemon
from service.runs.context import open_store
from service.store import tokens
from service.store.models import TokenRole
from tests.service.store.conftest import fresh_postgres_url  # noqa: F401 (a fixture)
from tests.support.cells import EXAMPLE
from tests.support.paths import ROOT

ROOT = ROOT
ZEROCAL = Path(sys.executable).with_name("zerocal")
# The running job ends this long after the plan is put. The booking is made at
# the wake-up, not at the window, so the margin costs no waiting; at 8 s a
# loaded machine (a `zerocal robot plan` process starting in several seconds)
# let the window open before the tick, and the policy then rightly booked a
# check in the window already running instead of the calibration after the job.
JOB_LEFT_S = 60.0
HOUR = timedelta(hours=1)
WAIT_S = 120.0  # the longest any step may take here (the interval tick is 3600 s)


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


class Logs:
    """The process's JSON log lines, read in a thread (the pipe must not fill)."""

    def __init__(self, process: subprocess.Popen[str]) -> None:
        self.lines: list[dict] = []
        self._thread = threading.Thread(target=self._read, args=(process,), daemon=True)
        self._thread.start()

    def _read(self, process: subprocess.Popen[str]) -> None:
        assert process.stderr is not None
        for line in process.stderr:
            self.lines.append(json.loads(line))

    def close(self, process: subprocess.Popen[str]) -> None:
        """Read to the end (the process has exited) and close the pipe."""
        self._thread.join(WAIT_S)
        if process.stderr is not None:
            process.stderr.close()

    def wait_for(self, event: str) -> dict:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            found = [line for line in self.lines if line.get("event") == event]
            if found:
                return found[0]
            time.sleep(0.05)
        raise AssertionError(f"no {event!r} line in {WAIT_S} s: {self.lines[-5:]}")


def _poll(check, what: str):
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        found = check()
        if found:
            return found
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {WAIT_S} s")


def _plan(now: datetime) -> tuple[dict, datetime]:
    """Return a plan whose running job ends :data:`JOB_LEFT_S` after ``now``, and that end."""
    window = now + timedelta(seconds=JOB_LEFT_S)
    begin, later, end = now - timedelta(minutes=1), now + HOUR, now + 2 * HOUR
    plan = {
        "robot": "cell1",
        "horizon": {"start": _iso(begin), "end": _iso(end)},
        "jobs": [
            {"id": "J1", "start": _iso(begin), "end": _iso(window)},
            {"id": "J2", "start": _iso(later), "end": _iso(end)},
        ],
    }
    return plan, window


def _serve(url: str, folder: Path) -> tuple[subprocess.Popen[str], Logs, str, str]:
    """Start ``zerocal serve`` (tick_s 3600) over ``url`` with robot cell1; wait for its tick.

    Return the process, its logs, the API's URL and a reader token.
    """
    with open_store(url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        with store.sessions.begin() as session:
            _, secret = tokens.add_token(session, "mes", TokenRole.CONTROLLER, clock=store.clock)
    config = folder / "zerocal.toml"
    config.write_text(
        "[service]\ntick_s = 3600\n\n[api]\nport = 0\n\n[opcua]\nenabled = false\n",
        encoding="utf-8",
    )
    process = subprocess.Popen(
        [str(ZEROCAL), "serve", "--config", str(config)],
        cwd=ROOT,
        env={**os.environ, "ZEROCAL_DATABASE_URL": url},
        stderr=subprocess.PIPE,
        text=True,
    )
    logs = Logs(process)
    api = logs.wait_for("listening")["api"]
    # The first tick (at start) has judged the robot: no plan, nothing booked.
    _poll(lambda: any(line.get("robot") == "cell1" for line in logs.lines), "first tick")
    return process, logs, api, secret


def _stopped(process: subprocess.Popen[str], logs: Logs) -> None:
    if process.poll() is None:
        process.kill()
        process.wait()
    logs.close(process)


def test_a_put_plan_is_decided_at_once_and_its_booking_starts_at_the_window(tmp_path: Path):
    process, logs, api, secret = _serve(f"sqlite:///{tmp_path / 'z.db'}", tmp_path)
    try:
        headers = {"Authorization": f"Bearer {secret}"}
        with httpx.Client(base_url=api, timeout=10, headers=headers) as http:
            plan, window = _plan(datetime.now(UTC))
            put = http.put("/robots/cell1/plan", json=plan)
            assert put.status_code == 200, put.text

            # Decided at once: a robot never measured calibrates in the first window.
            booking = _poll(lambda: http.get("/robots/cell1").json().get("booking"), "booking")
            booked_by = datetime.now(UTC)
            assert booking["kind"] == "calibration"
            assert abs(datetime.fromisoformat(booking["start"]) - window) < timedelta(seconds=1)
            assert booked_by < window, "the booking came only after the window had opened"

            # Started by the booking's trigger, at the window's start.
            def started():
                runs = http.get("/robots/cell1/runs").json()["runs"]
                return [r for r in runs if r.get("started_at")]

            (run, *_) = _poll(started, "the booked calibration's start")
            begun = datetime.fromisoformat(run["started_at"])
            assert run["kind"] == "calibration" and run["requested_by"] == "scheduler"
            assert window - timedelta(seconds=1) <= begun < window + timedelta(seconds=60)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=WAIT_S) == 0
        # No trigger was skipped or missed (APScheduler warns of both).
        assert [line for line in logs.lines if line.get("logger", "").startswith("apscheduler")
                and line.get("level") != "info"] == []  # fmt: skip
    finally:
        _stopped(process, logs)


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_a_plan_stored_by_another_process_wakes_the_service(
    tmp_path: Path, backend: str, request: pytest.FixtureRequest
):
    """NOTIFY on PostgreSQL, the polled wake-up counter on SQLite (tick_s is an hour)."""
    url = (
        request.getfixturevalue("fresh_postgres_url")
        if backend == "postgresql"
        else f"sqlite:///{tmp_path / 'z.db'}"
    )
    process, logs, api, secret = _serve(url, tmp_path)
    try:
        logs.wait_for("listening_writes")
        plan, window = _plan(datetime.now(UTC))
        path = tmp_path / "plan.json"
        path.write_text(json.dumps(plan), encoding="utf-8")
        stored = subprocess.run(
            [str(ZEROCAL), "robot", "plan", "cell1", str(path)],
            cwd=ROOT,
            env={**os.environ, "ZEROCAL_DATABASE_URL": url},
            capture_output=True,
            text=True,
            timeout=WAIT_S,
        )
        assert stored.returncode == 0, stored.stderr
        headers = {"Authorization": f"Bearer {secret}"}
        with httpx.Client(base_url=api, timeout=10, headers=headers) as http:
            booking = _poll(lambda: http.get("/robots/cell1").json().get("booking"), "booking")
        assert booking["kind"] == "calibration"
        assert abs(datetime.fromisoformat(booking["start"]) - window) < timedelta(seconds=1)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=WAIT_S) == 0
    finally:
        _stopped(process, logs)


def test_a_wake_up_during_a_tick_makes_it_tick_once_more(tmp_path: Path):
    with open_store(f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}) as store:
        daemon = Daemon(store, ServiceConfig(), clock=lambda: datetime.now(UTC))
        entered, release = threading.Event(), threading.Event()
        ticks: list[int] = []
        running = threading.Lock()

        def held_tick():
            assert running.acquire(blocking=False), "two ticks at once"
            try:
                ticks.append(len(ticks))
                entered.set()
                release.wait(WAIT_S)
            finally:
                running.release()
            return []

        daemon.tick = held_tick  # type: ignore[method-assign]
        first = threading.Thread(target=daemon.ticks)
        first.start()
        assert entered.wait(WAIT_S)
        daemon.wake()  # no scheduler here: only the wish
        daemon.ticks()  # a trigger while the tick runs: returns at once
        assert ticks == [0]
        release.set()
        first.join(WAIT_S)
        assert ticks == [0, 1]  # the running tick ran once more for the wake-up
        daemon.ticks()
        assert ticks == [0, 1, 2]  # and a later trigger ticks as usual
